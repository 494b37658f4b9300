"""Heterogeneous refined controller (grid + waypoint modes) on the sec. 7.3 case (issue 7).

The bound certified for the stored combined policy (``synthesize_heterogeneous`` evaluates it by
its own operator) is compared with the closed loop simulated until every run is decided: the
check is ``bound <= upper end of the 99% Clopper-Pearson interval``.  The fixture is ``hetero_roadmap_case`` of
``tests/conftest.py`` (grid 318 x 180 on [-9, 5] x [-5, 3], 14 x 14 inputs, eps 0.18,
the seeded roadmap with the chain (-12, 0) -> (-8.5, 0) -> (-5, 0)).
"""

import dataclasses

import numpy as np
import pytest

from stochsynth.controller import RefinedController
from stochsynth.controller._state import GRID_MODE, WAYPOINT_MODE
from stochsynth.simulation import simulate
from stochsynth.synthesis import StationaryPolicy
from support import assert_bound_below_interval, solve_similar

RUNS = 2000
HORIZON = 200


@pytest.fixture(scope="module")
def het73(hetero_roadmap_case):
    case, dfa, abstraction, roadmap, sim = hetero_roadmap_case
    het = solve_similar(abstraction, dfa, case.regions, sim, roadmap=roadmap)
    return case.system, case.regions, dfa, abstraction, roadmap, sim, het


def assert_consistent(out, bound, delta):
    assert_bound_below_interval(out, bound)
    assert out.undecided <= 0.002 * out.runs  # simulated until decided: like with like
    d = out.diagnostics
    n, k = int(d["transitions"].sum()), int(d["relation_losses"].sum())
    assert k <= delta * n + 4 * np.sqrt(n * delta * (1 - delta)) + 3
    assert d["losses_while_coupled"] == 0 and d["switch_relation_failures"] == 0
    assert d["tube_exits"] <= 1e-4 * d["tube_steps"] + 4 * np.sqrt(1e-4 * d["tube_steps"]) + 3


def test_start_outside_grid_switches_into_grid(het73):
    system, regions, dfa, abstraction, roadmap, sim, het = het73
    x0 = np.array([-12.0, 0.0])
    assert not abstraction.grid.box.contains(x0)
    controller = RefinedController(het)
    state = controller.start(x0[None])
    assert state.mode[0] == WAYPOINT_MODE and state.guaranteed[0]
    bound = het.probability(x0)
    assert bound == pytest.approx(state.bound[0]) and bound > 0.3
    out = simulate(system, controller, x0, runs=RUNS, horizon=HORIZON, rng=np.random.default_rng(0))
    assert out.bound == pytest.approx(bound)
    assert out.diagnostics["switches_to_grid"] >= RUNS  # the chain ends in the grid
    assert_consistent(out, bound, float(sim.delta))


def _grid_start_that_switches(het, q):
    """A cell centre (carrying no atom) whose eq:R start cell switches to a waypoint, or None."""
    centres = het.grid.centers()
    g2w = het.policy.decisions.grid_to_waypoint
    cells = np.flatnonzero(g2w[0, q] >= 0)
    cells = cells[het.problem.regions.label(centres[cells]) == 0]
    for c in cells[np.argsort(-het.values.grid[0, q, cells], kind="stable")][:200]:
        s = het.start(centres[c], dfa_state=q)
        if s.mode == "grid" and g2w[s.layer, q, s.cell] >= 0:
            return centres[c]
    return None


def test_grid_start_switches_to_waypoints_and_back(het73):
    # After the pick-up (q1) the cells near the grid's left edge go through the waypoints, so the
    # DFA is started in q1 as in test_refinement.
    system, regions, dfa, abstraction, roadmap, sim, het = het73
    q1 = int(dfa.table[dfa.initial_index, dfa.letter_mask({"p1"})])
    controller = RefinedController(het, dfa_state=q1)
    x0 = _grid_start_that_switches(het, q1)
    assert x0 is not None, "no grid start uses grid_to_waypoint for q1"
    out = simulate(system, controller, x0, runs=RUNS, horizon=HORIZON, rng=np.random.default_rng(1))
    bound = out.bound
    assert bound > 0.3
    d = out.diagnostics
    assert d["switches_to_waypoint"] >= RUNS and d["switches_to_grid"] > 0.9 * RUNS
    assert_consistent(out, bound, float(sim.delta))


def test_switches_never_chain(het73):
    # Force every grid state of q0 to ask for waypoint 0, whose own rule switches into the grid:
    # a run switching waypoint -> grid must take a grid step before it may switch back.
    system, regions, dfa, abstraction, roadmap, sim, het = het73
    q0 = dfa.initial_index
    dec = het.policy.decisions
    assert dec.waypoint_to_grid[q0, 0] == 0
    g2w = np.array(dec.grid_to_waypoint)
    g2w[:, q0, :] = 0
    forced = dataclasses.replace(het, policy=StationaryPolicy(dataclasses.replace(dec, grid_to_waypoint=g2w)))
    controller = RefinedController(forced)
    runs = 200
    x = np.repeat(roadmap.points[[0]], runs, axis=0)
    state = controller.start(x)
    idx = np.arange(runs)
    state.mode[:] = WAYPOINT_MODE  # at waypoint 0, not yet switched
    state.waypoint.node[:], state.waypoint.step[:] = 0, 0
    state.waypoint.edge[:] = dec.waypoint_edge[q0, 0]
    controller.control(state, idx, 0, x)
    assert np.all(state.mode == GRID_MODE) and state.switch_stats.switches_to_grid == runs
    assert state.switch_stats.switches_to_waypoint == 0  # not chained
    u_again = controller.control(state, idx, 0, x)  # asking twice before a step switches nothing
    assert np.all(state.mode == GRID_MODE) and state.switch_stats.switches_to_waypoint == 0
    rng = np.random.default_rng(2)
    x_next = system.step(x, u_again, rng.standard_normal((runs, system.nw)))
    controller.observe(state, idx, 0, x, u_again, x_next, rng=rng)
    live = ~(dfa.accepting_mask[state.q] | dfa.trap_mask[state.q]) & (state.q == q0)
    controller.control(state, idx[live], 1, x_next[live])  # after a real step the switch is allowed
    assert np.all(state.mode[live] == WAYPOINT_MODE) and state.switch_stats.switches_to_waypoint == live.sum()

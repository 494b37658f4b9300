"""Heterogeneous layers with a goal-directed roadmap (sec. 7.3, Table 1): start states spread
over X outside the gridded box get the grid's value carried by the waypoints."""

from __future__ import annotations

import numpy as np
import pytest

from stochsynth import Box
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.roadmap import GoalSampler, WaypointTube
from stochsynth.roadmap._waypoints import build_roadmap
from stochsynth.similarity import quantify
from stochsynth.spec import scltl_to_dfa
from support import solve_similar

STARTS = np.array([[-15.0, -15.0], [-19.0, 4.0], [3.0, -19.0], [-12.0, -5.0], [-5.0, -15.0],
                   [-18.0, -8.0], [0.0, -12.0], [-10.0, 3.0], [2.0, -10.0], [-8.0, -10.0]])
H = np.array([14 / 318, 8 / 180])  # the cell size of sec. 7.3's grid


@pytest.fixture(scope="module")
def goal_case(hetero_case):
    """The shipped sec. 7.3 case's system, regions and specification."""
    regions = hetero_case.regions
    return hetero_case.system, regions, scltl_to_dfa(hetero_case.formula, atoms=regions.atoms)


def heterogeneous(goal_case, box):
    system, regions, dfa = goal_case
    cells = tuple(int(c) for c in np.round((box.upper - box.lower) / H))
    abstraction = build_abstraction(system, Grid(box, cells), InputGrid.from_box(system.inputs, (14, 14)),
                                    kernel="tensor")
    sim = quantify(system, abstraction.deviation, 0.18)
    tube = WaypointTube(K=-1.4 * np.eye(2), steps=3, delta_w=1e-4, tube="covariance")
    roadmap = build_roadmap(system, regions, dfa, tube=tube,
                            rng=np.random.default_rng(0), sampler=GoalSampler(samples=48, entry_box=box, max_rounds=40))
    het = solve_similar(abstraction, dfa, regions, sim, roadmap=roadmap)
    assert het.certified
    return roadmap, het


@pytest.mark.slow
def test_shipped_box_start_states_reach_the_best_entry(goal_case):
    """Box [-9, 5] x [-5, 3] (the paper's): every start state gets (nearly) the best value a
    waypoint can switch into the grid with; that value is below the grid's own maximum by the
    spread of the grid values over a switching set A(x_w) (radius eps_w + eps)."""
    _, _, dfa = goal_case
    roadmap, het = heterogeneous(goal_case, Box([-9.0, -5.0], [5.0, 3.0]))
    assert roadmap.stats.coverage_outside_entry_box > 0.95
    best = float(np.max(het.values.waypoint[dfa.initial_index]))
    grid_max = float(np.max(het.values.grid[0, dfa.initial_index]))
    p = np.array([het.probability(x) for x in STARTS])
    assert 0.47 < best < grid_max
    assert np.all(p >= 0.99 * best) and np.all(p <= best + 1e-12)


@pytest.mark.slow
def test_heterogeneous_matches_grid_only_with_room_below_p4(goal_case):
    """Sec. 7.3's claim, with the gridded box extended to y >= -7 (room for the path from P1 to
    P3 below P4): at start states outside the box the heterogeneous bound is at least 90 % of a
    single 568 x 563 grid over the whole X (Table 1, DB)."""
    system, regions, dfa = goal_case
    _, het = heterogeneous(goal_case, Box([-9.0, -7.0], [5.0, 3.0]))
    grid = build_abstraction(system, Grid(system.states, (568, 563)), InputGrid.from_box(system.inputs, (14, 14)),
                             kernel="tensor")
    grid_only = solve_similar(grid, dfa, regions, quantify(system, grid.deviation, 0.18))
    for x in STARTS:
        reference = grid_only.probability(x)
        assert reference > 0.5
        assert het.probability(x) >= 0.9 * reference

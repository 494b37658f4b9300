"""The waypoint layer's value iteration (eq:Bel_PRM and its multiplicative form), by hand and by Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest

from stochsynth.errors import InvalidValueError, SpecificationError
from stochsynth.model import BoxRegion, RegionSet
from stochsynth.roadmap import UniformSampler, WaypointTube
from stochsynth.roadmap._waypoints import build_roadmap
from stochsynth.spec import scltl_to_dfa
from stochsynth.synthesis import SynthesisProblem, synthesize
from support import crossing_roadmap, free_integrator_2d, integrator_1d


def solve(system, regions, dfa, roadmap, *, operator="multiplicative", horizon=None):
    problem = SynthesisProblem(system, dfa, regions, roadmap=roadmap, horizon=horizon, waypoint_operator=operator)
    return synthesize(problem, progress=False)


def test_acceptance_mid_edge_and_trap_mid_edge():
    regions, roadmap = crossing_roadmap()
    system = integrator_1d(upper=40.0, u_bound=12.0)
    reach_p = scltl_to_dfa("F p", atoms=regions.atoms)
    # acceptance after the first letter of the 2-step edge: (1 - delta)^1
    assert solve(system, regions, reach_p, roadmap).values.waypoint[reach_p.initial_index, 0] == pytest.approx(0.9)
    avoid = scltl_to_dfa("!p U g", atoms=regions.atoms)
    assert solve(system, regions, avoid, roadmap).values.waypoint[avoid.initial_index, 0] == 0.0  # crosses p
    reach_g = scltl_to_dfa("F g", atoms=regions.atoms)
    assert solve(system, regions, reach_g, roadmap).values.waypoint[reach_g.initial_index, 0] == pytest.approx(0.81)
    # ... and on the step clock: one step reaches p (letter 1), not g (letter 2).
    one = solve(system, regions, reach_p, roadmap, horizon=1)
    assert one.values.waypoint[reach_p.initial_index, 0] == pytest.approx(0.9)
    assert solve(system, regions, reach_g, roadmap, horizon=1).values.waypoint[reach_g.initial_index, 0] == 0.0
    two = solve(system, regions, reach_g, roadmap, horizon=2)
    assert two.values.waypoint[reach_g.initial_index, 0] == pytest.approx(0.81)


@pytest.fixture(scope="module")
def chain():
    """1-D integrator, waypoints 5 -> 13 -> 21.5 (one step each), goal p = [20, 30]."""
    system = integrator_1d()
    regions = RegionSet([BoxRegion("p", [20.0], [30.0])])
    dfa = scltl_to_dfa("F p", atoms=regions.atoms)
    roadmap = build_roadmap(system, regions, dfa, tube=WaypointTube(K=[[-0.5]], steps=1, delta_w=0.1, eps_w=1.0),
                            rng=np.random.default_rng(0),
                            sampler=UniformSampler(samples=0, extra_waypoints=[[5.0], [13.0], [21.5]]))
    return system, regions, roadmap, dfa


@pytest.mark.parametrize("operator, expected", [("multiplicative", [0.81, 0.9]), ("subtractive", [0.8, 0.9])])
def test_chain_values_by_hand(chain, operator, expected):
    system, regions, roadmap, dfa = chain
    res = solve(system, regions, dfa, roadmap, operator=operator)
    q0 = dfa.initial_index
    np.testing.assert_allclose(res.values.waypoint[q0, :2], expected, atol=1e-12)
    assert res.stats.converged
    best = res.policy.decisions.waypoint_edge[q0]
    assert roadmap.edges.target[best[0]] == 1 and roadmap.edges.target[best[1]] == 2


def test_chain_horizon(chain):
    system, regions, roadmap, dfa = chain
    res = solve(system, regions, dfa, roadmap, horizon=1)
    np.testing.assert_allclose(res.values.waypoint[dfa.initial_index, :2], [0.0, 0.9])
    assert res.stats.sweeps == 1 and res.policy.horizon == 1


def test_chain_initial_probability(chain):
    system, regions, roadmap, dfa = chain
    res = solve(system, regions, dfa, roadmap)
    expected = {5.9: (0.81, 0), 12.2: (0.9, 1), 21.0: (1.0, 2), 9.0: (0.0, -1)}
    for x, (bound, w) in expected.items():
        s = res.start(np.array([x]))
        assert s.bound == pytest.approx(bound)
        assert s.waypoint == w or (w == 2 and s.mode == "none")  # 21.0 is already in p: decided at time 0


def test_wrong_dfa_atoms_are_rejected(chain):
    system, regions, roadmap, dfa = chain
    other = scltl_to_dfa("F q", atoms=("q",))
    with pytest.raises(SpecificationError, match="atoms"):
        SynthesisProblem(system, other, RegionSet([BoxRegion("q", [20.0], [30.0])]), roadmap=roadmap)
    with pytest.raises(InvalidValueError, match="waypoint_operator"):
        SynthesisProblem(system, dfa, regions, roadmap=roadmap, waypoint_operator="additive")


def test_eps_w_below_appendix_b_is_not_certified(chain):
    system, regions, roadmap, dfa = chain
    from stochsynth.similarity import waypoint_precision

    needed = waypoint_precision(system, roadmap.K, roadmap.delta_w)
    res = solve(system, regions, dfa, roadmap)
    assert (roadmap.eps_w >= needed) == res.certified


def test_delivery_waypoints_only_bound_is_zero(delivery_system, delivery_roadmap, delivery_regions):  # noqa: F811
    """Sec. 7.3, Table 1: the waypoint layer alone certifies nothing for phi_PD."""
    roadmap, dfa, seconds = delivery_roadmap
    assert np.all(roadmap.letters == 0)  # no ellipsoid fits in a region: p1 is never certainly visited
    x0 = np.random.default_rng(0).uniform(-20, 5, size=(200, 2))
    for operator in ("multiplicative", "subtractive"):
        res = solve(delivery_system, delivery_regions, dfa, roadmap, operator=operator)
        assert np.all(res.values.waypoint[dfa.live_indices] == 0.0) and res.stats.converged
        assert all(res.probability(x) == 0.0 for x in x0 if not dfa.accepting_mask[res.initial_dfa_state(x)])


def test_multiplicative_dominates_subtractive():
    system, regions = free_integrator_2d()
    dfa = scltl_to_dfa("F p", atoms=regions.atoms)
    roadmap = build_roadmap(system, regions, dfa,
                            tube=WaypointTube(K=-0.5 * np.eye(2), steps=2, delta_w=0.05, eps_w=0.3),
                            rng=np.random.default_rng(4), sampler=UniformSampler(samples=30, max_rounds=1))
    mult = solve(system, regions, dfa, roadmap).values.waypoint
    sub = solve(system, regions, dfa, roadmap, operator="subtractive").values.waypoint
    live = dfa.live_indices
    assert np.any(sub[live] > 0) and np.any(mult[live] > sub[live] + 1e-6)
    assert np.all(mult >= sub - 1e-12) and np.all(mult <= 1.0)


def test_closed_loop_monte_carlo_respects_the_bound():
    """Track the best edges on the true noisy model by hand: acceptance is at least the bound."""
    from scipy.stats import chi2

    system, regions = free_integrator_2d()
    K, delta_w = -0.5 * np.eye(2), 0.05
    # Appendix B with Dw = I: eps_w = ||Bw|| sqrt(r_w) / (1 - ||A + B K||)
    eps_w = 0.1 * np.sqrt(chi2.isf(delta_w, 2)) / (1 - 0.5) * (1 + 1e-9)
    dfa = scltl_to_dfa("F p", atoms=regions.atoms)
    roadmap = build_roadmap(system, regions, dfa, tube=WaypointTube(K=K, steps=2, delta_w=delta_w, eps_w=eps_w),
                            rng=np.random.default_rng(8),
                            sampler=UniformSampler(samples=40, max_rounds=1, extra_waypoints=[[9.0, 9.0]]))
    res = solve(system, regions, dfa, roadmap)
    assert res.certified
    V = res.values.waypoint
    edges = res.policy.decisions.waypoint_edge
    q0 = dfa.table[dfa.initial_index, roadmap.letters]
    start_values = np.where(dfa.accepting_mask[q0], -1.0, V[q0, np.arange(roadmap.n_waypoints)])
    start = int(np.argmin(np.where(start_values > 0, start_values, 2.0)))  # longest useful route
    x0 = roadmap.points[start] + np.array([0.2, -0.2]) * eps_w
    bound = res.probability(x0)
    assert 0.5 < bound < 0.95

    rng = np.random.default_rng(9)
    runs = 4000
    x = np.tile(x0, (runs, 1))
    q = dfa.table[dfa.initial_index, regions.label(x)]
    w = np.full(runs, start)
    U = system.inputs
    for _ in range(40):  # edges
        edge = edges[q, w]
        active = ~dfa.accepting_mask[q] & ~dfa.trap_mask[q] & (edge >= 0)
        if not active.any():
            break
        e = np.where(active, edge, 0)
        for k in range(roadmap.steps):
            z, v = roadmap.edges.states[e, k], roadmap.edges.inputs[e, k]
            u = np.clip(v + (x - z) @ K.T, U.lower, U.upper)
            x_next = system.step(x, u, rng.standard_normal((runs, 2)))
            x = np.where(active[:, None], x_next, x)
            q_next = dfa.table[q, regions.label(x)]
            q = np.where(active & ~dfa.accepting_mask[q], q_next, q)
        w = np.where(active, roadmap.edges.target[e], w)
    empirical = dfa.accepting_mask[q].mean()
    assert empirical >= bound - 3 * np.sqrt(bound * (1 - bound) / runs)

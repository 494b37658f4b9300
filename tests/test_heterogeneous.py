"""Heterogeneous layers: a grid on a sub-box plus a waypoint roadmap (issue 6, sec. 7.3)."""

import numpy as np
import pytest

from stochsynth import Box, BoxRegion, LinearStochasticSystem, RegionSet
from stochsynth.layers import Grid, InputGrid, build_abstraction
from stochsynth.layers.waypoints import build_roadmap
from stochsynth.similarity import quantify, waypoint_precision
from stochsynth.spec import scltl_to_dfa
from stochsynth.synthesis import synthesize, synthesize_heterogeneous
from stochsynth.synthesis.heterogeneous import SwitchSets

PHI_PD = "!p4 U (p1 & (!(p4 | p2) U p3))"
K = -1.4 * np.eye(2)


@pytest.fixture(scope="module")
def case73():
    """Sec. 7.3: grid of 318 x 180 cells on [-9, 5] x [-5, 3], 14 x 14 inputs."""
    system = LinearStochasticSystem(
        0.9 * np.eye(2), 0.5 * np.eye(2), 0.5 * np.eye(2),
        states=Box([-20, -20], [5, 5]), inputs=Box([-5, -5], [5, 5]),
    )
    regions = RegionSet({
        "p1": {"lower": [-4, -4], "upper": [-3, -3]},
        "p2": {"lower": [0, 0], "upper": [1, 2.5]},
        "p3": {"lower": [3, -2], "upper": [5, -0.5]},
        "p4": {"lower": [0, -4], "upper": [1, 0]},
    })
    dfa = scltl_to_dfa(PHI_PD, atoms=regions.atoms)
    grid = Grid(Box([-9, -5], [5, 3]), (318, 180))
    abstraction = build_abstraction(system, grid, InputGrid.from_box(system.inputs, (14, 14)), kernel="tensor")
    eps_w = waypoint_precision(system, K, 1e-4)
    # 48 sampled waypoints (seeded) plus a hand-placed chain (-12, 0) -> (-8.5, 0) -> (-5, 0): uniform
    # samples rarely land where an ellipsoid of radius 2.68 fits in the gridded box with one letter.
    roadmap = build_roadmap(system, regions, dfa, eps_w=eps_w, K=K, samples=48, steps=3, delta_w=1e-4,
                            rng=np.random.default_rng(0), extra_waypoints=[[-5.0, 0.0], [-8.5, 0.0], [-12.0, 0.0]],
                            require_strongly_connected=False)
    return system, regions, dfa, abstraction, roadmap


@pytest.fixture(scope="module")
def het73(case73):
    """(delta, grid-only result, heterogeneous result) of the sec. 7.3 case with eps = 0.18."""
    system, regions, dfa, abstraction, roadmap = case73
    eps = 0.18
    delta = quantify(system, abstraction.deviation, eps).delta  # 0.0355; the paper reports 0.1217
    grid_only = synthesize(abstraction, dfa, regions, eps=eps, delta=delta, progress=False)
    het = synthesize_heterogeneous(abstraction, roadmap, dfa, regions, eps=eps, delta=delta, progress=False)
    return delta, grid_only, het


def test_heterogeneous_dominates_grid_only_and_reaches_outside(case73, het73):
    system, regions, dfa, abstraction, roadmap = case73
    delta, grid_only, het = het73
    assert het.converged
    # On the gridded sub-box the heterogeneous bound is at least the grid-only bound.
    assert np.all(het.grid.values >= grid_only.values - 1e-12)
    # Points outside the gridded box get a nonzero bound through the waypoints.
    outside = [np.array(p) for p in ([-12.0, 0.0], [-10.5, 0.5])]
    for p in outside:
        assert not abstraction.grid.box.contains(p)
        assert grid_only.probability(p) == 0.0
        assert het.probability(p) > 0.05
    # The chain's values are consistent: each edge multiplies by at most p_e (multiplicative form).
    q0 = dfa.initial_index
    v = het.waypoint.values[q0, :3]
    assert v[0] >= v[1] >= v[2] > 0


def test_stored_policy_is_evaluated_by_its_own_operator(case73, het73):
    system, regions, dfa, abstraction, roadmap = case73
    delta, grid_only, het = het73
    live = ~(np.asarray(dfa.accepting_mask) | np.asarray(dfa.trap_mask))
    Pg, Pw = het.grid.policy_values, het.waypoint_policy_values
    assert Pg is not None and Pw is not None and het.policy_iterations > 0
    assert het.grid.certified_values is Pg
    # Every iterate of the policy's operator from 0 is below the optimal value; the stored fixed
    # point is itself an iterate from below (within the tolerance of it).
    tol = het.grid.tolerance
    assert np.all(Pg <= het.grid.values + tol) and np.all(Pw[live] <= het.waypoint.values[live] + tol)
    gap = het.policy_gap()
    assert gap < 1e-4, f"the stored policy loses {gap:.2e} against the fixed point"  # 1.1e-6 measured
    # The bounds reported are the policy's.
    x0 = np.array([-12.0, 0.0])
    p, w = het.waypoint_start(x0)
    q = int(dfa.table[dfa.initial_index, roadmap.letters[w]])
    assert het.probability(x0) == pytest.approx(Pw[q, w])
    assert het.probability(x0) <= het.waypoint.values[q, w] + tol
    # Out of sweeps the recorded policy is still evaluated (soundly); evaluation can be switched off.
    short = synthesize_heterogeneous(abstraction, roadmap, dfa, regions, eps=0.18, delta=delta,
                                     max_iterations=3, progress=False)
    assert not short.converged
    assert np.all(short.grid.policy_values <= short.grid.values + 1e-12)
    assert np.all(short.waypoint_policy_values[live] <= short.waypoint.values[live] + 1e-12)
    off = synthesize_heterogeneous(abstraction, roadmap, dfa, regions, eps=0.18, delta=delta,
                                   max_iterations=3, progress=False, evaluate_policy=False)
    assert off.grid.policy_values is None and off.waypoint_policy_values is None
    assert off.certified_waypoint is off.waypoint


def test_switch_sets_follow_def_6_1(case73):
    system, regions, dfa, abstraction, roadmap = case73
    grid = abstraction.grid
    eps = 0.18
    sets = SwitchSets.build(grid, roadmap, [eps], np.eye(2))
    cells, wps = sets.to_waypoint[0]
    centres = grid.centers()
    # Condition 1: the relation ball of the cell lies in the ellipsoid (D = Dw = I).
    d = np.linalg.norm(centres[cells] - roadmap.points[wps], axis=1)
    assert np.all(d + eps <= roadmap.eps_w + 1e-12)
    # Sampled points of the ball are inside the ellipsoid.
    rng = np.random.default_rng(1)
    k = rng.integers(0, cells.size, 200)
    ang = rng.uniform(0, 2 * np.pi, 200)
    pts = centres[cells[k]] + eps * np.c_[np.cos(ang), np.sin(ang)]
    assert np.all(np.linalg.norm(pts - roadmap.points[wps[k]], axis=1) <= roadmap.eps_w + 1e-9)
    # Condition 2: the cells related to a point of E(x_w) are all in A(x_w).
    w_ids, rel_cells = sets.related[0]
    for w in np.flatnonzero(sets.to_grid[0])[:5]:
        A = set(rel_cells[w_ids == w].tolist())
        ang = rng.uniform(0, 2 * np.pi, 300)
        rad = roadmap.eps_w * np.sqrt(rng.uniform(0, 1, 300))
        x = roadmap.points[w] + rad[:, None] * np.c_[np.cos(ang), np.sin(ang)]
        assert set(grid.project(x).tolist()) <= A
    # An ellipsoid sticking out of the gridded box may not switch into the grid.
    lower, upper = grid.box.lower, grid.box.upper
    sticks_out = np.any((roadmap.points - roadmap.eps_w < lower) | (roadmap.points + roadmap.eps_w > upper), axis=1)
    assert not np.any(sets.to_grid[0] & sticks_out)


def test_heterogeneous_without_useful_waypoints_equals_grid_only(case73):
    system, regions, dfa, abstraction, roadmap = case73
    far = build_roadmap(system, regions, dfa, eps_w=roadmap.eps_w, K=K, samples=1, steps=3, delta_w=1e-4,
                        rng=np.random.default_rng(0), extra_waypoints=[[-16.0, -16.0]],
                        max_rounds=1, require_strongly_connected=False)
    eps = 0.18
    delta = quantify(system, abstraction.deviation, eps).delta
    grid_only = synthesize(abstraction, dfa, regions, eps=eps, delta=delta, progress=False)
    het = synthesize_heterogeneous(abstraction, far, dfa, regions, eps=eps, delta=delta, progress=False)
    np.testing.assert_allclose(het.grid.values, grid_only.values, atol=1e-9)


def test_max_waypoint_value_matches_brute_force():
    from stochsynth.synthesis.heterogeneous import _max_waypoint_value

    rng = np.random.default_rng(3)
    n_cells, n_w = 40, 7
    mask = rng.uniform(size=(n_cells, n_w)) < 0.3
    cells, wps = np.nonzero(mask)  # sorted by cell, as SwitchSets stores them
    V = np.round(rng.uniform(size=(2, n_w)), 1)  # rounded: ties happen
    best, arg = _max_waypoint_value(V, (cells, wps), n_cells)
    for q in range(2):
        for c in range(n_cells):
            allowed = np.flatnonzero(mask[c])
            if allowed.size == 0:
                assert best[q, c] == -1.0 and arg[q, c] == -1
            else:
                assert best[q, c] == V[q, allowed].max()
                assert V[q, arg[q, c]] == best[q, c] and mask[c, arg[q, c]]


def test_alg1_sampled_roadmap_alone_reaches_outside_the_grid(case73):
    """Issue 6 with sampled waypoints only: 48 initial waypoints, Alg. 1 resampling (10 rounds)."""
    system, regions, dfa, abstraction, _ = case73
    roadmap = build_roadmap(system, regions, dfa, eps_w=waypoint_precision(system, K, 1e-4), K=K,
                            samples=48, steps=3, delta_w=1e-4, rng=np.random.default_rng(0), max_rounds=10)
    assert roadmap.rounds == 10 and not roadmap.strongly_connected  # as the paper reports for this case
    delta = quantify(system, abstraction.deviation, 0.18).delta
    het = synthesize_heterogeneous(abstraction, roadmap, dfa, regions, eps=0.18, delta=delta, progress=False)
    grid_only = synthesize(abstraction, dfa, regions, eps=0.18, delta=delta, progress=False)
    assert np.all(het.grid.certified_values >= grid_only.certified_values - 1e-9)
    outside = ~abstraction.grid.box.contains(roadmap.points)
    q0 = dfa.initial_index
    reached = outside & (np.asarray(het.certified_waypoint.values)[q0] > 0)
    assert reached.any()
    x = roadmap.points[np.flatnonzero(reached)[0]]
    assert grid_only.probability(x) == 0.0 and het.probability(x) > 0.0

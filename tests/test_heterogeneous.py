"""Heterogeneous layers: a grid on a sub-box plus a waypoint roadmap (paper sec. 7.3).

The case is read from ``cases/package_delivery_heterogeneous.toml`` (318 x 180 cells on
[-9, 5] x [-5, 3], 14 x 14 inputs, eps 0.18); the roadmap is its seeded Alg.-1 sample plus a
hand-placed chain (-12, 0) -> (-8.5, 0) -> (-5, 0) where noted.
"""

import numpy as np
import pytest

from stochsynth.abstraction import Grid
from stochsynth.controller import RefinedController
from stochsynth.roadmap import UniformSampler, WaypointTube
from stochsynth.roadmap._waypoints import build_roadmap
from stochsynth.simulation import simulate
from stochsynth.spec import scltl_to_dfa
from stochsynth.synthesis import SynthesisProblem, Tolerance, evaluate_policy, optimum_bounds, synthesize
from stochsynth.synthesis._switch_sets import SwitchSets
from stochsynth.synthesis._waypoint_backup import Groups
from support import assert_bound_below_interval, solve_similar


@pytest.fixture(scope="module")
def het73(hetero_roadmap_case):
    case, dfa, abstraction, roadmap, sim = hetero_roadmap_case
    grid_only = solve_similar(abstraction, dfa, case.regions, sim)
    het = solve_similar(abstraction, dfa, case.regions, sim, roadmap=roadmap)
    return grid_only, het


def test_heterogeneous_dominates_grid_only_and_reaches_outside(hetero_roadmap_case, het73):
    case, dfa, abstraction, roadmap, sim = hetero_roadmap_case
    grid_only, het = het73
    assert het.stats.converged and het.certified
    # On the gridded sub-box the heterogeneous bound is at least the grid-only bound.
    assert np.all(het.values.grid >= grid_only.values.grid - 1e-9)
    for p in ([-12.0, 0.0], [-10.5, 0.5]):
        assert not abstraction.grid.box.contains(np.array(p))
        assert grid_only.probability(p) == 0.0
        assert het.probability(p) > 0.05
    # Along the chain each edge multiplies by at most p_e.
    v = het.values.waypoint[dfa.initial_index, :3]
    assert v[0] >= v[1] >= v[2] > 0


def test_stored_policy_is_evaluated_by_its_own_operator(hetero_roadmap_case, het73):
    case, dfa, abstraction, roadmap, sim = hetero_roadmap_case
    grid_only, het = het73
    live = dfa.live_indices
    tol = het.stats.termination.tolerance
    assert het.stats.evaluation_sweeps > 0
    # the evaluation goes on rising above the solve's last iterate (which lies below V_pi), but
    # never above the abstraction's optimum: a verified upper bound of it
    bounds = optimum_bounds(het)
    assert bounds.upper is not None
    assert np.all(het.values.grid <= bounds.upper.grid) and np.all(het.values.waypoint <= bounds.upper.waypoint)
    assert np.max(het.values.grid - het.fixed_point_values.grid) < 10 * tol
    assert np.max(het.values.waypoint[live] - het.fixed_point_values.waypoint[live]) < 10 * tol
    assert het.stats.policy_gap < 1e-4
    x0 = np.array([-12.0, 0.0])
    s = het.start(x0)
    assert s.mode == "waypoint" and het.probability(x0) == pytest.approx(het.values.waypoint[s.q, s.waypoint])
    # Out of sweeps the recorded policy is still evaluated (soundly); evaluation can be switched off.
    # From 0, three sweeps of the policy stay below three optimal sweeps.
    three = Tolerance(max_sweeps=3)
    short = solve_similar(abstraction, dfa, case.regions, sim, roadmap=roadmap, termination=three, evaluation="sweeps")
    assert not short.stats.converged and short.certified
    assert np.all(short.values.grid <= short.fixed_point_values.grid + 1e-12)
    # From the accelerated warm start the evaluation may pass three optimal sweeps, but not the
    # policy's own values: against a long evaluation from 0 (every iterate a lower bound of them).
    fast = solve_similar(abstraction, dfa, case.regions, sim, roadmap=roadmap, termination=three)
    assert fast.certified and fast.stats.evaluation_method == "accelerated"
    long, _, converged = evaluate_policy(fast.problem, fast.policy, termination=Tolerance(1e-10, 20000),
                                         evaluation="sweeps")
    assert converged
    assert np.all(fast.values.grid <= long.grid + 1e-6) and np.all(fast.values.waypoint <= long.waypoint + 1e-6)
    off = solve_similar(abstraction, dfa, case.regions, sim, roadmap=roadmap, termination=three, evaluate_policy=False)
    assert not off.certified and "not evaluated" in off.certification.reasons[0]


def test_switch_sets_follow_def_6_1(hetero_roadmap_case):
    case, dfa, abstraction, roadmap, sim = hetero_roadmap_case
    grid = abstraction.grid
    eps = float(sim.eps)
    problem = SynthesisProblem(case.system, dfa, case.regions, grid=het_layers(abstraction, sim), roadmap=roadmap)
    sets = SwitchSets.build(problem.grid, roadmap)
    cells, wps = sets.to_waypoint[0]
    centres = grid.centers()
    d = np.linalg.norm(centres[cells] - roadmap.points[wps], axis=1)  # D = Dw = I here
    assert np.all(d + eps <= roadmap.eps_w + 1e-12)
    rng = np.random.default_rng(1)
    k = rng.integers(0, cells.size, 200)
    ang = rng.uniform(0, 2 * np.pi, 200)
    pts = centres[cells[k]] + eps * np.c_[np.cos(ang), np.sin(ang)]
    assert np.all(np.linalg.norm(pts - roadmap.points[wps[k]], axis=1) <= roadmap.eps_w + 1e-9)
    w_ids, rel_cells = sets.related[0]
    allowed = np.flatnonzero(sets.to_grid[0])
    assert allowed.size > 0
    for w in allowed[:5]:
        A = set(rel_cells[w_ids == w].tolist())
        ang = rng.uniform(0, 2 * np.pi, 300)
        rad = roadmap.eps_w * np.sqrt(rng.uniform(0, 1, 300))
        x = roadmap.points[w] + rad[:, None] * np.c_[np.cos(ang), np.sin(ang)]
        assert set(grid.project(x).tolist()) <= A
    lower, upper = grid.box.lower, grid.box.upper
    sticks_out = np.any((roadmap.points - roadmap.eps_w < lower) | (roadmap.points + roadmap.eps_w > upper), axis=1)
    assert not np.any(sets.to_grid[0] & sticks_out)


def het_layers(abstraction, sim):
    from stochsynth.synthesis import GridLayers

    return GridLayers(abstraction, sim)


def test_heterogeneous_without_useful_waypoints_equals_grid_only(hetero_roadmap_case, het73):
    case, dfa, abstraction, roadmap, sim = hetero_roadmap_case
    grid_only, _ = het73
    far = build_roadmap(case.system, case.regions, dfa,
                        tube=WaypointTube(K=roadmap.K, steps=3, delta_w=1e-4, eps_w=roadmap.eps_w),
                        rng=np.random.default_rng(0),
                        sampler=UniformSampler(samples=1, extra_waypoints=[[-16.0, -16.0]], max_rounds=1,
                                               require_strongly_connected=False))
    het = solve_similar(abstraction, dfa, case.regions, sim, roadmap=far)
    np.testing.assert_allclose(het.fixed_point_values.grid, grid_only.fixed_point_values.grid, atol=1e-9)


def test_group_reductions_match_brute_force():
    rng = np.random.default_rng(3)
    n_cells, n_w = 40, 7
    mask = rng.uniform(size=(n_cells, n_w)) < 0.3
    cells, wps = np.nonzero(mask)  # sorted by cell
    V = np.round(rng.uniform(size=(2, n_w)), 1)  # rounded: ties happen
    groups = Groups.of(cells, n_cells)
    best, arg = groups.max(V[:, wps], fill=-1.0, return_arg=True, items=wps)
    worst = groups.min(V[:, wps], fill=np.inf)
    for q in range(2):
        for c in range(n_cells):
            allowed = np.flatnonzero(mask[c])
            if allowed.size == 0:
                assert best[q, c] == -1.0 and arg[q, c] == -1 and worst[q, c] == np.inf
            else:
                assert worst[q, c] == V[q, allowed].min()
                assert best[q, c] == V[q, allowed].max()
                assert V[q, arg[q, c]] == best[q, c] and mask[c, arg[q, c]]
                assert arg[q, c] == allowed[np.argmax(V[q, allowed])]  # the first maximiser


# ---------------------------------------------------------------------------------------------
# Horizon in steps (trust issue, hole 1): edges take n_s steps on the same clock as grid steps
# ---------------------------------------------------------------------------------------------


def test_heterogeneous_horizon_counts_steps_against_the_closed_loop(hetero_roadmap_case):
    """x0 = [-2, 2], 3 steps: the bound is at most the closed loop's 3-step rate (0 of 2000 before)."""
    case, dfa, abstraction, roadmap, sim = hetero_roadmap_case
    x0 = np.array([-2.0, 2.0])
    bounded = solve_similar(abstraction, dfa, case.regions, sim, roadmap=roadmap, horizon=3)
    unbounded = solve_similar(abstraction, dfa, case.regions, sim, roadmap=roadmap)
    assert bounded.policy.horizon == 3 and bounded.certified
    assert bounded.probability(x0) <= unbounded.probability(x0) + 1e-12
    out = simulate(case.system, RefinedController(bounded), x0, runs=2000, horizon=3, rng=np.random.default_rng(0))
    assert_bound_below_interval(out, bounded.probability(x0))
    # Independent check: phi_PD needs a visit to p1 = [-4,-3]^2 and then p3 = [3,5]x[-2,-0.5];
    # from x0 = [-2, 2] that takes at least 5 steps of |B u| <= 2.5 per axis unless the noise
    # carries the state several standard deviations: the 3-step bound is (practically) 0, where
    # the unbounded one is not.
    assert bounded.probability(x0) <= 1e-6 < 0.1 < unbounded.probability(x0)
    # All values with 3 steps to go are at most those with 6 steps to go, which are at most the unbounded fixed point.
    six = solve_similar(abstraction, dfa, case.regions, sim, roadmap=roadmap, horizon=6)
    assert np.all(bounded.values.grid <= six.values.grid + 1e-12)
    assert np.all(bounded.values.waypoint <= six.values.waypoint + 1e-12)
    assert np.all(six.values.waypoint <= unbounded.fixed_point_values.waypoint + 1e-9)


def test_waypoint_only_horizon_shorter_than_an_edge_gives_zero(hetero_roadmap_case):
    """A roadmap alone: one step cannot complete an edge of n_s = 3 steps (0.9997 was reported)."""
    case, dfa, abstraction, roadmap, sim = hetero_roadmap_case
    problem = SynthesisProblem(case.system, dfa, case.regions, roadmap=roadmap, horizon=1)
    one = synthesize(problem, progress=False)
    live = dfa.live_indices
    # Acceptance after one letter is possible only on an edge whose first tube already accepts.
    first_accepts = np.zeros((dfa.n_states, roadmap.n_waypoints), bool)
    for e in range(len(roadmap.edges)):
        q_next = dfa.table[:, roadmap.edges.letters[e, 0]]
        first_accepts[:, roadmap.edges.source[e]] |= np.asarray(dfa.accepting_mask)[q_next]
    assert np.all(one.values.waypoint[live][~first_accepts[live]] == 0.0)
    assert np.all(one.values.waypoint[live] <= 1 - 1e-4 + 1e-15)
    for x0 in roadmap.points[:10]:
        s = one.start(x0)
        if not dfa.accepting_mask[s.q]:
            assert s.bound <= (1 - roadmap.delta_w) + 1e-12
    three = synthesize(SynthesisProblem(case.system, dfa, case.regions, roadmap=roadmap, horizon=3), progress=False)
    assert np.all(one.values.waypoint <= three.values.waypoint + 1e-15)


def test_waypoint_edge_values_on_the_step_clock():
    """Independent recursion on a hand-made 3-waypoint line: V_t = p^3 V_{t-3}(next) (multiplicative)."""
    from types import SimpleNamespace

    from stochsynth.model import RegionSet
    from stochsynth.synthesis._waypoint_backup import WaypointBackup

    regions = RegionSet({"goal": {"lower": [9.0], "upper": [10.0]}})
    dfa = scltl_to_dfa("F goal", atoms=regions.atoms)
    goal_letter = 1
    # edges 0 -> 1 (letters 0, 0, 0) and 1 -> 2 (letters 0, 0, goal)
    edges = SimpleNamespace(source=np.array([0, 1]), target=np.array([1, 2]),
                            letters=np.array([[0, 0, 0], [0, 0, goal_letter]]))
    roadmap = SimpleNamespace(edges=edges, n_waypoints=3, steps=3, delta_w=0.01)
    backup = WaypointBackup(roadmap, dfa, "multiplicative")
    q0 = dfa.initial_index
    p = 0.99
    V = backup.initial()
    history = [V]
    for t in range(1, 8):
        lag = history[t - 3] if t >= 3 else history[0]
        V, _ = backup.sweep(lag, t, record=True)
        history.append(V)
        # waypoint 1 reaches the goal on its edge's third letter: p^3 once t >= 3
        assert history[t][q0, 1] == pytest.approx(p**3 if t >= 3 else 0.0)
        # waypoint 0 needs two edges: 6 steps
        assert history[t][q0, 0] == pytest.approx(p**6 if t >= 6 else 0.0)



def test_switch_sets_equal_the_all_pairs_definition():
    """Bounding-box candidates lose no pair: compare with every (cell, waypoint) pair by brute force."""
    from types import SimpleNamespace

    from stochsynth.model import Box
    from stochsynth.model.geometry import norm_ratio

    rng = np.random.default_rng(5)
    grid = Grid(Box([-2.0, -1.0], [3.0, 2.0]), (37, 23))
    Dw = np.array([[1.0, 0.3], [0.3, 0.7]])
    D = np.array([[2.0, 0.0], [0.0, 1.5]])
    points = rng.uniform([-3, -2], [4, 3], size=(25, 2))
    roadmap = SimpleNamespace(points=points, Dw=Dw, eps_w=0.9, n_waypoints=25)
    layers = SimpleNamespace(grid=grid, eps=np.array([0.15, 0.3]), D=D, reach=None)
    sets = SwitchSets.build(layers, roadmap, chunk_elements=97)  # tiny chunks: several per waypoint set
    centres = grid.centers()
    diff = centres[:, None, :] - points[None, :, :]
    dist = np.sqrt(np.einsum("cwi,ij,cwj->cw", diff, Dw, diff))
    kappa = norm_ratio(D, Dw)
    for k, e in enumerate(layers.eps):
        c, w = np.nonzero(dist * (1 + 1e-12) + e * kappa <= roadmap.eps_w)
        assert np.array_equal(sets.to_waypoint[k][0], c) and np.array_equal(sets.to_waypoint[k][1], w)
        cc, ww = np.nonzero((dist * (1 - 1e-12) <= roadmap.eps_w + e * kappa) & sets.to_grid[k][None, :])
        got = set(zip(sets.related[k][0].tolist(), sets.related[k][1].tolist()))
        assert got == set(zip(ww.tolist(), cc.tolist()))
        assert np.all(np.diff(sets.related[k][0]) >= 0)


def test_fixed_switches_equal_the_reductions_over_every_pair():
    """A policy's switches gathered over its own pairs give the switching sets' full reductions
    (eq:V_switch1, eq:V_switch2 with the decisions fixed) bit for bit, on two layers."""
    from types import SimpleNamespace

    from stochsynth.model import Box
    from stochsynth.synthesis._switch_sets import FixedSwitches

    rng = np.random.default_rng(11)
    grid = Grid(Box([-2.0, -1.0], [3.0, 2.0]), (37, 23))
    points = rng.uniform([-2, -1], [3, 2], size=(25, 2))
    roadmap = SimpleNamespace(points=points, Dw=np.eye(2), eps_w=0.6, n_waypoints=25)
    layers = SimpleNamespace(grid=grid, eps=np.array([0.05, 0.1]), D=np.eye(2), reach=None)
    sets = SwitchSets.build(layers, roadmap)
    assert sets.to_grid.any() and all(c.size for c, _ in sets.to_waypoint)
    n_live, n_w, n_cells = 3, 25, grid.n_cells
    for _ in range(5):
        g_step = rng.uniform(-0.1, 1.0, size=(2, n_live, n_cells))
        e_live = rng.uniform(0.0, 1.0, size=(n_live, n_w))
        g_to_w = np.where(rng.random((2, n_live, n_cells)) < 0.3, rng.integers(0, n_w, (2, n_live, n_cells)), -1)
        w_to_g = rng.integers(-1, 2, size=(n_live, n_w))
        # the full reductions, as the operator computed them before the gathers
        want_g = np.empty_like(g_step)
        for i in range(2):
            picked = np.take_along_axis(e_live, np.maximum(g_to_w[i], 0), axis=1)
            want_g[i] = np.where(g_to_w[i] >= 0, picked, g_step[i])
        want_w = e_live.copy()
        for i in range(2):
            via = np.maximum(sets.worst_related_cell(g_step[i], i), 0.0)
            want_w = np.where(w_to_g == i, via, want_w)
        got_g, got_w = FixedSwitches.of(sets, g_to_w, w_to_g).apply(g_step.copy(), e_live)
        assert np.array_equal(got_g, want_g) and np.array_equal(got_w, want_w)
        assert np.any(want_w != e_live)  # some switch into a grid layer changed a value


def test_best_waypoint_over_the_distinct_sets_equals_the_reduction_over_every_pair():
    """The maximum per distinct set of waypoints, looked up per cell, is the maximum over each
    cell's own pairs (eq:V_switch2's grid -> waypoint switch), with the same first maximiser."""
    from types import SimpleNamespace

    from stochsynth.model import Box

    rng = np.random.default_rng(13)
    grid = Grid(Box([-2.0, -1.0], [3.0, 2.0]), (37, 23))
    points = rng.uniform([-2, -1], [3, 2], size=(130, 2))  # more than 64 waypoints: several mask words
    roadmap = SimpleNamespace(points=points, Dw=np.eye(2), eps_w=0.7, n_waypoints=130)
    layers = SimpleNamespace(grid=grid, eps=np.array([0.05, 0.1]), D=np.eye(2), reach=None)
    sets = SwitchSets.build(layers, roadmap)
    Vw = np.round(rng.uniform(0, 1, size=(3, 130)), 1)  # ties: the first maximiser must agree
    for i in range(2):
        cells, wps = sets.to_waypoint[i]
        want_v, want_a = Groups.of(cells, grid.n_cells).max(Vw[:, wps], fill=-1.0, items=wps, return_arg=True)
        got_v, got_a = sets.best_waypoint(Vw, i)
        assert np.array_equal(got_v, want_v) and np.array_equal(got_a, want_a)
        assert np.array_equal(sets.best_waypoint(Vw, i, return_arg=False), want_v)

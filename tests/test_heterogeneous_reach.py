"""Heterogeneous layers with a delta = 0 grid relation (an invariant error set).

References are independent: sampled error boxes and ellipsoid points against the switching
sets (Def. 6.1), and the closed loop of the refined heterogeneous controller.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest

from stochsynth import GridLayers, SynthesisProblem, scltl_to_dfa, simulate, synthesize
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.abstraction.kernels import kernel_deviation
from stochsynth.controller import load_controller, verify_controller
from stochsynth.roadmap import WaypointTube, build_roadmap
from stochsynth.similarity import reach_gain
from stochsynth.synthesis._evaluate import evaluate_stationary
from stochsynth.synthesis._fixed_point import iterate
from stochsynth.synthesis._operator import ProductOperator, Values
from stochsynth.synthesis._switch_sets import SwitchSets
from stochsynth.synthesis._termination import Tolerance
from stochsynth.synthesis._warm_start import solve_warm_start
from stochsynth.workflow import load_case
from support import resealed, stored_stats


@pytest.fixture(scope="module")
def hetero_reach():
    case = load_case("package_delivery_heterogeneous")
    system, regions = case.system, case.regions
    dfa = scltl_to_dfa(case.formula, atoms=regions.atoms)
    grid = Grid(case.grid.region, (140, 100))
    rel = reach_gain(system, kernel_deviation(grid, "tensor"), 0.5 * np.asarray(grid.h), steps=None, regions=regions)
    ab = build_abstraction(system, grid, InputGrid.from_box(rel.abstract_inputs, (7, 7)), kernel="tensor")
    wp = case.waypoints  # the shipped layer: goal-directed roadmap, covariance tubes
    tube = WaypointTube(K=wp.K, steps=wp.steps, delta_w=wp.delta, tube=wp.tube, input_reserve=wp.input_reserve)
    roadmap = build_roadmap(system, regions, dfa, tube=tube,
                            rng=np.random.default_rng(wp.seed), sampler=wp.roadmap_sampler(entry_box=grid.box))
    layers = GridLayers(ab, rel)
    problem = SynthesisProblem(system, dfa, regions, grid=layers, roadmap=roadmap)
    return case, layers, roadmap, problem


def test_switching_sets_hold_for_sampled_errors_and_points(hetero_reach):
    _, layers, roadmap, _ = hetero_reach
    sets = SwitchSets.build(layers, roadmap)
    grid, rng = layers.grid, np.random.default_rng(1)
    L = np.linalg.cholesky(np.asarray(roadmap.Dw, dtype=float))
    box = np.asarray(layers.reach.state_bound(None))
    # grid -> waypoint: every state related to the cell (its error in the box) lies in E(x_w)
    cells, wps = sets.to_waypoint[0]
    assert cells.size > 0
    signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)
    pick = rng.choice(cells.size, min(cells.size, 400), replace=False)
    centres = grid.centers()[cells[pick]]
    for e in np.vstack([signs * box, rng.uniform(-1, 1, (20, 2)) * box]):
        d = (centres + e - roadmap.points[wps[pick]]) @ L
        assert np.all(np.einsum("ki,ki->k", d, d) <= roadmap.eps_w**2)
    # waypoint -> grid: every point of E(x_w) lies in the grid and its own cell is among A(x_w)
    allowed = np.flatnonzero(sets.to_grid[0])
    assert allowed.size > 0
    rel_w, rel_c = sets.related[0]
    for w in allowed[:25]:
        u = rng.normal(size=(300, 2))
        u *= (rng.uniform(0, 1, (300, 1)) ** 0.5) / np.linalg.norm(u, axis=1, keepdims=True)
        x = roadmap.points[w] + roadmap.eps_w * np.linalg.solve(L.T, u.T).T  # points of {||x - x_w||_Dw <= eps_w}
        own = grid.project(x)
        assert np.all(own < grid.n_cells)
        assert np.all(np.isin(own, rel_c[rel_w == w]))


def test_heterogeneous_reach_bound_is_confirmed_by_the_closed_loop(hetero_reach):
    case, _, _, problem = hetero_reach
    res = synthesize(problem)
    assert res.certified and res.problem.kind == "heterogeneous"
    for k, x0 in enumerate(([-15.0, -15.0], [-12.0, -5.0], [0.0, -12.0])):
        bound = res.probability(x0)
        assert bound > 0.8
        out = simulate(case.system, res.controller(), np.array(x0), runs=1500, horizon=600,
                       rng=np.random.default_rng(10 + k))
        assert bound <= binomtest(out.successes, out.runs).proportion_ci(0.999, method="exact").high
        d = out.diagnostics
        assert d["switch_relation_failures"] == 0 and d["relation_losses"].sum() == 0


def test_the_discounted_solve_starts_the_evaluation_with_waypoints_and_stays_below_the_policys_values(hetero_reach):
    """The solve discounts the waypoint values as the grid's, so its last iterate (lowered by a few
    1e-8) passes the sub-solution check with waypoints too: the evaluation begins there, needs fewer
    sweeps than from 0, and stays below the policy's values (a from-0 evaluation to 1e-12, whose
    every iterate lies below them).  An iterate whose waypoint values were not discounted (as
    before) fails the check at every positive waypoint value: the evaluation is then the one from 0,
    bit for bit."""
    _, _, _, problem = hetero_reach
    res = synthesize(problem)
    gamma = res.stats.discount
    assert gamma < 1.0
    operator = ProductOperator(problem).fixed(res.policy.decisions)
    start, _ = solve_warm_start(operator, res.fixed_point_values, gamma)
    assert start is not None and np.max(start.waypoint) > 0.5
    tol = Tolerance(1e-6, 5000)
    warm = evaluate_stationary(operator, tol, solved=res.fixed_point_values, solve_discount=gamma)
    cold = evaluate_stationary(operator, tol)
    assert warm.from_solve and not cold.from_solve and warm.sweeps < cold.sweeps
    reference = iterate(operator, Tolerance(1e-12, 20_000), record=False)
    assert reference.converged
    for part in ("grid", "waypoint"):
        ours, ref, first = (np.asarray(getattr(v, part)) for v in (warm.values, reference.values, start))
        assert np.all(first <= ref + 1e-10) and np.all(ours <= ref + 1e-10), part
        assert np.max(ref - ours) < 2e-5, part
    fixed = res.fixed_point_values
    accepting = np.asarray(problem.dfa.accepting_mask)
    assert np.all(np.asarray(fixed.waypoint)[accepting] == 1.0)  # the discount is on the live rows only
    undiscounted = Values(fixed.grid, np.minimum(np.asarray(fixed.waypoint) / gamma, 1.0))
    assert solve_warm_start(operator, undiscounted, gamma) == (None, 1)
    old = evaluate_stationary(operator, tol, solved=undiscounted, solve_discount=gamma)
    assert not old.from_solve
    np.testing.assert_array_equal(old.values.waypoint, cold.values.waypoint)
    np.testing.assert_array_equal(old.values.grid, cold.values.grid)


def _grid_only_discount(self, waypoint_lag, steps_to_go, *, record):
    """``_Loop.sweep`` before the waypoint values were discounted: the discount on the grid values only."""
    from stochsynth.synthesis._fixed_point import _apply, _change

    g_new, w_new, dec = self.operator.sweep(self.values, waypoint_lag, steps_to_go, record=record)
    if self.discount != 1.0 and g_new is not None:
        g_new *= self.discount
    self.change = _change(self.values, g_new, w_new, self.live)
    self.values = _apply(self.values, g_new, w_new, self.live)
    self.sweeps += 1
    return dec


@pytest.mark.parametrize("tolerance", [1e-6, 1e-3])
def test_an_older_heterogeneous_file_verifies_bit_for_bit(tmp_path, hetero_reach, monkeypatch, tolerance):
    """A file written when the solve discounted the grid values only and the evaluation of a problem
    with waypoints began at 0 (whatever ``evaluation_seeded`` said): without ``waypoints_seeded`` it
    reads as unseeded and verify repeats that evaluation bit for bit.  Read with the new meaning, the
    loose one's iterate passes the solve start's check and the re-evaluation differs (an independent
    review measured 1.6e-3 at tolerance 1e-3)."""
    from stochsynth.synthesis import _fixed_point, _synthesize

    def from_zero(operator, tol, **kw):  # the evaluation of that time, with waypoints
        kw.pop("solved", None), kw.pop("solve_discount", None)
        return evaluate_stationary(operator, tol, **kw)

    with monkeypatch.context() as m:
        m.setattr(_fixed_point._Loop, "sweep", _grid_only_discount)
        m.setattr(_synthesize, "evaluate_stationary", from_zero)
        old = synthesize(hetero_reach[3], termination=Tolerance(tolerance, 10_000))
    assert old.stats.evaluation_seeded and old.stats.discount < 1.0
    header, stats, arrays = stored_stats(old.save(tmp_path / "new-key.ctrl"))
    assert stats.pop("waypoints_seeded") is True
    older = resealed(tmp_path / "older.ctrl", header, arrays)
    assert not load_controller(older).result.stats.evaluation_seeded
    report = verify_controller(older)
    assert report.passed and report.max_difference == 0.0, str(report)
    if tolerance == 1e-3:
        misread = verify_controller(tmp_path / "new-key.ctrl")
        assert not misread.passed and misread.max_difference > 1e-4, str(misread)

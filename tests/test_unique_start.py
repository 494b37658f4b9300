"""An undiscounted solve's iterate starts the evaluation where every step of the policy loses mass.

With ``delta > 0`` on every grid step and every waypoint edge continuing with probability below 1,
``T_pi`` has one fixed point (docs/theory/synthesis.md section 7), so a computed sub-solution lies
below the policy's values.  References: the policy's exact values, from its Markov chain written
out here with scipy.stats.norm (exact cell masses, the (eps, delta) relation's label margin) and
iterated to its fixed point; the sweeps from 0 and from 1 (which bracket the fixed point).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import norm

from stochsynth import GridLayers, LinearStochasticSystem, RegionSet, SynthesisProblem, scltl_to_dfa, synthesize
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.controller import load_controller, read_controller_file, verify_controller
from stochsynth.errors import ControllerFileError
from stochsynth.similarity import quantify
from stochsynth.synthesis import Tolerance, evaluate_policy
from stochsynth.synthesis._evaluate import evaluate_stationary
from stochsynth.synthesis._operator import ProductOperator, Values
from stochsynth.synthesis._warm_start import LiveVector, loses_mass_every_step, unique_fixed_point_start
from support import grid_layers, json_dicts, resealed, stored_stats

A1, B1, SIGMA, H, U, LOW, CELLS, EPS = 0.9, 1.0, 0.25, 0.08, 0.3, -2.0, 50, 0.045
SYS1 = LinearStochasticSystem(A=[[A1]], B=[[B1]], Bw=[[SIGMA]], states=([LOW], [LOW + CELLS * H]), inputs=([-U], [U]))
GOAL, SAFE = (0.93, 1.61), (-1.57, 1.61)
REGIONS = RegionSet({"goal": {"lower": [GOAL[0]], "upper": [GOAL[1]]},
                     "safe": {"lower": [SAFE[0]], "upper": [SAFE[1]]}})


def _problem(delta=None):
    """Lemma A.1's delta at EPS (certified), or a given one."""
    ab = build_abstraction(SYS1, Grid(SYS1.states, (CELLS,)), InputGrid.from_box(SYS1.inputs, [5]), kernel="exact")
    layers = (GridLayers(ab, quantify(SYS1, ab.deviation, EPS)) if delta is None else
              grid_layers(ab, eps=[EPS], delta=[[delta]]))
    return SynthesisProblem(SYS1, scltl_to_dfa("safe U goal", atoms=REGIONS.atoms), REGIONS, grid=layers)


@pytest.fixture(scope="module")
def result():
    return synthesize(_problem(), progress=False)


def _exact_policy_values(result):
    """``V = max(0, P W(V) - delta)`` of the policy's chain (``safe U goal``, labels within EPS),
    iterated from 0 to its fixed point, written out here (delta: the problem's)."""
    delta = float(np.asarray(result.problem.grid.delta)[0, 0])
    centres = LOW + H * (np.arange(CELLS) + 0.5)
    edges = LOW + H * np.arange(CELLS + 1)
    q = result.initial_dfa_state([0.0])
    inputs = np.asarray(result.problem.grid.abstraction.inputs.points)[:, 0]
    chosen = inputs[np.asarray(result.policy.decisions.grid_input[0, q], dtype=int)]
    mean = A1 * centres + B1 * chosen
    P = np.diff(norm.cdf((edges[None, :] - mean[:, None]) / SIGMA), axis=-1)
    lo, hi = centres - EPS, centres + EPS
    goal = (lo >= GOAL[0]) & (hi <= GOAL[1])
    trap = (hi > SAFE[1]) | ((lo < SAFE[0]) & ~((lo >= GOAL[0]) & (hi <= GOAL[1])))  # some point unsafe, not goal
    live = ~goal & ~trap
    V = np.zeros(CELLS)
    for _ in range(20000):
        W = np.where(goal, 1.0, np.where(live, V, 0.0))
        V = np.clip(P @ W - delta, 0.0, 1.0)
    assert np.max(np.abs(np.clip(P @ np.where(goal, 1.0, np.where(live, V, 0.0)) - delta, 0, 1) - V)) < 1e-15
    return q, V


def test_the_solve_iterate_starts_the_evaluation_below_the_policys_exact_values(result):
    q, exact = _exact_policy_values(result)
    assert float(np.asarray(result.problem.grid.delta)[0, 0]) > 0.01  # Lemma A.1's
    assert result.stats.discount == 1.0 and result.stats.unique_fixed_point_start
    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    assert loses_mass_every_step(operator)
    start, sweeps = unique_fixed_point_start(operator, result.fixed_point_values)
    assert start is not None and sweeps == 1
    assert np.all(np.asarray(start.grid[0, q]) <= exact + 1e-12)
    tol = Tolerance(1e-6, 5000)
    warm = evaluate_stationary(operator, tol, solved=result.fixed_point_values, solve_discount=1.0)
    before = evaluate_stationary(operator, tol, solved=result.fixed_point_values, solve_discount=1.0,
                                 unique_start=False)
    assert warm.from_solve and not warm.warm_starts and not before.from_solve
    ours = np.asarray(warm.values.grid[0, q])
    assert np.all(ours <= exact + 1e-12) and np.max(exact - ours) < 1e-5
    assert np.all(ours >= np.asarray(before.values.grid[0, q]) - 1e-7)  # as tight as before
    assert warm.sweeps <= 6 < before.sweeps
    assert np.array_equal(np.asarray(result.values.grid), np.asarray(warm.values.grid))  # what synthesize reports


def test_the_sweeps_from_zero_and_from_one_meet_one_fixed_point(result):
    """The uniqueness the start rests on, numerically: from 1 the sweeps come down to the values
    the sweeps from 0 come up to (on a lossless chain from 1 they would stay at 1 on closed sets)."""
    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    flat = LiveVector(operator)
    low, high = np.zeros(flat.size), np.ones(flat.size)
    for _ in range(3000):
        low, high = flat.apply(low), flat.apply(high)
    assert np.all(low <= high) and np.max(high - low) < 1e-9 and np.max(low) > 0.5


@pytest.mark.parametrize("kind", ["exact + 1e-4", "ones", "exact * (1 + 1e-3)"])
def test_an_optimistic_iterate_is_refused_and_the_evaluation_stays_below_the_exact_values(result, kind):
    q, exact = _exact_policy_values(result)
    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    bad = {"exact + 1e-4": np.minimum(exact + 1e-4, 1.0), "ones": np.ones(CELLS),
           "exact * (1 + 1e-3)": np.minimum(exact * (1 + 1e-3), 1.0)}[kind]
    grid = np.array(result.fixed_point_values.grid)
    grid[0, q] = bad
    optimistic = Values(grid, None)
    assert unique_fixed_point_start(operator, optimistic) == (None, 1)
    out = evaluate_stationary(operator, Tolerance(1e-6, 5000), solved=optimistic, solve_discount=1.0)
    assert np.all(np.asarray(out.values.grid[0, q]) <= exact + 1e-12)


def test_noise_alone_makes_a_delta_zero_step_lose_mass(result):
    """delta = 0: the kernel's rows keep less than 1 inside the grid, so the start is taken, and
    the values stay below the exact chain's, as close to them as the warm starts' alone."""
    lossless_relation = synthesize(_problem(delta=0.0), progress=False)
    q, exact = _exact_policy_values(lossless_relation)
    operator = ProductOperator(lossless_relation.problem).fixed(lossless_relation.policy.decisions)
    assert loses_mass_every_step(operator)
    out = evaluate_stationary(operator, Tolerance(1e-6, 5000), solved=lossless_relation.fixed_point_values,
                              solve_discount=1.0)
    before = evaluate_stationary(operator, Tolerance(1e-6, 5000), solved=lossless_relation.fixed_point_values,
                                 solve_discount=1.0, unique_start=False)
    # a slow chain (rate 0.98): the sweeps from the solve's iterate stop 5e-5 below V_pi; the
    # certified extrapolations close that in a few sweeps, as close as the warm starts alone
    assert out.from_solve and not out.warm_starts and out.sweeps < before.sweeps
    ours = np.asarray(out.values.grid[0, q])
    assert np.all(ours <= exact + 1e-12) and np.max(exact - ours) < 1e-5
    assert np.all(ours >= np.asarray(before.values.grid[0, q]) - 1e-9)


@pytest.mark.parametrize("bw", [0.0, 1e-300])
def test_a_step_without_noise_or_delta_keeps_the_earlier_starts(bw):
    """No noise (or one whose variance underflows to 0, found by a review: the rows then sum to
    exactly 1) and delta = 0: no loss, no unique start."""
    still = LinearStochasticSystem(A=[[A1]], B=[[B1]], Bw=[[bw]], states=SYS1.states, inputs=SYS1.inputs)
    ab = build_abstraction(still, Grid(still.states, (CELLS,)), InputGrid.from_box(still.inputs, [5]), kernel="exact")
    problem = SynthesisProblem(still, scltl_to_dfa("safe U goal", atoms=REGIONS.atoms), REGIONS,
                               grid=grid_layers(ab, eps=[EPS], delta=[[0.0]]))
    lossless = synthesize(problem, progress=False)
    operator = ProductOperator(lossless.problem).fixed(lossless.policy.decisions)
    assert not loses_mass_every_step(operator)
    assert unique_fixed_point_start(operator, lossless.fixed_point_values) == (None, 0)
    out = evaluate_stationary(operator, Tolerance(1e-6, 5000), solved=lossless.fixed_point_values, solve_discount=1.0)
    assert not out.from_solve
    # the reason: a deterministic step that stays in the grid keeps every constant a sub-solution
    flat = LiveVector(operator)
    ones = np.ones(flat.size)
    kept = flat.apply(ones) >= 1.0 - 1e-12
    assert kept.any() and np.max(lossless.values.grid) <= 1.0


@pytest.fixture(scope="module")
def het(hetero_roadmap_case):
    from support import solve_similar

    case, dfa, abstraction, roadmap, sim = hetero_roadmap_case
    return solve_similar(abstraction, dfa, case.regions, sim, roadmap=roadmap)


def test_with_waypoints_every_edge_must_lose_too(hetero_roadmap_case, het):
    sim = hetero_roadmap_case[4]
    operator = ProductOperator(het.problem).fixed(het.policy.decisions)
    assert float(np.min(sim.delta)) > 0 and loses_mass_every_step(operator)
    assert het.stats.evaluation_sweeps <= 8
    long, _, converged = evaluate_policy(het.problem, het.policy, termination=Tolerance(0.0, 20000),
                                         evaluation="sweeps")
    assert converged
    for kind in ("grid", "waypoint"):
        ours, ref = np.asarray(getattr(het.values, kind)), np.asarray(getattr(long, kind))
        assert np.all(ours <= ref + 1e-12) and np.max(ref - ours) < 1e-4
    operator.base.waypoint.p_edge = np.ones_like(operator.base.waypoint.p_edge)  # an edge that cannot fail
    assert not loses_mass_every_step(operator)


def test_an_older_file_verifies_bit_for_bit_and_the_key_matters(tmp_path, result, monkeypatch):
    """A file written before the unique start existed (evaluated by the warm starts, no key) reads
    without it, and verify repeats that evaluation bit for bit; read with the key, its values differ."""
    from stochsynth.synthesis import _synthesize

    def earlier(operator, tol, **kw):
        return evaluate_stationary(operator, tol, **kw, unique_start=False)

    with monkeypatch.context() as m:
        m.setattr(_synthesize, "evaluate_stationary", earlier)
        old = synthesize(_problem(), progress=False)
    path = old.save(tmp_path / "with-key.ctrl")
    header, stats, arrays = stored_stats(path)
    assert stats.pop("unique_fixed_point_start") is True
    older = resealed(tmp_path / "older.ctrl", header, arrays)
    assert not load_controller(older).result.stats.unique_fixed_point_start
    report = verify_controller(older)
    assert report.passed and report.max_difference == 0.0, str(report)
    misread = verify_controller(path)
    assert not misread.passed and misread.max_difference > 1e-9, str(misread)
    fresh = verify_controller(result.save(tmp_path / "fresh.ctrl"))
    assert fresh.passed and fresh.max_difference == 0.0, str(fresh)


def test_a_stored_iterate_without_the_problems_parts_or_shapes_is_refused_at_loading(tmp_path, het):
    """The undiscounted evaluation with waypoints now starts from the stored solve iterate: one
    without its waypoint part (or of another shape) is a damaged file, refused in one line, not a
    ValueError out of ``verify_controller``'s evaluation."""
    assert het.stats.discount == 1.0 and het.stats.evaluation_seeded and het.stats.unique_fixed_point_start
    file, arrays = read_controller_file(het.save(tmp_path / "het.ctrl"))
    header = json.loads(json.dumps(file.header))
    spec = next(v for v in json_dicts(header) if isinstance(v.get("fixed_point"), list))
    assert spec["fixed_point"] == ["grid", "waypoint"]
    spec["fixed_point"] = ["grid"]
    no_waypoints = resealed(tmp_path / "no-waypoints.ctrl", header,
                            {k: v for k, v in arrays.items() if not k.startswith("fixed_point/waypoint/")})
    narrow = {**arrays, "fixed_point/waypoint/data": arrays["fixed_point/waypoint/data"][..., :-1],
              "fixed_point/waypoint/shape": arrays["fixed_point/waypoint/shape"] - np.array([0, 1])}
    narrow = resealed(tmp_path / "narrow.ctrl", file.header, narrow)
    for path, got in ((no_waypoints, "None"), (narrow, "(")):
        with pytest.raises(ControllerFileError, match="damaged controller file: fixed_point/waypoint has shape") as info:
            load_controller(path)
        assert "\n" not in str(info.value) and f"shape {got}" in str(info.value)


def test_verify_allows_no_stored_value_above_a_recomputed_zero(tmp_path):
    """The verify margin (half the rounding slack) is earned by the lowering of values above 0; a
    recomputed 0 may be exactly 0, so a stored value above it is refused (found by a review: 5e-14
    passed), while the same raise of a value above 0 still passes."""
    from stochsynth.model import BoxRegion
    from stochsynth.synthesis._grid_backup import certified_margin

    plane = LinearStochasticSystem(A=0.8 * np.eye(2), B=np.eye(2), Bw=0.2 * np.eye(2), states=([-2, -2], [2, 2]),
                                   inputs=([-0.3, -0.3], [0.3, 0.3]))
    regions = RegionSet([BoxRegion("p1", [1, -2], [2, -1]), BoxRegion("p2", [-0.5, -0.5], [0.5, 0.5])])
    ab = build_abstraction(plane, Grid(plane.states, (16, 16)), InputGrid.from_box(plane.inputs, [3, 3]),
                           kernel="exact")
    problem = SynthesisProblem(plane, scltl_to_dfa("!p2 U p1", atoms=regions.atoms), regions,
                               grid=GridLayers(ab, quantify(plane, ab.deviation, 0.2)))
    result = synthesize(problem, progress=False)
    assert result.certified
    path = result.save(tmp_path / "fresh.ctrl")
    assert verify_controller(path).passed
    file, arrays = read_controller_file(path)
    margin = certified_margin(result.problem)
    assert margin > 0
    rows = list(arrays["values/grid/rows"])
    data = np.asarray(arrays["values/grid/data"])
    row = rows.index(int(result.dfa.live_indices[0]))
    zero, positive = data[0, row] == 0.0, (data[0, row] > 0.0) & (data[0, row] < 0.5)
    assert zero.any() and positive.any()
    for kind, where in (("zero", zero), ("positive", positive)):
        raised = data.copy()
        raised[0, row, np.flatnonzero(where)[0]] += 0.8 * margin
        crafted = resealed(tmp_path / f"{kind}.ctrl", json.loads(json.dumps(file.header)),
                           dict(arrays) | {"values/grid/data": raised})
        report = verify_controller(crafted)
        if kind == "zero":
            assert not report.passed and "exceed the recomputed ones" in str(report), str(report)
        else:
            assert report.passed, str(report)


# -- the certified extrapolation --------------------------------------------------------------------


class _Linear:
    """``x -> min(b + Q x, 1)`` on one live DFA state (the operator interface the sweeps use)."""

    live = np.array([0])

    def __init__(self, Q, b):
        self.Q, self.b = Q, b

    def initial(self):
        return Values(np.zeros((1, 1, self.b.size)), None)

    def sweep(self, latest, waypoint_lag, steps_to_go, *, record=False):
        return np.minimum(self.b + self.Q @ latest.grid[0, 0], 1.0)[None, None, :], None, None


def _two_sweeps(op, k=30):
    """The last two of ``k`` sweeps from 0."""
    x = prev = op.initial()
    for _ in range(k):
        prev = Values(x.grid.copy(), None)
        x = Values(op.sweep(x, None, None)[0], None)
    return prev, x


@pytest.mark.parametrize("seed", range(6))
def test_the_extrapolation_stays_below_the_fixed_point_and_closes_most_of_the_gap(seed):
    """A substochastic chain (one fixed point, solved exactly by numpy): from two sweeps of a slow
    iteration the extrapolated values never pass the fixed point and end far closer to it; with a
    fast mode beside the slow one the first candidates may fail their checks, never the bound."""
    from stochsynth.synthesis._extrapolation import extrapolate

    rng = np.random.default_rng(seed)
    n = 40
    Q = rng.random((n, n)) * (rng.random((n, n)) < 0.2)
    Q *= (0.97 + 0.02 * rng.random(n))[:, None] / np.maximum(Q.sum(axis=1, keepdims=True), 1e-300)
    b = 0.002 * rng.random(n) * (rng.random(n) < 0.3)
    exact = np.linalg.solve(np.eye(n) - Q, b)
    assert exact.max() < 1.0
    op = _Linear(Q, b)
    prev, x = _two_sweeps(op)
    after = Values(op.sweep(Values(x.grid.copy(), None), None, None)[0], None)
    rho = np.max(np.abs(after.grid - x.grid)) / np.max(np.abs(x.grid - prev.grid))
    out = extrapolate(op, x, after, rho, target=1e-9, max_sweeps=100)
    got = out.values.grid[0, 0]
    assert np.all(got <= exact + 1e-15)
    gap_before, gap_after = np.max(exact - after.grid[0, 0]), np.max(exact - got)
    assert out.rounds >= 1 and gap_after < 0.2 * gap_before, (gap_before, gap_after, out)


def test_an_extrapolation_past_the_fixed_point_is_refused():
    """A rate that overstates the rise: every candidate lies above the fixed point somewhere, fails
    its check, and the sweeps' own values come back unchanged."""
    from stochsynth.synthesis._extrapolation import extrapolate

    Q = np.array([[0.5, 0.0], [0.0, 0.5]])
    b = np.array([0.1, 0.2])
    op = _Linear(Q, b)
    prev, x = _two_sweeps(op, 3)
    out = extrapolate(op, prev, x, 0.99, target=0.0, max_sweeps=100)  # the true rate is 0.5
    assert out.rounds == 0 and np.array_equal(out.values.grid, x.grid)

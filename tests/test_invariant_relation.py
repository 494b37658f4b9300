"""delta = 0 for unbounded specifications: the invariant error set, the chosen gain, the bound.

References are independent: random and vertex error sequences (a linear function of a box
product peaks at a vertex), the per-step zonotopes E_t, Rakovic et al. 2005's example, a robust
dynamic programme written out here with scipy.stats.norm (exact cell masses, the invariant
margin in closed form), and the closed loop.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.stats import binomtest, norm

from stochsynth import (
    GridLayers,
    InvalidValueError,
    LinearStochasticSystem,
    RefinedController,
    RegionSet,
    SynthesisProblem,
    Tolerance,
    reach_relation,
    scltl_to_dfa,
    simulate,
    synthesize,
)
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.similarity import reach_gain
from stochsynth.similarity._reach_gain import place_real_poles
from stochsynth.synthesis import Values, optimum_bounds
from stochsynth.synthesis._operator import ProductOperator
from stochsynth.synthesis._optimum import guess_passes, guess_slack
from stochsynth.synthesis._warm_start import LiveVector
from stochsynth.workflow import parse_case, run_case

SYS2 = LinearStochasticSystem(A=[[0.9, 0.2], [-0.1, 0.7]], B=[[0.1], [1.0]], Bw=0.2 * np.eye(2),
                              C=[[1.0, 0.5], [0.0, 1.0]], states=([-3, -3], [3, 3]), inputs=([-1], [1]))
DEV, INIT = np.array([0.1, 0.05]), np.array([0.05, 0.025])


# -- the invariant outer bound ----------------------------------------------------------------------

def test_rakovic_example_box_hull():
    """Rakovic et al. 2005, sec. V: A = [[1, 1], [0, 1]], B = [1, 1]^T, K = -[1.17, 1.03], W the unit box."""
    system = LinearStochasticSystem(A=[[1.0, 1.0], [0.0, 1.0]], B=[[1.0], [1.0]], Bw=np.eye(2), C=np.eye(2),
                                    states=([-10, -10], [10, 10]), inputs=([-10], [10]))
    rel = reach_relation(system, [1.0, 1.0], [1.0, 1.0], steps=None, K=[[-1.17, -1.03]])
    np.testing.assert_allclose(rel.invariant.state, [1.2987, 2.5974], atol=5e-5)
    # the minimal RPI set's box hull by a long exact sum, computed here: never above the bound
    M = np.array([[1.0, 1.0], [0.0, 1.0]]) + np.array([[1.0], [1.0]]) @ np.array([[-1.17, -1.03]])
    hull, P = np.zeros(2), np.eye(2)
    for _ in range(400):
        hull += np.abs(P) @ np.ones(2)
        P = M @ P
    assert np.all(hull <= rel.invariant.state) and np.all(rel.invariant.state <= hull * (1 + 1e-8))


@pytest.mark.parametrize("K", [None, np.array([[-0.3, -0.4]])])
def test_vertex_sequences_never_leave_the_invariant_bounds(K):
    rel = reach_relation(SYS2, DEV, INIT, steps=None, K=K)
    inv = rel.invariant
    M = np.asarray(SYS2.A) + (0 if K is None else np.asarray(SYS2.B) @ K)
    C = np.asarray(SYS2.C)
    steps = 7  # every vertex sequence (e_0, s_1, ..., s_7): 2^16 of them, vectorised
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=2 * (steps + 1)))).reshape(-1, steps + 1, 2)
    e = signs[:, 0] * INIT
    for t in range(1, steps + 1):
        e = e @ M.T + signs[:, t] * DEV
        assert np.all(np.abs(e) <= inv.state) and np.all(np.abs(e @ C.T) <= inv.output)
        if K is not None:
            assert np.all(np.abs(e @ K.T) <= inv.input)
    # and tight: the support of F = sum_k M^k W is sum_k |v M^k| dev, attained in the limit
    exact_y, exact_x, P = np.zeros(2), np.zeros(2), np.eye(2)
    for _ in range(2000):
        exact_y += np.abs(C @ P) @ DEV
        exact_x += np.abs(P) @ DEV
        P = M @ P
    assert np.all(exact_y <= inv.output) and np.all(exact_x <= inv.state)
    np.testing.assert_allclose(inv.output, exact_y, rtol=1e-8)
    np.testing.assert_allclose(inv.state, exact_x, rtol=1e-8)


def test_random_sequences_never_leave_and_every_E_t_lies_inside():
    rng = np.random.default_rng(5)
    K = np.array([[-0.3, -0.4]])
    rel = reach_relation(SYS2, DEV, INIT, steps=None, K=K)
    finite = reach_relation(SYS2, DEV, INIT, steps=60, K=K)
    inv = rel.invariant
    assert np.all(finite.state_bounds <= inv.state) and np.all(finite.output_bounds <= inv.output)
    M = np.asarray(SYS2.A) + np.asarray(SYS2.B) @ K
    e = rng.uniform(-1, 1, (4000, 2)) * INIT
    for _ in range(300):
        e = e @ M.T + rng.choice([-1.0, 1.0], e.shape) * DEV * rng.uniform(0.9, 1.0, e.shape)
        assert np.all(np.abs(e) <= inv.state)
        assert np.all(np.abs(e @ np.asarray(SYS2.C).T) <= inv.output)
        assert np.all(np.abs(e @ K.T) <= inv.input)
    # the relation answers every step, the exact boxes first
    np.testing.assert_array_equal(rel.label_margin(0), np.minimum(rel.output_bounds[0], inv.output))
    np.testing.assert_array_equal(rel.label_margin(10**6), inv.output)
    assert rel.covers(None) and not finite.covers(None) and finite.covers(60) and not finite.covers(61)


def test_the_rounding_of_A_plus_BK_itself_is_covered():
    """Large A cancelled by B K (M = A + B K near 0.5 .. 0.97): against the exact series in rationals."""
    from fractions import Fraction

    rng = np.random.default_rng(11)
    for _ in range(100):
        a, b, m = float(rng.uniform(100, 5000)), float(rng.uniform(0.01, 1)), float(rng.uniform(0.5, 0.97))
        k = (m - a) / b
        s = LinearStochasticSystem(A=[[a]], B=[[b]], Bw=[[1.0]], C=[[1.0]], states=([-1.0], [1.0]),
                                   inputs=([-1e6], [1e6]))
        rel = reach_relation(s, [1.0], [1.0], steps=None, K=[[k]])
        exact = 1 / (1 - abs(Fraction(a) + Fraction(b) * Fraction(k)))  # sum_k |M|^k of the real M
        assert Fraction(float(rel.invariant.state[0])) >= exact
        assert Fraction(float(rel.invariant.output[0])) >= exact


def test_an_axis_without_error_keeps_a_zero_bound():
    s = LinearStochasticSystem(A=0.5 * np.eye(2), B=np.eye(2), Bw=np.eye(2), C=np.eye(2), states=([-5, -5], [5, 5]),
                               inputs=([-1, -1], [1, 1]))
    rel = reach_relation(s, [0.1, 0.0], [0.05, 0.0], steps=None)
    np.testing.assert_allclose(rel.invariant.state, [0.2, 0.0])
    assert rel.invariant.state[1] == 0.0


def test_scalar_bound_is_the_geometric_series():
    s = LinearStochasticSystem(A=[[0.5]], B=[[1.0]], Bw=[[0.1]], C=[[2.0]], states=([-1.0], [1.0]),
                               inputs=([-1.0], [1.0]))
    rel = reach_relation(s, [0.1], [0.05], steps=None, K=[[0.3]])  # M = 0.8
    assert rel.invariant.state[0] == pytest.approx(0.1 / 0.2, rel=1e-9)
    assert rel.invariant.state[0] >= 0.5 and rel.invariant.output[0] >= 1.0
    assert rel.invariant.input[0] == pytest.approx(0.3 * 0.5, rel=1e-9)
    assert rel.abstract_inputs.upper[0] <= 1.0 - 0.15


def test_an_unstable_gain_and_an_empty_input_budget_are_refused_in_one_line():
    s = LinearStochasticSystem(A=[[1.1]], B=[[1.0]], Bw=[[0.1]], C=[[1.0]], states=([-1.0], [1.0]),
                               inputs=([-0.1], [0.1]))
    with pytest.raises(InvalidValueError, match=r"spectral radius 1\.1.*not Schur stable") as info:
        reach_relation(s, [0.05], [0.05], steps=None)
    assert "\n" not in str(info.value)
    with pytest.raises(InvalidValueError, match="input") as info:  # M = 0: reach 0.5 * 0.2 > 0.1
        reach_relation(s, [0.2], [0.2], steps=None, K=[[-1.1]])
    assert "\n" not in str(info.value)
    with pytest.raises(InvalidValueError, match="no interface gain gives a usable reach relation"):
        reach_gain(s, [0.2], [0.2], steps=None)


# -- the gain chosen by the tool ---------------------------------------------------------------------

def test_gain_choice_takes_deadbeat_where_B_allows_and_records_every_candidate():
    s = LinearStochasticSystem(A=0.9 * np.eye(2), B=0.5 * np.eye(2), Bw=0.7 * np.eye(2), C=np.eye(2),
                               states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
    regions = RegionSet({"p1": {"lower": [3.0, -1.0], "upper": [5.0, 0.0]}})
    rel = reach_gain(s, [0.0353, 0.0353], [0.0177, 0.0177], steps=None, regions=regions)
    choice = rel.gain_choice
    assert choice.chosen.name == "deadbeat"
    np.testing.assert_allclose(rel.K, -1.8 * np.eye(2))
    np.testing.assert_allclose(rel.label_margin(None), [0.0353, 0.0353], rtol=1e-12)
    assert min(c.score for c in choice.candidates) == choice.chosen.score
    none = next(c for c in choice.candidates if c.name == "none")
    assert none.label_margins[0] == pytest.approx(0.353, rel=1e-3)  # 0.0353 / (1 - 0.9)
    np.testing.assert_allclose(choice.input_share_left, 1 - 1.8 * 0.0353, rtol=1e-9)
    assert "deadbeat" in choice.explain()


def test_the_output_range_of_the_state_box_is_that_of_its_corners_for_a_rotated_C():
    """``|C| width(X)`` (one helper): the gain choice's region scale without regions, and the norm that
    tops ``lmi_precisions``' search, against the outputs of the box's corners (its image's extremes)."""
    from stochsynth.similarity._checks import output_widths
    from stochsynth.similarity._precisions import _output_diameter

    c, s_ = np.cos(np.pi / 6), np.sin(np.pi / 6)
    C = np.array([[c, -s_], [s_, c]])
    s = LinearStochasticSystem(A=0.9 * np.eye(2), B=0.5 * np.eye(2), Bw=0.7 * np.eye(2), C=C,
                               states=([-5.0, -2.0], [5.0, 3.0]), inputs=([-1, -1], [1, 1]))
    outputs = np.array([C @ np.array(v) for v in itertools.product((-5.0, 5.0), (-2.0, 3.0))])
    independent = outputs.max(axis=0) - outputs.min(axis=0)  # 10 cos + 5 sin, 10 sin + 5 cos
    np.testing.assert_allclose(independent, [10 * c + 5 * s_, 10 * s_ + 5 * c], rtol=1e-14)
    np.testing.assert_allclose(output_widths(s), independent, rtol=1e-14)
    choice = reach_gain(s, [0.0353, 0.0353], [0.0177, 0.0177], steps=None).gain_choice
    np.testing.assert_allclose(choice.region_scale, independent, rtol=1e-14)
    assert _output_diameter(s) == pytest.approx(float(np.linalg.norm(independent)), rel=1e-14)


@pytest.mark.parametrize(("n", "m"), [(2, 1), (3, 1), (4, 1), (2, 2), (3, 2), (4, 2)])
def test_pole_placement_places_the_poles(n, m):
    rng = np.random.default_rng(10 * n + m)
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    poles = 0.7 * (1.0 - 0.1 * np.arange(n))
    K = place_real_poles(A, B, poles)
    assert K is not None and K.shape == (m, n)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(A + B @ K).real), np.sort(poles), atol=1e-8)
    assert np.max(np.abs(np.linalg.eigvals(A + B @ K).imag)) < 1e-8


def test_single_input_pole_placement_is_scipys_gain():
    """With one input the gain that places n poles is unique: scipy's must be the same."""
    from scipy.signal import place_poles

    rng = np.random.default_rng(3)
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 1))
    poles = np.array([0.5, 0.45, 0.4])
    np.testing.assert_allclose(place_real_poles(A, B, poles), -place_poles(A, B, poles).gain_matrix, rtol=1e-7)


def test_pole_placement_at_an_eigenvalue_of_A_and_without_controllability():
    A, B = 0.9 * np.eye(2), 0.5 * np.eye(2)
    K = place_real_poles(A, B, [0.9, 0.81])  # 0.9 is A's own eigenvalue
    assert K is not None
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(A + B @ K).real), [0.81, 0.9], atol=1e-9)
    # x2 is not controllable (its eigenvalue 2 stays): no gain places {0.5, 0.4}
    assert place_real_poles(np.diag([0.5, 2.0]), np.array([[1.0], [0.0]]), [0.5, 0.4]) is None
    # every null vector has x1 = 0 there: V is singular in floating point (inv raised LinAlgError)
    assert place_real_poles(np.diag([1.1, 0.5]), np.array([[0.0], [1.0]]), [0.1, 0.09]) is None


# -- the unbounded bound against an independent robust dynamic programme -----------------------------

A1, B1, SIGMA, K1, LOW, CELLS, U = 0.9, 1.0, 0.25, -0.6, -2.0, 50, 0.4
H = -2 * LOW / CELLS
SYS1 = LinearStochasticSystem(A=[[A1]], B=[[B1]], Bw=[[SIGMA]], C=[[1.0]], states=([LOW], [-LOW]),
                              inputs=([-U], [U]))
REGIONS = RegionSet({"goal": {"lower": [0.93], "upper": [1.61]}, "safe": {"lower": [-1.57], "upper": [1.61]}})
FORMULA = "safe U goal"


def _reference():
    """``safe U goal`` by hand: margin r = (h/2) / (1 - |a + k|) at every step, exact cell masses."""
    r = (H / 2) / (1 - abs(A1 + K1))
    centres = LOW + H * (np.arange(CELLS) + 0.5)
    edges = LOW + H * np.arange(CELLS + 1)
    u_half = U - abs(K1) * r
    inputs = np.linspace(-u_half, u_half, 11)[1::2]  # InputGrid.from_box: 5 sub-interval centres
    mean = A1 * centres[:, None] + B1 * inputs[None, :]
    P = np.diff(norm.cdf((edges[None, None, :] - mean[..., None]) / SIGMA), axis=-1)  # (cell, u, next)
    goal = (centres - r >= 0.93) & (centres + r <= 1.61)
    inside = (centres - r >= -1.57) & (centres + r <= 1.61)
    V = np.zeros(CELLS)
    for _ in range(200_000):
        W = np.where(goal, 1.0, np.where(inside, V, 0.0))
        V_new = np.max(P @ W, axis=1)
        if np.max(np.abs(V_new - V)) < 1e-15:
            break
        V = V_new
    else:
        raise AssertionError("the reference did not converge")
    return centres, V_new, r


def _problem():
    ab_grid = Grid(SYS1.states, (CELLS,))
    rel = reach_relation(SYS1, [H / 2], [H / 2], steps=None, K=[[K1]])
    ab = build_abstraction(SYS1, ab_grid, InputGrid.from_box(rel.abstract_inputs, [5]), kernel="exact")
    dfa = scltl_to_dfa(FORMULA, atoms=REGIONS.atoms)
    return SynthesisProblem(SYS1, dfa, REGIONS, grid=GridLayers(ab, rel))


def test_unbounded_values_equal_an_independent_robust_dynamic_programme():
    centres, V, r = _reference()
    assert r == pytest.approx(H / 2 / 0.7)
    res = synthesize(_problem(), termination=Tolerance(1e-12, 20_000), discount=1.0)
    q = res.initial_dfa_state([0.0])
    fixed = np.asarray(res.fixed_point_values.grid[0, q])
    np.testing.assert_allclose(fixed, V, atol=1e-9)
    certified = np.asarray(res.values.grid[0, q])
    assert np.all(certified <= V + 1e-12) and np.max(V - certified) < 1e-6
    # the default (discounted) choice of the policy certifies no more than the optimum, and nearly it
    default = synthesize(_problem())
    ours = np.asarray(default.values.grid[0, q])
    assert default.stats.discount < 1.0 and default.certified
    assert np.all(ours <= V + 1e-12) and np.max((V - ours)[np.abs(centres) < 1.2]) < 0.01


def test_the_optimums_bounds_enclose_the_independent_optimum():
    """``optimum_bounds`` of the default (discounted) policy: the reference's optimum (the robust
    programme above, converged from below to 1e-15) lies between the lower and the verified upper
    bound at every cell, and both are close to it where the values matter."""
    centres, V, _ = _reference()
    res = synthesize(_problem())
    q = res.initial_dfa_state([0.0])
    bounds = optimum_bounds(res)
    assert bounds.upper is not None and bounds.reason is None and 0 < bounds.sweeps <= max(40, res.stats.sweeps // 2)
    lower, upper = np.asarray(bounds.lower.grid[0, q]), np.asarray(bounds.upper.grid[0, q])
    certified = np.asarray(res.values.grid[0, q])
    assert np.all(certified <= lower) and np.all(lower <= V + 1e-12) and np.all(V <= upper)
    middle = np.abs(centres) < 1.2
    assert np.max((upper - V)[middle]) < 1e-3  # informative: 1.8e-4 measured
    low, high = bounds.at(res, [0.0])
    assert low == pytest.approx(res.probability([0.0]), abs=1e-3) and low <= high
    assert high >= V[np.argmin(np.abs(centres))]


def test_a_guess_below_the_optimum_never_passes_the_check():
    """The check of a guess ``U`` (``T*(U) <= U`` with the sweep's rounding), which makes it an upper
    bound: the reference's optimum raised by 0.05 passes it; lowered to 1e-7 or 1e-12 below the
    optimum at any one cell (an ``U`` that is no upper bound) it fails."""
    _, V, _ = _reference()
    res = synthesize(_problem())
    flat = LiveVector(ProductOperator(res.problem))
    slack = guess_slack(flat)
    q = res.initial_dfa_state([0.0])

    def passes(v):
        values = Values(np.array(res.values.grid, copy=True), None)
        values.grid[0, q] = v
        guess = flat.vector(values)
        return guess_passes(flat.apply(guess), guess, slack)

    high = np.minimum(V + 0.05, 1.0)
    assert passes(high)
    for cell in range(0, CELLS, 3):
        for dip in (1e-7, 1e-12):  # the second a few times the check's slack only
            lowered = high.copy()
            lowered[cell] = V[cell] - dip
            assert not passes(lowered), (cell, dip)


def test_unbounded_bound_is_confirmed_by_the_closed_loop():
    res = synthesize(_problem())
    for x0 in ([-1.3], [0.1], [0.8]):
        bound = res.probability(x0)
        out = simulate(SYS1, RefinedController(res), np.array(x0), runs=3000, horizon=1000,
                       rng=np.random.default_rng(3))
        hi = binomtest(out.successes, out.runs).proportion_ci(0.999, method="exact").high
        assert bound <= hi and out.undecided == 0
        assert out.diagnostics["relation_losses"].sum() == 0  # delta = 0 in the grid: only exits lose it


# -- "auto": the tightest relation by default ---------------------------------------------------------

def _random_case(rng, relation=None, eps=None):
    n = int(rng.integers(1, 3))
    a, b, s = rng.uniform(0.5, 1.05, n), rng.uniform(0.2, 1.0, n), rng.uniform(0.05, 0.4, n)
    g0, gw = rng.uniform(-2.5, 1.5, n), rng.uniform(0.5, 1.5, n)
    b0, bw = rng.uniform(-2.5, 1.5, n), rng.uniform(0.3, 1.0, n)
    return {"name": "random", "x0": rng.uniform(-2.5, 2.5, n).tolist(),
            "system": {"A": np.diag(a).tolist(), "B": np.diag(b).tolist(), "Bw": np.diag(s).tolist(),
                       "states": {"lower": [-3.0] * n, "upper": [3.0] * n},
                       "inputs": {"lower": [-1.0] * n, "upper": [1.0] * n}},
            "regions": {"goal": {"lower": g0.tolist(), "upper": (g0 + gw).tolist()},
                        "bad": {"lower": b0.tolist(), "upper": (b0 + bw).tolist()}},
            "spec": {"formula": "!bad U goal"},
            "grid": {"cells": [30] * n if n == 2 else [150], "inputs": [3] * n, "kernel": "tensor"},
            "synthesis": {"tolerance": 1e-7, "max_iterations": 3000},
            "simulate": {"runs": 600, "horizon": 600, "seed": 1}}


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(6))
def test_auto_certifies_at_least_the_papers_relation_and_at_most_the_closed_loop(seed):
    """Random small cases: the default relation against Lemma A.1's at several precisions."""
    rng = np.random.default_rng(100 + seed)
    base = _random_case(rng)
    report = run_case(parse_case(base, source="random"), quiet=True)
    assert report.grid.relation == "auto" and report.certified
    # the paper's relation is used only where it was computed beside a weak delta = 0 one and certified more
    g = report.grid
    assert g.relation_used == "reach" or g.relation_reason.startswith("delta = 0's label margins take")
    alone = run_case(parse_case({**base, "grid": {**base["grid"], "relation": "reach"}}, source="random"), quiet=True)
    assert alone.grid.relation_used == "reach" and report.probability_x0 >= alone.probability_x0
    sim = report.simulation
    hi = binomtest(sim.successes, sim.runs).proportion_ci(0.999, method="exact").high
    assert report.probability_x0 <= hi
    compared = 0
    for eps in (0.1, 0.25, 0.6):
        data = {k: v for k, v in base.items() if k != "simulate"}
        data["grid"] = {**base["grid"], "relation": "lmi", "eps": [eps]}
        try:
            lmi = run_case(parse_case(data, source="random"), quiet=True)
        except ValueError:  # InfeasiblePrecisionError: no delta < 1 at this precision
            continue
        if lmi.certified:
            compared += 1
            assert report.probability_x0 >= lmi.probability_x0 - 1e-6, eps
    assert compared >= 1


def test_auto_is_the_default_and_naming_eps_keeps_the_papers_relation():
    rng = np.random.default_rng(7)
    base = _random_case(rng)
    assert parse_case(base).grid.relation == "auto"
    paper = {**base, "grid": {**base["grid"], "eps": [0.3]}}
    assert parse_case(paper).grid.relation == "lmi" and parse_case(paper).grid.K is None
    from stochsynth.errors import CaseFileError

    with pytest.raises(CaseFileError, match=r"\[grid\] relation: expected 'auto' or 'lmi' or 'reach', got 'invariant'"):
        parse_case({**base, "grid": {**base["grid"], "relation": "invariant"}})
    with pytest.raises(CaseFileError, match=r"\[grid\] eps.*name eps only with relation = 'lmi'"):
        parse_case({**base, "grid": {**base["grid"], "relation": "auto", "eps": [0.3]}})


# -- the point start of an unbounded specification ---------------------------------------------------

def test_unbounded_point_start_equals_the_hand_written_reference_and_the_closed_loop():
    from stochsynth.synthesis import point_start, point_start_problem

    centres, V, _ = _reference()
    rel = reach_relation(SYS1, [H / 2], [H / 2], steps=None, K=[[K1]])
    ab = build_abstraction(SYS1, Grid(SYS1.states, (CELLS,)), InputGrid.from_box(rel.abstract_inputs, [5]),
                           kernel="exact")
    dfa = scltl_to_dfa(FORMULA, atoms=REGIONS.atoms)
    x0 = [-1.27]  # safe, off the cell centres
    sub = synthesize(point_start_problem(ab, dfa, REGIONS, x0, horizon=None, K=[[K1]]),
                     termination=Tolerance(1e-12, 20_000), discount=1.0)
    ps = point_start(sub, x0, dfa=dfa, horizon=None)
    # by hand: x1's own cell error is the half cell; V from the invariant margin after that
    edges = LOW + H * np.arange(CELLS + 1)
    goal0 = (centres - H / 2 >= 0.93) & (centres + H / 2 <= 1.61)
    safe0 = (centres - H / 2 >= -1.57) & (centres + H / 2 <= 1.61)
    W = np.where(goal0, 1.0, np.where(safe0, V, 0.0))
    inputs = np.asarray(ab.inputs.points)[:, 0]
    first = np.diff(norm.cdf((edges[None, :] - (A1 * x0[0] + B1 * inputs)[:, None]) / SIGMA), axis=-1)
    reference = float(np.max(first @ W))
    assert ps.horizon is None and ps.sub_steps == "unbounded"
    assert ps.bound <= reference + 1e-12 and ps.bound == pytest.approx(reference, abs=1e-8)
    # the closed loop of the default (discounted) choice of the policy: decided within 400 steps
    fast = point_start(synthesize(point_start_problem(ab, dfa, REGIONS, x0, horizon=None, K=[[K1]])), x0, dfa=dfa,
                       horizon=None)
    assert fast.bound <= ps.bound + 1e-12 and fast.bound > ps.bound - 0.01
    out = simulate(SYS1, fast.controller(), np.array(x0), runs=3000, horizon=400, rng=np.random.default_rng(4))
    assert out.bound == fast.bound and out.undecided <= 3
    assert fast.bound <= binomtest(out.successes, out.runs).proportion_ci(0.999, method="exact").high

"""The point start: an exact first step from x0, then a re-rooted grid sub-problem from x1.

References are independent: the point-start bound written out by hand with scipy.stats.norm
(a robust dynamic programme for the sub-problem, margins from the closed form, exact Gaussian
first-step masses), the closed loop, and the plain cell start on examples.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest, norm

from stochsynth import (
    GridLayers,
    InvalidValueError,
    LinearStochasticSystem,
    RegionSet,
    SynthesisProblem,
    quantify,
    reach_relation,
    scltl_to_dfa,
    simulate,
    synthesize,
)
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.controller import PointStartController
from stochsynth.errors import ShapeError, SpecificationError
from stochsynth.synthesis import first_label_state, point_start, point_start_problem


def _model(a, sigma, low, high, cells, u_max):
    system = LinearStochasticSystem(A=[[a]], B=[[1.0]], Bw=[[sigma]], C=[[1.0]], states=([low], [high]),
                                    inputs=([-u_max], [u_max]))
    ab = build_abstraction(system, Grid(system.states, (cells,)), InputGrid.from_box(system.inputs, [5]),
                           kernel="exact")
    return system, ab


# A1 of tests/test_reach_relation.py: x+ = 0.95 x + u + 0.3 w on [-2, 2] (40 cells), safe [-1, 1]
SYS1, AB1 = _model(0.95, 0.3, -2.0, 2.0, 40, 0.2)
SAFE1 = RegionSet({"safe": {"lower": [-1.0], "upper": [1.0]}})
# the grid [-1.5, 1.5] need not hold x0 = -3: x+ = 0.5 x + u + 0.3 w, U = [-1, 1], safe [-4, 1.2]
SYS2, AB2 = _model(0.5, 0.3, -1.5, 1.5, 30, 1.0)
SAFE2 = RegionSet({"safe": {"lower": [-4.0], "upper": [1.2]}})


def _reference_bound(a, sigma, low, high, cells, u_max, safe, x0, steps, pad=0.0):
    """``G<=steps safe`` from the point x0, by hand.

    Sub-problem (``steps - 1`` steps from x1, x1's cell error h/2): margins
    ``r_t = a^t h/2 + sum_{k<t} a^k h/2``; ``V`` by the robust recursion with successors labelled
    at step t; ``W_j = [cell j surely safe with r_0] V_j``; then the exact first step.
    ``pad`` widens every margin: a cell whose box just touches the safe set's edge (a tie in
    exact arithmetic) is then unsafe, as in the tool, whose margins are padded by the rounding of
    the grid's coordinates.
    """
    h = (high - low) / cells
    centres = low + h * (np.arange(cells) + 0.5)
    edges = low + h * np.arange(cells + 1)
    inputs = np.linspace(-u_max, u_max, 11)[1::2]  # InputGrid.from_box: centres of 5 sub-intervals
    sub = steps - 1
    r = [h / 2 * a**t + sum(h / 2 * a**k for k in range(t)) + pad for t in range(sub + 1)]

    def surely_safe(t):
        return (centres - r[t] >= safe[0]) & (centres + r[t] <= safe[1])

    mean = a * centres[:, None] + inputs[None, :]
    P = np.diff(norm.cdf((edges[None, None, :] - mean[..., None]) / sigma), axis=-1)  # (cell, u, next)
    V = np.ones(cells)
    for t in range(sub, 0, -1):
        V = np.max(P @ (surely_safe(t) * V), axis=1)
    W = surely_safe(0) * V
    first = np.diff(norm.cdf((edges[None, :] - (a * x0 + inputs)[:, None]) / sigma), axis=-1)  # (u, cell)
    values = first @ W
    return float(values.max()), inputs[int(np.argmax(values))]


def _point_start(system, ab, safe, x0, steps, formula=None):
    dfa = scltl_to_dfa(formula or f"G<={steps} safe", atoms=safe.atoms)
    sub = synthesize(point_start_problem(ab, dfa, safe, [x0], horizon=steps))
    return dfa, sub, point_start(sub, [x0], dfa=dfa, horizon=steps, regions=safe)


@pytest.mark.parametrize("x0", [0.62, 0.01, -0.9, 0.97])
def test_bound_equals_the_bound_written_out_by_hand(x0):
    _, sub, ps = _point_start(SYS1, AB1, SAFE1, x0, 3)
    ref, u = _reference_bound(0.95, 0.3, -2.0, 2.0, 40, 0.2, (-1.0, 1.0), x0, 3)
    padded, _ = _reference_bound(0.95, 0.3, -2.0, 2.0, 40, 0.2, (-1.0, 1.0), x0, 3, pad=1e-9)
    assert sub.certified and ps.certified
    assert ps.bound <= ref + 1e-12  # never above the exact value
    assert ps.bound == pytest.approx(padded, abs=1e-9)
    assert ps.u[0] == pytest.approx(u) and 0.999 < ps.first_masses_total <= 1.0


@pytest.mark.parametrize("x0, steps", [(-3.0, 3), (-2.6, 4), (0.5, 2)])
def test_x0_outside_the_grid_uses_only_where_x1_goes(x0, steps):
    _, sub, ps = _point_start(SYS2, AB2, SAFE2, x0, steps)
    ref, _ = _reference_bound(0.5, 0.3, -1.5, 1.5, 30, 1.0, (-4.0, 1.2), x0, steps)
    padded, _ = _reference_bound(0.5, 0.3, -1.5, 1.5, 30, 1.0, (-4.0, 1.2), x0, steps, pad=1e-9)
    assert ps.bound <= ref + 1e-12
    assert ps.bound == pytest.approx(padded, abs=1e-9)
    if not -1.5 <= x0 <= 1.5:
        assert ps.bound > 0.3  # the plain start has nothing there
        assert ps.first_masses_total < 1.0


def test_horizon_one_needs_only_the_first_step():
    _, sub, ps = _point_start(SYS1, AB1, SAFE1, 0.3, 1)
    ref, _ = _reference_bound(0.95, 0.3, -2.0, 2.0, 40, 0.2, (-1.0, 1.0), 0.3, 1)
    padded, _ = _reference_bound(0.95, 0.3, -2.0, 2.0, 40, 0.2, (-1.0, 1.0), 0.3, 1, pad=1e-9)
    assert ps.bound == pytest.approx(padded, abs=1e-9) and ps.bound <= ref + 1e-12


def test_accepting_and_trap_first_states_need_no_step():
    dfa, sub, ps = _point_start(SYS1, AB1, SAFE1, 1.5, 3)  # x0 unsafe: a trap at once
    assert ps.bound == 0.0 and ps.u is None and dfa.trap_mask[ps.q]
    dfa, sub, ps = _point_start(SYS1, AB1, SAFE1, 0.0, 2, formula="F<=2 safe")  # already accepted
    assert ps.bound == 1.0 and ps.u is None and dfa.accepting_mask[ps.q]
    assert "accepting" in ps.explain()


def test_point_start_against_the_plain_cell_start_on_examples():
    """At cell centres well inside the grid the exact first step is not worse here.

    Not a theorem: near a cell's edge the plain start's abstract mean (from the centre) can do
    better, e.g. x0 = -0.9 on the lower edge of its cell (checked below).
    """
    full = synthesize(SynthesisProblem(SYS1, scltl_to_dfa("G<=3 safe", atoms=SAFE1.atoms), SAFE1,
                                       grid=GridLayers(AB1, reach_relation(SYS1, AB1.deviation,
                                                                           0.5 * np.asarray(AB1.grid.h), steps=3)),
                                       horizon=3))
    for x0 in (-0.85, -0.55, -0.05, 0.35, 0.65, 0.85):
        _, _, ps = _point_start(SYS1, AB1, SAFE1, x0, 3)
        assert ps.bound >= full.probability([x0]) - 1e-12
    _, _, edge = _point_start(SYS1, AB1, SAFE1, -0.9, 3)
    assert edge.bound < full.probability([-0.9])  # the counterexample to "always better"


@pytest.mark.parametrize("system, ab, safe, x0, steps", [
    (SYS1, AB1, SAFE1, 0.62, 3),
    (SYS1, AB1, SAFE1, -0.9, 3),
    (SYS2, AB2, SAFE2, -3.0, 3),
])
def test_bound_is_confirmed_by_the_closed_loop(system, ab, safe, x0, steps):
    _, _, ps = _point_start(system, ab, safe, x0, steps)
    out = simulate(system, PointStartController(ps), np.array([x0]), runs=4000, horizon=steps,
                   rng=np.random.default_rng(2), keep_trajectories=True)
    hi = binomtest(out.successes, out.runs).proportion_ci(0.99, method="exact").high
    assert out.bound == ps.bound and out.bound_certified
    assert ps.bound <= hi
    # delta = 0 and an exact first step: the relation is lost only by runs that left the grid
    # (failures in the bound)
    lost = np.flatnonzero(out.violations > 0)
    outside = np.abs(out.trajectories[lost, 1:, 0]) > ab.grid.upper[0]
    assert np.all(np.nan_to_num(outside, nan=0).any(axis=1) | ~out.satisfied[lost])


def test_controller_applies_the_first_input_then_the_inner_controller():
    dfa, sub, ps = _point_start(SYS1, AB1, SAFE1, 0.62, 3)
    c = PointStartController(ps)
    state = c.start(np.array([[0.62], [0.62]]))
    assert state.q.tolist() == [ps.q, ps.q]
    np.testing.assert_array_equal(c.control(state, np.array([0, 1]), 0, np.array([[0.62], [0.62]])), [ps.u, ps.u])
    x1 = np.array([[0.3], [1.4]])
    c.observe(state, np.array([0, 1]), 0, np.array([[0.62], [0.62]]), np.array([ps.u, ps.u]), x1,
              rng=np.random.default_rng(0))
    label = SAFE1.label(x1)
    assert state.q.tolist() == [int(dfa.table[ps.q, label[0]]), int(dfa.table[ps.q, label[1]])]
    assert dfa.trap_mask[state.q[1]]  # 1.4 is unsafe
    u1 = c.control(state, np.array([0]), 1, x1[:1])
    inner = PointStartController(ps).inner
    s = inner.start(x1[:1])
    np.testing.assert_array_equal(u1, inner.control(s, np.array([0]), 0, x1[:1]))
    with pytest.raises(InvalidValueError, match="label leads to"):
        c.start(np.array([1.5]))  # unsafe at t = 0: another first DFA state than the sub-problem's


def test_dfa_rerooting_keeps_the_automaton():
    dfa = scltl_to_dfa("G<=3 safe", atoms=SAFE1.atoms)
    q = int(dfa.table[dfa.initial_index, 1])
    sub = dfa.rerooted(dfa.states[q])
    assert sub.initial_index == q and sub.states == dfa.states and sub.accepting == dfa.accepting
    assert np.array_equal(sub.table, dfa.table) and sub.traps == dfa.traps and sub.labels == dfa.labels
    assert dfa.rerooted(q).initial == dfa.states[q]
    with pytest.raises(SpecificationError, match="unknown DFA state"):
        dfa.rerooted("nope")
    with pytest.raises(SpecificationError, match="outside"):
        dfa.rerooted(99)


def test_first_label_state_reads_x0_exactly():
    dfa = scltl_to_dfa("G<=3 safe", atoms=SAFE1.atoms)
    assert first_label_state(dfa, SAFE1, SYS1, [1.0]) == int(dfa.table[dfa.initial_index, 1])
    assert dfa.trap_mask[first_label_state(dfa, SAFE1, SYS1, [1.0 + 1e-12])]


# -- bad input -------------------------------------------------------------------------------

def test_bad_input_is_refused_with_a_clear_message():
    dfa, sub, _ = _point_start(SYS1, AB1, SAFE1, 0.62, 3)
    with pytest.raises(ShapeError, match=r"x0 must have length 1"):
        point_start(sub, [0.62, 0.0], dfa=dfa, horizon=3)
    with pytest.raises(InvalidValueError, match="needs the sub-problem's horizon 3, the result has 2"):
        point_start(sub, [0.62], dfa=dfa, horizon=4)
    with pytest.raises(InvalidValueError, match="horizon"):
        point_start(sub, [0.62], dfa=dfa, horizon=0)
    with pytest.raises(InvalidValueError, match="x0's label leads to"):
        point_start(sub, [1.5], dfa=dfa, horizon=3)  # another first DFA state than the sub-problem's
    other = scltl_to_dfa("G<=4 safe", atoms=SAFE1.atoms)
    with pytest.raises(InvalidValueError, match="not the given DFA re-rooted"):
        point_start(sub, [0.62], dfa=other, horizon=3)
    with pytest.raises(InvalidValueError, match="other regions"):
        point_start(sub, [0.62], dfa=dfa, horizon=3, regions=SAFE2)
    with pytest.raises(InvalidValueError, match="must be a SynthesisResult"):
        point_start("result", [0.62], dfa=dfa, horizon=3)
    with pytest.raises(InvalidValueError, match="horizon"):
        point_start_problem(AB1, dfa, SAFE1, [0.62], horizon=0)


def test_a_result_without_a_reach_relation_is_refused():
    dfa = scltl_to_dfa("G<=3 safe", atoms=SAFE1.atoms)
    q = first_label_state(dfa, SAFE1, SYS1, [0.2])
    lmi = synthesize(SynthesisProblem(SYS1, dfa.rerooted(q), SAFE1, grid=GridLayers(AB1, quantify(SYS1, AB1.deviation, 0.25)),
                                      horizon=2))
    with pytest.raises(InvalidValueError, match="reach relation"):
        point_start(lmi, [0.2], dfa=dfa, horizon=3)


#: Correlated noise (rho = 0.5) on [-1, 1]^2 with 10 x 10 cells: safe [-0.8, 0.8]^2 lies on cell faces.
CORR_SYS = LinearStochasticSystem(A=0.9 * np.eye(2), B=np.eye(2), noise_cov=[[0.04, 0.02], [0.02, 0.04]],
                                  C=np.eye(2), states=([-1, -1], [1, 1]), inputs=([-0.1, -0.1], [0.1, 0.1]))
CORR_SAFE = RegionSet({"safe": {"lower": [-0.8, -0.8], "upper": [0.8, 0.8]}})


def _correlated_point_start(x0, steps):
    ab = build_abstraction(CORR_SYS, Grid(CORR_SYS.states, (10, 10)), InputGrid.from_box(CORR_SYS.inputs, [3, 3]),
                           kernel="exact")
    dfa = scltl_to_dfa(f"G<={steps} safe", atoms=CORR_SAFE.atoms)
    sub = synthesize(point_start_problem(ab, dfa, CORR_SAFE, x0, horizon=steps))
    return ab, point_start(sub, x0, dfa=dfa, horizon=steps, regions=CORR_SAFE)


@pytest.mark.parametrize("x0", [[0.0, 0.0], [0.5, -0.3], [-0.7, -0.7]])
def test_correlated_first_step_equals_the_exact_bivariate_mass(x0):
    """G<=1 safe: the sub-problem has no step, so the bound is max_u P(x1 in the cells surely safe
    from their centre with the half cell (the tool pads its margins by the coordinates' rounding,
    so the border cells on the faces -0.8, 0.8 are out): the rectangle [-0.6, 0.6]^2), written with
    scipy's bivariate normal CDF."""
    from scipy.stats import multivariate_normal

    _, ps = _correlated_point_start(x0, 1)
    cov = np.asarray(CORR_SYS.Bw @ CORR_SYS.Bw.T)

    def box_mass(u, half):
        F = multivariate_normal(mean=0.9 * np.asarray(x0) + u, cov=cov, abseps=1e-12, releps=1e-12).cdf
        return F([half, half]) - F([-half, half]) - F([half, -half]) + F([-half, -half])

    points = InputGrid.from_box(CORR_SYS.inputs, [3, 3]).points
    refs = [box_mass(u, 0.6) for u in points]
    ref, best = max(refs), int(np.argmax(refs))
    assert ps.certified and 0.2 < ps.bound <= ref + 1e-13
    assert ps.bound >= ref - 1e-11  # only the window's truncation, the ellipse and the margins are lost
    assert ps.u == pytest.approx(points[best])
    inside = box_mass(points[best], 1.0)  # P(x1 in the grid [-1, 1]^2)
    assert inside - 1e-6 <= ps.first_masses_total <= inside + 1e-9


@pytest.mark.parametrize("x0", [[0.0, 0.0], [-0.5, 0.6]])
def test_correlated_point_start_is_confirmed_by_the_closed_loop(x0):
    ab, ps = _correlated_point_start(x0, 3)
    out = simulate(CORR_SYS, PointStartController(ps), np.array(x0), runs=4000, horizon=3,
                   rng=np.random.default_rng(5))
    hi = binomtest(out.successes, out.runs).proportion_ci(0.99, method="exact").high
    assert ps.certified and out.bound == ps.bound and 0.1 < ps.bound <= hi


def _threshold(grid, j: int, axis: int) -> float:
    """The smallest float the grid locates in a cell of index >= j along ``axis`` (near its edge)."""
    t = float(grid.lower[axis] + j * grid.h[axis])
    point = np.zeros((1, grid.dim))

    def index(v):
        point[0, axis] = v
        return int(grid.lattice_index(point)[0, axis])

    while index(t) >= j:
        t = float(np.nextafter(t, -np.inf))
    while index(t) < j:
        t = float(np.nextafter(t, np.inf))
    return t


@pytest.mark.parametrize("x0", [0.6 / 0.9, float(np.nextafter(0.6 / 0.9, 1.0)), float(np.nextafter(0.6 / 0.9, 0.0))])
def test_correlated_first_step_pays_for_edges_moved_by_rounding(x0):
    """sigma = 1e-13 with the mean on the face 0.6 of the cells surely safe (rows 2..7): where the
    point is located is decided within a few ulps, and the bound must stay below the exact mass,
    computed with exact rationals for the mean and the grid's own float thresholds (helper
    review: without the slab term the bound was 4.6e-4 above it)."""
    from fractions import Fraction
    from math import erfc, sqrt

    sigma = 1e-13
    system = LinearStochasticSystem(A=0.9 * np.eye(2), B=np.eye(2), noise_cov=sigma**2 * np.array([[1.0, 0.9], [0.9, 1.0]]),
                                    C=np.eye(2), states=([-1, -1], [1, 1]), inputs=([0.0, 0.0], [0.0, 0.0]))
    ab = build_abstraction(system, Grid(system.states, (10, 10)), InputGrid.from_box(system.inputs, [1, 1]),
                           kernel="exact", truncation=1e-9)
    dfa = scltl_to_dfa("G<=1 safe", atoms=CORR_SAFE.atoms)
    sub = synthesize(point_start_problem(ab, dfa, CORR_SAFE, [x0, 0.0], horizon=1))
    ps = point_start(sub, [x0, 0.0], dfa=dfa, horizon=1, regions=CORR_SAFE)
    mean = Fraction(float(system.A[0, 0])) * Fraction(x0)

    def cdf(t):
        return 0.5 * erfc(-float((Fraction(t) - mean) / Fraction(np.sqrt(system.noise_cov[0, 0])) ) / sqrt(2.0))

    exact = cdf(_threshold(ab.grid, 8, 0)) - cdf(_threshold(ab.grid, 2, 0))  # axis 1: both cells at 0 are safe
    assert ps.certified and 0.4 < ps.bound <= exact  # the slabs of 2 d_i phi(0) / sigma cost about 0.04 per axis here


def test_correlated_pair_beside_a_noiseless_axis():
    """Noise on (x1, x2) correlated, none on x3: x3's mass sits at its mean, like the diagonal path's."""
    from scipy.stats import multivariate_normal

    system = LinearStochasticSystem(A=0.9 * np.eye(3), B=np.eye(3), Bw=[[0.2, 0, 0], [0.1, 0.2, 0], [0, 0, 0]],
                                    C=np.eye(3), states=([-1] * 3, [1] * 3), inputs=([0.0] * 3, [0.0] * 3))
    regions = RegionSet({"safe": {"lower": [-0.6] * 3, "upper": [0.6] * 3}})
    ab = build_abstraction(system, Grid(system.states, (10, 10, 10)), InputGrid.from_box(system.inputs, [1] * 3),
                           kernel="exact")
    dfa = scltl_to_dfa("G<=1 safe", atoms=regions.atoms)
    x0 = [0.1, 0.0, 0.05]
    sub = synthesize(point_start_problem(ab, dfa, regions, x0, horizon=1))
    ps = point_start(sub, x0, dfa=dfa, horizon=1, regions=regions)
    cov = (system.Bw @ system.Bw.T)[:2, :2]
    F = multivariate_normal(mean=0.9 * np.asarray(x0[:2]), cov=cov, abseps=1e-12, releps=1e-12).cdf
    ref = F([0.4, 0.4]) - F([-0.4, 0.4]) - F([0.4, -0.4]) + F([-0.4, -0.4])  # cells surely in [-0.6, 0.6]: [-0.4, 0.4]
    assert ps.certified and ref - 1e-9 <= ps.bound <= ref + 1e-13  # x1_3 = 0.045 inside


def test_a_noiseless_axis_on_a_rounded_edge_is_paid_for():
    """x1_3 = a x3 is located in row 7 ([0.4, 0.6), not surely safe), but lies below the computed
    edge -1 + 7 h of that row: the noiseless axis's slab must take the whole mass (helper-9 review:
    without it the bound was 0.87; the exact bound is 0)."""
    a, x3 = 0.7395035642518034, 0.5409034105260901
    A = 0.9 * np.eye(3)
    A[2, 2] = a
    system = LinearStochasticSystem(A=A, B=np.eye(3), Bw=[[0.2, 0, 0], [0.1, 0.2, 0], [0, 0, 0]],
                                    C=np.eye(3), states=([-1] * 3, [1] * 3), inputs=([0.0] * 3, [0.0] * 3))
    regions = RegionSet({"safe": {"lower": [-0.6] * 3, "upper": [0.6] * 3}})
    ab = build_abstraction(system, Grid(system.states, (10, 10, 10)), InputGrid.from_box(system.inputs, [1] * 3),
                           kernel="exact")
    assert ab.grid.lattice_index(np.array([[0.0, 0.0, a * x3]]))[0, 2] == 7 and a * x3 < -1.0 + 7 * 0.2  # the premise
    dfa = scltl_to_dfa("G<=1 safe", atoms=regions.atoms)
    x0 = [0.1, 0.0, x3]
    ps = point_start(synthesize(point_start_problem(ab, dfa, regions, x0, horizon=1)), x0, dfa=dfa, horizon=1,
                     regions=regions)
    assert ps.certified and ps.bound == 0.0


def test_case_file_point_start_with_correlated_noise_runs_unbounded():
    """An unbounded reach-avoid with correlated noise from x0 outside the grid, as a user writes it."""
    from stochsynth.workflow import parse_case, run_case

    case = {"name": "corr-point", "x0": [-1.6, 0.3],
            "system": {"A": [[0.9, 0.0], [0.0, 0.9]], "B": [[1.0, 0.0], [0.0, 1.0]],
                       "noise_cov": [[0.02, 0.012], [0.012, 0.02]], "C": [[1.0, 0.0], [0.0, 1.0]],
                       "states": {"lower": [-2.0, -1.0], "upper": [1.0, 1.0]},
                       "inputs": {"lower": [-0.3, -0.3], "upper": [0.3, 0.3]}},
            "regions": {"goal": {"lower": [0.4, -0.3], "upper": [0.8, 0.3]},
                        "bad": {"lower": [-0.4, 0.2], "upper": [0.0, 1.0]}},
            "spec": {"formula": "!bad U goal"},
            "grid": {"cells": [30, 20], "inputs": [5, 5], "kernel": "exact", "start": "point",
                     "region": {"lower": [-1.5, -1.0], "upper": [1.0, 1.0]}},
            "simulate": {"runs": 2000, "horizon": 200, "seed": 3}}
    report = run_case(parse_case(case, source="corr-point"), quiet=True)
    assert report.certified and report.bound.start is not None and "exact first step from x0" in report.bound.start
    sim = report.simulation
    assert sim is not None and 0.5 < report.probability_x0 <= sim.ci_high


# -- the case file: [grid] start = "point" ----------------------------------------------------------

POINT_CASE = """
name = "point-1d"
{x0}
[system]
A = [[0.5]]
B = [[1.0]]
Bw = [[0.3]]
states = {{ lower = [-4.0], upper = [1.5] }}
inputs = {{ lower = [-1.0], upper = [1.0] }}
[regions]
safe = {{ lower = [-4.0], upper = [1.2] }}
[spec]
formula = "G<=3 safe"
horizon = 3
[grid]
cells = [30]
inputs = [5]
region = {{ lower = [-1.5], upper = [1.5] }}
kernel = "exact"
{relation}
start = "point"
"""


def _point_case(tmp_path, x0='x0 = [-3.0]', relation='relation = "reach"', simulate=True):
    from stochsynth.workflow import load_case

    p = tmp_path / "point.toml"
    text = POINT_CASE.format(x0=x0, relation=relation)
    p.write_text(text + ("\n[simulate]\nruns = 4000\nseed = 1\n" if simulate else ""))
    return load_case(p)


def test_case_file_point_start_from_x0_outside_the_grid(tmp_path):
    from stochsynth.workflow import format_summary, run_case

    report = run_case(_point_case(tmp_path), quiet=True, out=tmp_path / "out")
    assert (tmp_path / "out" / "values.png").is_file() and "values.png" in report.plots
    padded, _ = _reference_bound(0.5, 0.3, -1.5, 1.5, 30, 1.0, (-4.0, 1.2), -3.0, 3, pad=1e-9)
    assert report.certified and report.probability_x0 == pytest.approx(padded, abs=1e-9)
    assert report.probability_x0 > 0.3  # x0 = -3 is outside the grid [-1.5, 1.5]
    sim = report.simulation
    assert sim is not None and report.probability_x0 <= sim.ci_high
    assert report.bound.start is not None and "exact first step from x0" in report.bound.start
    assert "point start" in format_summary(report)


@pytest.mark.parametrize("kwargs, match", [
    (dict(relation='relation = "lmi"\neps = [0.1]'), r"\[grid\] start.*'point' needs a delta = 0 relation"),
    (dict(x0="", simulate=False), r"x0.*required by \[grid\] start = 'point'"),
])
def test_case_file_point_start_is_refused_where_it_cannot_hold(tmp_path, kwargs, match):
    from stochsynth import CaseFileError

    with pytest.raises(CaseFileError, match=match):
        _point_case(tmp_path, **kwargs)


# -- one result per run: the point start is the result (issue: controllers a user can keep) -----

#: A drift that no input in U can hold: x+ = x + u + 0.36 + 0.02 w, |u| <= 0.05, G<=6 safe.
DRIFT_CASE = {
    "name": "drift-1d", "x0": [-0.9],
    "system": {"A": [[1.0]], "B": [[1.0]], "offset": [0.36], "Bw": [[0.02]], "C": [[1.0]],
               "states": {"lower": [-1.5], "upper": [1.5]}, "inputs": {"lower": [-0.05], "upper": [0.05]}},
    "regions": {"safe": {"lower": [-1.0], "upper": [0.8]}},
    "spec": {"formula": "G<=6 safe", "horizon": 6},
    "grid": {"cells": [60], "inputs": [3], "kernel": "exact", "relation": "reach", "start": "point"},
    "simulate": {"runs": 2000, "horizon": 6, "seed": 0},
}


def _drift_truth_upper_bound() -> float:
    """Any controller: x6 >= x0 + 6 (0.36 - 0.05) + 0.02 (w1 + ... + w6), and x6 <= 0.8 is needed."""
    return float(norm.cdf((0.8 - (-0.9) - 6 * 0.31) / (0.02 * np.sqrt(6))))


def test_point_start_run_reports_one_result_whose_numbers_are_its_own(tmp_path):
    import json

    from stochsynth import RefinedController
    from stochsynth.report import plot_values
    from stochsynth.workflow import format_summary, parse_case, report_to_json, run_case, save_values

    case = parse_case(DRIFT_CASE, source="drift")
    report = run_case(case, quiet=True, out=tmp_path)
    result = report.result
    truth = _drift_truth_upper_bound()  # 5.5e-4
    assert report.probability_x0 <= truth
    # the run's result answers the printed number (the sub-problem's own start gave 0.76 here)
    assert result.probability(case.x0) == report.probability_x0
    assert result.sub_result.probability(case.x0) > 10 * truth  # what used to be reported
    # no per-cell bound of the formula is shown; the sub-problem's are labelled as its own
    summary = format_summary(report)
    assert "bound over cells (from each cell)" not in summary
    assert "sub-problem over cells" in summary and "not bounds of the formula" in summary
    doc = report_to_json(report)
    assert doc["bound"]["value_stats"] is None and "x1" in doc["bound"]["sub_problem"]["note"]
    assert doc["bound"]["sub_problem"]["horizon"] == 5
    assert json.loads((tmp_path / "report.json").read_text())["bound"]["value_stats"] is None
    with np.load(save_values(report, tmp_path / "v.npz")) as arrays:
        assert "values" not in arrays and "sub_problem_values" in arrays
        assert float(arrays["point_start_bound"]) == report.probability_x0
    title = plot_values(result)._suptitle.get_text()
    assert title.startswith("Point start's sub-problem: from x1")
    with pytest.raises(InvalidValueError, match="from x0 only"):
        result.value_stats()
    # the controller of the result attains (here: does not beat) the bound; the sub-problem's is refused
    with pytest.raises(InvalidValueError, match="result.controller"):
        RefinedController(result)
    out = simulate(case.system, result.controller(), np.asarray(case.x0), runs=2000, horizon=6,
                   rng=np.random.default_rng(0))
    assert out.bound == report.probability_x0
    assert out.successes == 0 and report.simulation.successes == 0


def test_point_start_result_answers_other_starts_with_the_same_first_label():
    dfa, sub, ps = _point_start(SYS1, AB1, SAFE1, 0.62, 3)
    other = point_start(sub, [0.1], dfa=dfa, horizon=3)
    assert ps.probability([0.1]) == other.bound and ps.probability() == ps.bound
    assert ps.at([0.62]) is ps
    c = ps.controller()
    state = c.start(np.array([[0.62], [0.1]]))
    np.testing.assert_array_equal(state.bound, [ps.bound, other.bound])
    np.testing.assert_array_equal(c.control(state, np.array([0, 1]), 0, np.array([[0.62], [0.1]])), [ps.u, other.u])
    with pytest.raises(InvalidValueError, match="label leads to"):
        ps.probability([1.5])  # unsafe: its first label leads to the trap, not the sub-problem's state

"""The reach relation (delta = 0, per-step error boxes): bounds, labels, synthesis, closed loop.

References are independent: the worst error over every vertex sequence of the snap errors
(a linear function of a box product peaks at a vertex), box tests against sampled points, a
robust dynamic programme written out in the test with scipy.stats.norm, and the closed loop.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.stats import binomtest, norm

from stochsynth import (
    CaseFileError,
    GridLayers,
    InvalidValueError,
    LinearStochasticSystem,
    RefinedController,
    RegionSet,
    SynthesisProblem,
    reach_relation,
    scltl_to_dfa,
    simulate,
    synthesize,
)
from stochsynth.abstraction import Grid, InputGrid, TensorSettings, build_abstraction
from stochsynth.errors import InputMarginError
from stochsynth.model import BoxMargin, BoxRegion, PolytopeRegion
from stochsynth.workflow import load_case, run_case

SYS2 = LinearStochasticSystem(A=[[0.9, 0.2], [-0.1, 0.7]], B=[[0.1], [1.0]], Bw=0.2 * np.eye(2),
                              C=[[1.0, 0.5], [0.0, 1.0]], states=([-3, -3], [3, 3]), inputs=([-1], [1]))


def _worst_over_vertices(system, K, dev, init, steps):
    """max |e_t|, |C e_t|, |K e_t| over every vertex sequence (e_0, s_0, ..., s_{t-1})."""
    M = np.asarray(system.A) + (0 if K is None else np.asarray(system.B) @ K)
    n = M.shape[0]
    C = np.asarray(system.C)
    worst_x = np.zeros((steps + 1, n))
    worst_y = np.zeros((steps + 1, C.shape[0]))
    worst_u = np.zeros(system.m)
    for signs in itertools.product((-1.0, 1.0), repeat=n * (steps + 1)):
        s = np.asarray(signs).reshape(steps + 1, n)
        e = s[0] * init
        for t in range(steps + 1):
            if t:
                e = M @ e + s[t] * dev
            worst_x[t] = np.maximum(worst_x[t], np.abs(e))
            worst_y[t] = np.maximum(worst_y[t], np.abs(C @ e))
            if K is not None:
                worst_u = np.maximum(worst_u, np.abs(K @ e))
    return worst_x, worst_y, worst_u


@pytest.mark.parametrize("K", [None, np.array([[-0.3, -0.4]])])
def test_bounds_are_the_worst_vertex_sequence(K):
    dev, init = np.array([0.1, 0.05]), np.array([0.05, 0.025])
    rel = reach_relation(SYS2, dev, init, steps=3, K=K)
    wx, wy, wu = _worst_over_vertices(SYS2, K, dev, init, 3)
    for ours, ref in ((rel.state_bounds, wx), (rel.output_bounds, wy), (rel.input_reach, wu)):
        assert np.all(ours >= ref)  # never optimistic
        np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-15)  # and tight (attained)


def test_random_error_sequences_stay_within_the_bounds():
    rng = np.random.default_rng(3)
    dev, init = np.array([0.1, 0.05]), np.array([0.05, 0.025])
    rel = reach_relation(SYS2, dev, init, steps=8)
    M = np.asarray(SYS2.A)
    e = rng.uniform(-1, 1, (5000, 2)) * init
    for t in range(1, 9):
        e = e @ M.T + rng.uniform(-1, 1, e.shape) * dev
        assert np.all(np.abs(e) <= rel.state_bounds[t])
        assert np.all(np.abs(e @ np.asarray(SYS2.C).T) <= rel.output_bounds[t])


def test_interface_gain_shrinks_the_input_box_and_a_large_one_is_refused():
    K = np.array([[-0.3, -0.4]])
    rel = reach_relation(SYS2, [0.1, 0.05], [0.05, 0.025], steps=4, K=K)
    np.testing.assert_array_less(SYS2.inputs.lower + rel.input_reach, rel.abstract_inputs.lower + 1e-15)
    assert np.all(rel.abstract_inputs.upper <= SYS2.inputs.upper - rel.input_reach)
    with pytest.raises(InputMarginError, match="input margin"):
        reach_relation(SYS2, [0.1, 0.05], [0.05, 0.025], steps=4, K=100 * K)


@pytest.mark.parametrize("bad, match", [
    (dict(deviation=[0.1]), "deviation"),
    (dict(deviation=[0.1, -1.0]), "deviation must be finite and >= 0"),
    (dict(initial=[np.nan, 0.0]), "initial must be finite"),
    (dict(steps=-1), "steps"),
    (dict(K=[[1.0, 2.0, 3.0]]), "K"),
])
def test_bad_input_is_refused_with_its_name(bad, match):
    args = dict(deviation=[0.1, 0.1], initial=[0.05, 0.05], steps=3, K=None) | bad
    with pytest.raises((InvalidValueError, ValueError), match=match):
        reach_relation(SYS2, args["deviation"], args["initial"], steps=args["steps"], K=args["K"])


# -- labels with an error box ---------------------------------------------------------------------

def _samples(y, r, k=9):
    axes = [np.linspace(-ri, ri, k) for ri in r]
    offsets = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(r))
    return y[:, None, :] + offsets[None]


@pytest.mark.parametrize("region", [
    BoxRegion("a", [0.0, -1.0], [1.0, 0.5]),
    PolytopeRegion("a", [[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]], [1.0, 0.0, 0.0]),
])
def test_box_tests_are_sound_against_sampled_points(region):
    rng = np.random.default_rng(0)
    y = rng.uniform(-0.5, 1.5, (3000, 2))
    margin = BoxMargin([0.2, 0.1])
    pts = _samples(y, margin.half_widths)
    inside_any = region.contains(pts).any(axis=1)
    inside_all = region.contains(pts).all(axis=1)
    meets, inside = region.box_meets(y, margin), region.box_inside(y, margin)
    assert np.all(meets[inside_any])  # a box holding a point of the region is said to meet it
    assert np.all(inside_all[inside])  # a box said inside has every sampled point inside
    assert inside.sum() > 20 and (~meets).sum() > 20  # the tests decide something


def test_box_tests_are_exact_for_a_box_region():
    region = BoxRegion("a", [0.0, 0.0], [1.0, 1.0])
    m = BoxMargin([0.25, 0.5])
    y = np.array([[-0.2, 0.5], [-0.3, 0.5], [0.3, 0.6], [0.25, 0.5], [0.2, 0.5]])
    assert region.box_meets(y, m).tolist() == [True, False, True, True, True]
    assert region.box_inside(y, m).tolist() == [False, False, False, False, False]
    assert region.box_inside(np.array([[0.5, 0.5]]), BoxMargin([0.25, 0.25])).tolist() == [True]


def test_box_margin_of_the_wrong_dimension_is_refused():
    with pytest.raises(ValueError, match="half-widths"):
        BoxRegion("a", [0.0, 0.0], [1.0, 1.0]).box_inside(np.zeros((1, 2)), BoxMargin([0.1, 0.1, 0.1]))
    with pytest.raises(ValueError, match="half_widths must be finite"):
        BoxMargin([-0.1])


# -- synthesis against an independent robust dynamic programme -----------------------------------

A1, SIGMA, H, LOW, CELLS = 0.95, 0.3, 0.1, -2.0, 40
SYS1 = LinearStochasticSystem(A=[[A1]], B=[[1.0]], Bw=[[SIGMA]], C=[[1.0]], states=([LOW], [-LOW]),
                              inputs=([-0.2], [0.2]))
SAFE = RegionSet({"safe": {"lower": [-1.0], "upper": [1.0]}})


def _exact_problem(steps, formula="G<=3 safe", kernel="exact", sublattice=1):
    ab = build_abstraction(SYS1, Grid(SYS1.states, (CELLS,)), InputGrid.from_box(SYS1.inputs, [5]), kernel=kernel,
                           tensor=TensorSettings(sublattice=sublattice))
    rel = reach_relation(SYS1, ab.deviation, 0.5 * np.asarray(ab.grid.h), steps=steps)
    dfa = scltl_to_dfa(formula, atoms=SAFE.atoms)
    return ab, rel, SynthesisProblem(SYS1, dfa, SAFE, grid=GridLayers(ab, rel), horizon=steps)


def _reference_values(steps, sublattice=None):
    """``G<=steps safe`` by hand: margins r_t = A^t h/2 + sum_k A^k dev, Gaussian cell masses.

    ``sublattice=None``: the exact kernel (dev = h/2); ``k``: the tensor kernel, whose mean is
    snapped to the centre of its cell of the lattice of spacing h/k (dev = h/2 + h/(2k)).
    """
    centres = LOW + H * (np.arange(CELLS) + 0.5)
    inputs = np.linspace(-0.16, 0.16, 5)  # InputGrid.from_box: centres of 5 equal sub-intervals
    dev = H / 2 if sublattice is None else H / 2 + H / (2 * sublattice)
    r = [H / 2 * A1**t + sum(dev * A1**k for k in range(t)) for t in range(steps + 1)]
    edges = LOW + H * np.arange(CELLS + 1)
    mean = A1 * centres[:, None] + inputs[None, :]  # (cell, u)
    if sublattice is not None:
        step = H / sublattice
        mean = LOW + (np.floor((mean - LOW) / step) + 0.5) * step
    cdf = norm.cdf((edges[None, None, :] - mean[..., None]) / SIGMA)
    P = np.diff(cdf, axis=-1)  # (cell, u, next cell)
    V = np.ones(CELLS)
    for t in range(steps, 0, -1):  # V_{t-1} from V_t: successors at step t
        surely_safe = (centres - r[t] >= -1.0) & (centres + r[t] <= 1.0)
        V = np.max(P @ (surely_safe * V), axis=1)
    return centres, V


def test_values_equal_an_independent_robust_dynamic_programme():
    ab, rel, problem = _exact_problem(3)
    res = synthesize(problem)
    centres, V = _reference_values(3)
    ours = np.array([res.probability([c]) for c in centres])
    safe0 = np.abs(centres) <= 1.0
    assert np.all(ours <= V + 1e-12)  # never above the exact values
    np.testing.assert_allclose(ours[safe0], V[safe0], atol=1e-9)
    assert ours[~safe0].max() == 0.0
    assert res.certified and 0.5 < ours[CELLS // 2] < 0.99


@pytest.mark.parametrize("k", [1, 2])
def test_tensor_values_equal_an_independent_robust_dynamic_programme(k):
    ab, rel, problem = _exact_problem(4, formula="G<=4 safe", kernel="tensor", sublattice=k)
    res = synthesize(problem)
    centres, V = _reference_values(4, sublattice=k)
    ours = np.array([res.probability([c]) for c in centres])
    safe0 = np.abs(centres) <= 1.0
    assert np.all(ours <= V + 1e-12)
    np.testing.assert_allclose(ours[safe0], V[safe0], atol=1e-9)
    assert res.certified and 0.3 < ours[CELLS // 2] < 0.99


def test_reach_bound_is_confirmed_by_the_closed_loop():
    ab, rel, problem = _exact_problem(3)
    res = synthesize(problem)
    for x0 in ([0.62], [0.01], [-0.9]):
        bound = res.probability(x0)
        out = simulate(SYS1, RefinedController(res), np.array(x0), runs=4000, horizon=3,
                       rng=np.random.default_rng(1))
        hi = binomtest(out.successes, out.runs).proportion_ci(0.999, method="exact").high
        assert bound <= hi
        assert int(np.count_nonzero(out.violations > 0)) == 0  # delta = 0: the error box never fails


def test_reach_beats_the_lmi_relation_on_the_same_grid():
    """The same abstraction under Lemma A.1 (eps, delta): the reach relation is not worse anywhere."""
    from stochsynth import quantify

    ab, rel, problem = _exact_problem(3)
    res = synthesize(problem)
    sim = quantify(SYS1, ab.deviation, 0.25)
    lmi = synthesize(SynthesisProblem(SYS1, problem.dfa, SAFE, grid=GridLayers(ab, sim), horizon=3))
    xs = np.linspace(-0.95, 0.95, 39)
    ours, theirs = (np.array([r.probability([x]) for x in xs]) for r in (res, lmi))
    assert np.all(ours >= theirs - 1e-12) and np.any(ours > theirs + 0.05)


# -- problem and case-file checks -----------------------------------------------------------------

def test_problem_checks_the_horizon_and_the_relation():
    ab, rel, problem = _exact_problem(3)
    with pytest.raises(InvalidValueError, match="covers 3 steps, but the problem is unbounded.*steps=None"):
        SynthesisProblem(SYS1, problem.dfa, SAFE, grid=GridLayers(ab, rel))
    with pytest.raises(InvalidValueError, match="covers 3 steps, fewer than the horizon 4"):
        SynthesisProblem(SYS1, problem.dfa, SAFE, grid=GridLayers(ab, rel), horizon=4)
    with pytest.raises(InvalidValueError, match="give no eps"):
        GridLayers(ab, rel, eps=0.1)
    small = reach_relation(SYS1, ab.deviation, 0.25 * np.asarray(ab.grid.h), steps=3)
    low = reach_relation(SYS1, 0.5 * np.asarray(ab.deviation), 0.5 * np.asarray(ab.grid.h), steps=3)
    for r, why in ((small, "smaller than the grid's half cell"), (low, "below the kernel's own")):
        p = SynthesisProblem(SYS1, problem.dfa, SAFE, grid=GridLayers(ab, r), horizon=3)
        assert not p.certification.certified and why in " ".join(p.certification.reasons)
    other = LinearStochasticSystem(A=[[0.7]], B=[[1.0]], Bw=[[SIGMA]], C=[[1.0]], states=([LOW], [-LOW]),
                                   inputs=([-0.2], [0.2]))
    with pytest.raises(InvalidValueError, match="different system"):
        GridLayers(ab, reach_relation(other, ab.deviation, 0.5 * np.asarray(ab.grid.h), steps=3))


CASE = """
name = "reach1d"
x0 = [0.0]
[system]
A = [[0.95]]
B = [[1.0]]
Bw = [[0.3]]
states = {{ lower = [-2.0], upper = [2.0] }}
inputs = {{ lower = [-0.2], upper = [0.2] }}
[regions]
safe = {{ lower = [-1.0], upper = [1.0] }}
[spec]
formula = "G<=3 safe"
{horizon}
[grid]
cells = [40]
inputs = [5]
kernel = "exact"
relation = "reach"
{extra}
"""


def _case(tmp_path, horizon="horizon = 3", extra=""):
    p = tmp_path / "reach1d.toml"
    p.write_text(CASE.format(horizon=horizon, extra=extra))
    return load_case(p)


def test_case_file_runs_the_reach_relation(tmp_path):
    report = run_case(_case(tmp_path), quiet=True)
    _, V = _reference_values(3)
    assert report.certified and report.probability_x0 == pytest.approx(V[CELLS // 2], abs=1e-9)
    assert "reach relation" in report.case.layers[0]


@pytest.mark.parametrize("extra, match", [
    ("eps = [0.1]", r"\[grid\] eps.*not used with relation = 'reach'"),
    ("delta = [[0.0]]", r"\[grid\] delta.*not used"),
])
def test_case_file_refuses_keys_the_reach_relation_does_not_use(tmp_path, extra, match):
    with pytest.raises(CaseFileError, match=match):
        _case(tmp_path, extra=extra)


def test_case_file_reach_chooses_its_gain_and_runs_unbounded(tmp_path):
    case = _case(tmp_path, horizon="", extra='K = "auto"')
    assert case.grid.K == "auto" and case.horizon is None
    report = run_case(case, quiet=True)
    assert report.grid.invariant_label_margins is not None and report.grid.gain_choice is not None
    assert report.certified and 0.0 < report.probability_x0 <= 1.0


def test_case_file_relation_name_is_checked(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(CASE.format(horizon="horizon = 3", extra="").replace('relation = "reach"', 'relation = "tube"'))
    with pytest.raises(CaseFileError, match="relation"):
        load_case(p)


def test_report_shows_the_label_margins_of_every_step(tmp_path):
    from stochsynth.workflow import format_summary, write_json

    report = run_case(_case(tmp_path), quiet=True)
    margins = np.asarray(report.grid.label_margins)
    r = [H / 2 * A1**t + sum(H / 2 * A1**k for k in range(t)) for t in range(4)]  # closed form, exact kernel
    np.testing.assert_allclose(margins[:, 0], r, rtol=1e-12)
    assert np.all(margins[:, 0] >= r)
    write_json(report, tmp_path / "r.json")
    import json

    data = json.loads((tmp_path / "r.json").read_text())
    assert data["grid"]["relation"] == "reach" and len(data["grid"]["label_margins"]) == 4
    assert "label margins" in format_summary(report) and "step 3:" in format_summary(report)
    # G<=3 safe: the DFA counts the steps, one live state can occur at each
    assert data["case"]["dfa_states_per_step"] == [1, 4]  # q0 and the 3 steps to count
    assert "a sweep computes at most 1 of the 4 live ones" in format_summary(report)


def test_altered_bounds_are_not_trusted():
    """Bounds edited by hand are recomputed from the relation's parameters (and reported)."""
    import dataclasses

    ab, rel, problem = _exact_problem(3)
    honest = synthesize(problem).probability([0.3])
    forged = dataclasses.replace(rel, output_bounds=np.full_like(rel.output_bounds, 1e-9),
                                 state_bounds=np.full_like(rel.state_bounds, 1e-9))
    p = SynthesisProblem(SYS1, problem.dfa, SAFE, grid=GridLayers(ab, forged), horizon=3)
    assert not p.certification.certified and "recomputed" in " ".join(p.certification.reasons)
    assert synthesize(p).probability([0.3]) == pytest.approx(honest, abs=1e-12)


def test_inputs_outside_U_and_custom_dynamics_are_not_certified():
    """Review findings: without K the input points must still lie in U; f(x, u) is not A x + B u + c."""
    from stochsynth import quantify

    grid = Grid(SYS1.states, (CELLS,))
    wide = build_abstraction(SYS1, grid, InputGrid([[-0.6], [0.0], [0.6]]), kernel="exact")
    f = build_abstraction(SYS1, grid, InputGrid.from_box(SYS1.inputs, [5]), kernel="tensor",
                          dynamics=lambda x, u: 0.0 * x)
    dfa = scltl_to_dfa("G<=3 safe", atoms=SAFE.atoms)
    for ab, why in ((wide, "input points leave"), (f, "custom dynamics")):
        rel = reach_relation(SYS1, ab.deviation, 0.5 * np.asarray(ab.grid.h), steps=3)
        sim = quantify(SYS1, ab.deviation, 0.5)
        for layers in (GridLayers(ab, rel), GridLayers(ab, sim)):
            p = SynthesisProblem(SYS1, dfa, SAFE, grid=layers, horizon=3)
            assert not p.certification.certified and why in " ".join(p.certification.reasons)


# -- the event of a bound: success with no relation loss before the decision ----------------------

def test_the_bound_holds_for_the_runs_that_keep_the_relation_until_their_decision():
    """x0 = 0.999 at the grid's upper face with G<=1 safe (safe holds all of X): a run whose
    abstract successor leaves the grid is failure for the bound even where x stays near it
    (helper-9 review: the bound 0.910 lay above the whole interval of the runs whose *state*
    stayed in the grid, 0.890 [0.884, 0.896]); the runs that kept the relation bound it."""
    system = LinearStochasticSystem(A=[[0.9]], B=[[1.0]], Bw=[[0.3]], C=[[1.0]], states=([-1.0], [1.0]),
                                    inputs=([-0.3], [0.3]))
    regions = RegionSet({"safe": {"lower": [-5.0], "upper": [5.0]}})
    ab = build_abstraction(system, Grid(system.states, (20,)), InputGrid.from_box(system.inputs, [7]), kernel="exact")
    rel = reach_relation(system, ab.deviation, 0.5 * np.asarray(ab.grid.h), steps=1)
    result = synthesize(SynthesisProblem(system, scltl_to_dfa("G<=1 safe", atoms=regions.atoms), regions,
                                         grid=GridLayers(ab, rel), horizon=1))
    out = simulate(system, RefinedController(result), np.array([0.999]), runs=20000, horizon=1,
                   rng=np.random.default_rng(1), keep_trajectories=True)
    bound = result.probability([0.999])
    kept = out.satisfied_in_relation
    assert np.all(kept <= out.satisfied) and np.array_equal(kept[out.violations == 0], out.satisfied[out.violations == 0])
    assert np.count_nonzero(out.satisfied & ~kept) > 1000  # the events differ: runs lost the relation and succeeded
    in_state_grid = out.satisfied & (np.abs(out.trajectories[:, 1, 0]) <= 1.0)
    lo, hi = out.interval_in_relation()
    assert 0.85 < bound <= hi
    assert np.count_nonzero(kept & ~in_state_grid) > 0  # neither event contains the other
    assert "no relation loss before the decision" in out.summary()


def test_runs_that_leave_the_grid_and_come_back_satisfy_but_do_not_keep_the_relation():
    """F goal with the goal [1.6, 3] mostly outside the grid [-2, 2] and a deadbeat gain: every run
    whose state is out of [-2, 2] at or before its decision lost the relation (its abstract state
    left the grid), recomputed from the trajectories; the bound holds for the runs that kept it."""
    system = LinearStochasticSystem(A=[[0.9]], B=[[1.0]], Bw=[[0.5]], C=[[1.0]], states=([-2.0], [2.0]),
                                    inputs=([-0.5], [0.5]))
    regions = RegionSet({"goal": {"lower": [1.6], "upper": [3.0]}})
    rel = reach_relation(system, [0.05], [0.05], steps=None, K=[[-0.9]])  # deadbeat: margins of 0.05
    ab = build_abstraction(system, Grid(system.states, (40,)), InputGrid.from_box(rel.abstract_inputs, [5]),
                           kernel="exact")
    result = synthesize(SynthesisProblem(system, scltl_to_dfa("F goal", atoms=regions.atoms), regions,
                                         grid=GridLayers(ab, rel)))
    out = simulate(system, RefinedController(result), np.array([-1.0]), runs=4000, horizon=300,
                   rng=np.random.default_rng(4), keep_trajectories=True)
    T = out.trajectories[:, :, 0]
    decided = np.where(out.accept_step >= 0, out.accept_step, out.steps_run)
    outside = np.nan_to_num(np.abs(T) > 2.0, nan=0.0).astype(bool)
    outside &= np.arange(T.shape[1])[None, :] <= decided[:, None]
    outside[:, 0] = False  # x0 is not a step
    left = outside.any(axis=1)
    kept = out.satisfied_in_relation
    assert not np.any(kept & left)
    assert np.count_nonzero(out.satisfied & left) > 100  # the events differ on this case
    lo, hi = out.interval_in_relation()
    bound = result.probability([-1.0])
    assert 0.3 < bound <= hi and hi < out.interval()[0]  # the bound is about the smaller event

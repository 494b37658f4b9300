"""The robust abstraction of nonlinear systems (issue 22): sound against exact expectations,
tight up to its lattice, its value iteration against an independent robust dynamic programme,
the linear special case against the linear path, and every bound against its closed loop.

References: exact Gaussian cell masses computed in the test (scipy.stats.norm), a robust DP
written here over sampled means of each enclosure, the linear path of the same model, Monte
Carlo with 99% Clopper-Pearson intervals.
"""

import dataclasses
import json

import numpy as np
import pytest
from scipy.stats import norm

import stochsynth as ss
from stochsynth import CaseFileError, InvalidValueError, NonlinearStochasticSystem
from stochsynth.abstraction import Grid, InputGrid, build_robust_abstraction
from stochsynth.simulation import clopper_pearson_interval
from stochsynth.synthesis import GridLayers, SynthesisProblem, synthesize

VDP = ["x1 + 0.1*x2", "x2 + 0.1*(-x1 + (1 - x1^2)*x2) + u1"]
X = ([-3.0, -3.0], [3.0, 3.0])


def vdp_system():
    return NonlinearStochasticSystem(VDP, np.sqrt(0.2) * np.eye(2), states=X, inputs=([-1.0], [1.0]))


def exact_expectation(W, grid, sigma, means):
    """``E[W(cell(m + w))]`` for means ``(Q, n)``: products of exact per-axis cell masses (sink 0)."""
    n = grid.dim
    masses = []
    for i in range(n):
        edges = grid.lower[i] + grid.h[i] * np.arange(grid.cells[i] + 1)
        cdf = norm.cdf((edges[None, :] - means[:, i, None]) / sigma[i])
        masses.append(np.diff(cdf, axis=1))
    Wg = W.reshape(grid.cells)
    if n == 2:
        return np.einsum("qi,ij,qj->q", masses[0], Wg, masses[1])
    return np.einsum("qi,ijk,qj,qk->q", masses[0], Wg, masses[1], masses[2])


def sampled_robust_dp(ab, target, H: int, k: int) -> np.ndarray:
    """``F target`` within ``H`` steps by the robust DP over ``k x k`` sampled means of each enclosure
    (exact cell masses): an upper estimate of the exact robust DP, which the tool's values stay below."""
    grid = ab.grid
    t = np.linspace(0, 1, k)
    lo, hi = ab.reach_lower, ab.reach_upper  # (N, M, 2)
    m1 = lo[..., 0, None] + t * (hi - lo)[..., 0, None]
    m2 = lo[..., 1, None] + t * (hi - lo)[..., 1, None]
    means = np.stack(np.broadcast_arrays(m1[..., :, None], m2[..., None, :]), axis=-1).reshape(-1, 2)
    V = np.zeros(grid.n_cells)
    for _ in range(H):
        W = np.where(target, 1.0, V)
        V = exact_expectation(W, grid, ab.sigma, means).reshape(grid.n_cells, ab.n_inputs, k * k).min(-1).max(-1)
    return V


def lattice_terms_per_step(ab, k: int) -> float:
    """What the tool may lose per step against :func:`sampled_robust_dp`: the slope of ``g`` over one
    lattice spacing and half a sample spacing per axis, and the step loss."""
    L = 1.0 / (ab.sigma * np.sqrt(2 * np.pi))
    s_lat = np.array([np.max(np.diff(p)) for p in ab.lattice])
    d = ((ab.reach_upper - ab.reach_lower) / (k - 1)).max(axis=(0, 1))
    return float(np.sum(L * (s_lat + d / 2))) + ab.step_loss


@pytest.fixture(scope="module")
def vdp_abstraction():
    s = vdp_system()
    return build_robust_abstraction(s, Grid(X, 40), InputGrid.from_box(s.inputs, 7))


def test_the_bound_is_below_the_exact_expectation_from_every_state_of_its_cell(vdp_abstraction):
    ab = vdp_abstraction
    s, grid = ab.system, ab.grid
    rng = np.random.default_rng(0)
    W = rng.uniform(0, 1, grid.n_cells)
    bound = ab.expectation(W)
    cells = rng.integers(grid.n_cells, size=200)
    inputs = rng.integers(ab.n_inputs, size=200)
    lo, hi = grid.cell_bounds(cells)
    x = lo[:, None, :] + rng.uniform(0, 1, (200, 60, 2)) * (hi - lo)[:, None, :]
    means = s.mean_next(x, ab.inputs.points[inputs][:, None, :].repeat(60, axis=1)).reshape(-1, 2)
    exact = exact_expectation(W, grid, ab.sigma, means).reshape(200, 60)
    gap = exact - bound[cells, inputs][:, None]
    assert gap.min() >= 0.0
    assert np.median(gap.min(axis=1)) < 0.01  # and not by much (the cell's spread of means)


def test_a_three_dimensional_abstraction_without_tables_on_every_axis_is_sound(monkeypatch):
    """Three axes, the sparse table on the last one only (the other axes read point by point)."""
    import stochsynth.abstraction._robust_lattice as lattice

    monkeypatch.setattr(lattice, "TABLE_BUDGET", 1)
    s = NonlinearStochasticSystem(["0.9*x1 + 0.1*sin(x2)", "x2 + 0.1*x3*x1", "0.8*x3 + u1"], 0.5 * np.eye(3),
                                  states=([-2.0] * 3, [2.0] * 3), inputs=([-1.0], [1.0]))
    grid = Grid(s.states, 9)
    ab = build_robust_abstraction(s, grid, InputGrid.from_box(s.inputs, 3), step_loss=1e-2)
    assert len(ab._query.levels) == 1 and len(ab._query.large.max_width) == 2
    rng = np.random.default_rng(1)
    W = rng.uniform(0, 1, grid.n_cells)
    bound = ab.expectation(W)
    cells = rng.integers(grid.n_cells, size=100)
    inputs = rng.integers(3, size=100)
    lo, hi = grid.cell_bounds(cells)
    x = lo[:, None, :] + rng.uniform(0, 1, (100, 30, 3)) * (hi - lo)[:, None, :]
    means = s.mean_next(x, ab.inputs.points[inputs][:, None, :].repeat(30, axis=1)).reshape(-1, 3)
    exact = exact_expectation(W, grid, ab.sigma, means).reshape(100, 30)
    assert (exact - bound[cells, inputs][:, None]).min() >= 0.0
    # the same bounds with a table on every axis
    monkeypatch.setattr(lattice, "TABLE_BUDGET", 2**40)
    again = build_robust_abstraction(s, grid, InputGrid.from_box(s.inputs, 3), step_loss=1e-2)
    assert len(again._query.levels) == 3
    np.testing.assert_array_equal(again.expectation(W), bound)


def test_the_bound_is_the_worst_mean_of_the_enclosure_up_to_its_lattice(vdp_abstraction):
    """``bound >= min_{m in R} g(m) - sum_i L_i (s_i + d_i / 2) - step_loss``: the minimum over a
    dense sample of the enclosure ``R`` (spacing ``d``) is within ``L d / 2`` of the true one, and
    the lattice's cover of ``R`` reaches at most one spacing ``s`` further (``L_i = 1 / (sigma_i
    sqrt(2 pi))`` bounds the slope of ``g`` for values in [0, 1])."""
    ab = vdp_abstraction
    rng = np.random.default_rng(2)
    W = rng.uniform(0, 1, ab.n_cells)
    bound = ab.expectation(W)
    L = 1.0 / (ab.sigma * np.sqrt(2 * np.pi))
    s = np.array([np.max(np.diff(p)) for p in ab.lattice])
    k = 41
    for cell, u in zip(rng.integers(ab.n_cells, size=40), rng.integers(ab.n_inputs, size=40), strict=True):
        lo, hi = ab.reach_lower[cell, u], ab.reach_upper[cell, u]
        axes = [np.linspace(lo[i], hi[i], k) for i in range(2)]
        means = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
        sampled = exact_expectation(W, ab.grid, ab.sigma, means).min()
        d = (hi - lo) / (k - 1)
        assert bound[cell, u] <= sampled + 1e-12
        assert bound[cell, u] >= sampled - float(np.sum(L * (s + d / 2))) - ab.step_loss


def test_the_policy_operator_reads_the_bound_of_its_input(vdp_abstraction):
    ab = vdp_abstraction
    rng = np.random.default_rng(3)
    W = rng.uniform(0, 1, (2, ab.n_cells))
    inputs = rng.integers(ab.n_inputs, size=(2, ab.n_cells))
    full = ab.expectation(W)
    picked = np.take_along_axis(full, inputs[..., None], axis=-1)[..., 0]
    np.testing.assert_array_equal(ab.fixed_input_operator(inputs)(W), picked)
    best, arg = ab.max_expectation(W, return_argmax=True)
    np.testing.assert_array_equal(best, full.max(axis=-1))
    np.testing.assert_array_equal(arg, full.argmax(axis=-1))


def test_bad_arguments_of_the_robust_abstraction_are_named():
    s = vdp_system()
    grid, U = Grid(X, 10), InputGrid.from_box(s.inputs, 3)
    ab = build_robust_abstraction(s, grid, U)
    with pytest.raises(InvalidValueError, match="values in \\[0, 1\\]"):
        ab.expectation(np.full(grid.n_cells, 2.0))
    with pytest.raises(InvalidValueError, match="step_loss"):
        build_robust_abstraction(s, grid, U, step_loss=0.5)
    with pytest.raises(InvalidValueError, match="input box U"):
        build_robust_abstraction(s, grid, InputGrid(np.array([[2.0]])))
    corr = NonlinearStochasticSystem(VDP, [[0.4, 0.1], [0.0, 0.4]], states=X, inputs=([-1.0], [1.0]))
    with pytest.raises(InvalidValueError, match="independent noise per axis"):
        build_robust_abstraction(corr, grid, U)
    with pytest.raises(ss.ShapeError, match="dimension"):
        build_robust_abstraction(s, Grid(([-1.0], [1.0]), 5), U)
    with pytest.raises(InvalidValueError, match="robust abstraction .* is its own relation"):
        GridLayers(ab, eps=[0.1], delta=[[0.0]])


def _regions_and_dfa(formula, **boxes):
    regions = ss.RegionSet({k: {"lower": lo, "upper": hi} for k, (lo, hi) in boxes.items()}, dim=2)
    return regions, ss.scltl_to_dfa(formula, atoms=regions.atoms)


@pytest.mark.slow
def test_the_value_iteration_against_an_independent_robust_dynamic_programme():
    """``F p2`` within 6 steps on 16 x 16 cells (p2 holds 9 of them): the DP of the test takes, per cell and input, the
    worst of 21 x 21 means of the enclosure (exact cell masses; a target cell is one inside p2).
    The tool's values are below it (it covers every mean of the enclosure) and within the
    lattice terms of the previous test, paid once per step."""
    s = vdp_system()
    grid = Grid(X, 16)
    ab = build_robust_abstraction(s, grid, InputGrid.from_box(s.inputs, 5))
    regions, dfa = _regions_and_dfa("F p2", p2=([-1.6, -2.9], [-0.3, -1.4]))
    H = 6
    res = synthesize(SynthesisProblem(s, dfa, regions, grid=GridLayers(ab), horizon=H))
    ours = res.values.grid[0, dfa.initial_index]

    lo_c, hi_c = grid.cell_bounds(np.arange(grid.n_cells))
    target = np.all((lo_c >= [-1.6, -2.9]) & (hi_c <= [-0.3, -1.4]), axis=1)
    assert target.sum() == 9
    V = sampled_robust_dp(ab, target, H, k=21)
    assert np.all(ours <= V + 1e-12)
    assert np.all(ours >= V - H * lattice_terms_per_step(ab, 21))
    assert V.max() > 0.3  # a problem with something to lose


@pytest.mark.slow
def test_a_linear_model_through_the_nonlinear_path_certifies_close_to_the_linear_path():
    """The car park (paper 7.1) on 60 x 60 cells, 5 x 5 inputs: the linear path (exact kernel, the
    delta = 0 relation with the gain the tool chooses) against the same model written as
    expressions through the robust abstraction; both below the closed loop of their controllers.
    The regions lie on cell faces here: the robust labels read the exact cells (no margin) and
    certify more (0.806 against 0.662); issue 22 expected "at most", which holds only where the
    margins cost nothing."""
    case = ss.load_case("car_park")
    lin = case.system
    grid = Grid(lin.states, 60)
    dfa = ss.scltl_to_dfa(case.formula, atoms=case.regions.atoms)
    from stochsynth.abstraction.kernels import kernel_deviation

    rel = ss.reach_gain(lin, kernel_deviation(grid, "exact"), 0.5 * grid.h, steps=None, regions=case.regions)
    ab = ss.build_abstraction(lin, grid, InputGrid.from_box(rel.abstract_inputs, 5), kernel="exact")
    linear = synthesize(SynthesisProblem(lin, dfa, case.regions, grid=GridLayers(ab, rel)))
    nl = NonlinearStochasticSystem.from_linear(lin)
    robust = synthesize(SynthesisProblem(nl, dfa, case.regions,
                                         grid=GridLayers(build_robust_abstraction(nl, grid, InputGrid.from_box(lin.inputs, 5)))))
    x0 = case.x0
    b_lin, b_rob = linear.probability(x0), robust.probability(x0)
    assert robust.certified and linear.certified
    assert b_rob >= 0.9 * b_lin
    for result, system in ((linear, lin), (robust, nl)):
        sim = ss.simulate(system, result.controller(), x0, runs=1000, horizon=400, rng=np.random.default_rng(4))
        assert result.probability(x0) <= clopper_pearson_interval(sim.successes, sim.runs, level=0.99)[1]


def _reduced(name, **grid):
    case = ss.load_case(name)
    return dataclasses.replace(case, grid=dataclasses.replace(case.grid, **grid),
                               simulate=dataclasses.replace(case.simulate, runs=2000, horizon=400))


@pytest.mark.parametrize("name, grid, at_least", [
    pytest.param("van_der_pol", {"cells": (60, 60), "inputs": (11,)}, 0.4, marks=pytest.mark.slow),
    ("patrol_robot", {"cells": (41, 41), "inputs": (11, 11)}, 0.9),
])
def test_each_shipped_nonlinear_case_is_certified_below_its_closed_loop(name, grid, at_least, tmp_path):
    report = ss.run_case(_reduced(name, **grid), out=tmp_path, quiet=True)
    assert report.certified and report.grid.relation_used == "robust"
    assert report.probability_x0 >= at_least
    assert report.probability_x0 <= report.simulation.ci_high
    data = json.loads((tmp_path / "report.json").read_text())
    assert data["grid"]["relation_used"] == "robust" and data["probability_x0"] == report.probability_x0
    assert (tmp_path / "values.png").is_file() and (tmp_path / "trajectories.png").is_file()


def test_the_closed_loop_applies_the_input_of_its_cell_and_counts_grid_exits():
    s = vdp_system()
    grid = Grid(X, 20)
    regions, dfa = _regions_and_dfa("p1 U p2", p1=X, p2=([-1.4, -2.9], [-0.7, -2.0]))
    res = synthesize(SynthesisProblem(s, dfa, regions, grid=GridLayers(build_robust_abstraction(
        s, grid, InputGrid.from_box(s.inputs, 5)))))
    ctrl = res.controller()
    x0 = np.array([[-1.0, 1.0], [2.9, 2.9]])
    state = ctrl.start(x0)
    u = ctrl.control(state, np.arange(2), 0, x0)
    cells = grid.project(x0)
    expected = res.policy.at(0).grid_input[0, state.q, cells]
    np.testing.assert_array_equal(u[:, 0], res.problem.grid.abstraction.inputs.points[expected, 0])
    sim = ss.simulate(s, ctrl, x0[0], runs=500, horizon=300, rng=np.random.default_rng(5))
    d = sim.diagnostics
    assert d["relation_losses"].sum() == 0  # the state is always in its own cell
    assert d["sink_exits"].sum() > 0  # some runs leave X: failures, counted


def test_case_files_of_nonlinear_systems_name_what_does_not_belong():
    base = {
        "name": "t", "x0": [-1.0, 1.0],
        "system": {"f": VDP, "Bw": [[0.4, 0.0], [0.0, 0.4]], "states": {"lower": X[0], "upper": X[1]},
                   "inputs": {"lower": [-1.0], "upper": [1.0]}},
        "regions": {"p2": {"lower": [-1.4, -2.9], "upper": [-0.7, -2.0]}},
        "spec": {"formula": "F p2"},
        "grid": {"cells": [10, 10], "inputs": [3]},
    }
    case = ss.workflow.parse_case(base)
    assert isinstance(case.system, NonlinearStochasticSystem) and case.grid.step_loss == 1e-4

    def bad(message, **changes):
        data = json.loads(json.dumps(base))
        for path, value in changes.items():
            section, key = path.split("__")
            if value is None:
                data[section].pop(key)
            else:
                data[section][key] = value
        with pytest.raises(CaseFileError, match=message) as err:
            ss.workflow.parse_case(data)
        assert "\n" not in str(err.value)

    bad(r"\[system\] f: f\[2\] = .*unknown name 'y'", system__f=["x1", "x2 + y"])
    bad(r"\[system\] A: not used with f", system__A=[[1.0, 0.0], [0.0, 1.0]])
    bad(r"\[grid\] relation: not used with a nonlinear system", grid__relation="reach")
    bad(r"\[grid\] eps: not used with a nonlinear system", grid__eps=[0.1])
    bad(r"\[grid\] step_loss: expected a number in \(0, 0.1\]", grid__step_loss=0.5)
    bad(r"\[system\] f: .*mu", system__f=["x1 + mu", "x2"])
    ok = json.loads(json.dumps(base))
    ok["system"]["parameters"] = {"mu": 0.5}
    ok["system"]["f"] = ["x1 + mu*x2", "x2"]
    assert ss.workflow.parse_case(ok).system.parameters == {"mu": 0.5}
    wp = json.loads(json.dumps(base))
    wp["waypoints"] = {"samples": 10, "steps": 5, "delta": 0.01}
    with pytest.raises(CaseFileError, match="not available for a nonlinear system"):
        ss.workflow.parse_case(wp)
    lin_params = {"name": "l", "system": {"A": [[1.0]], "B": [[1.0]], "Bw": [[1.0]], "parameters": {"a": 1.0},
                                          "states": {"lower": [-1.0], "upper": [1.0]},
                                          "inputs": {"lower": [-1.0], "upper": [1.0]}},
                  "regions": {"p": {"lower": [0.0], "upper": [1.0]}}, "spec": {"formula": "F p"},
                  "grid": {"cells": [4], "inputs": [3]}}
    with pytest.raises(CaseFileError, match="parameters are the named constants"):
        ss.workflow.parse_case(lin_params)


def test_what_a_nonlinear_result_cannot_do_is_refused_in_one_line(tmp_path):
    s = vdp_system()
    grid = Grid(X, 8)
    regions, dfa = _regions_and_dfa("F p2", p2=([-1.4, -2.9], [-0.7, -2.0]))
    res = synthesize(SynthesisProblem(s, dfa, regions, grid=GridLayers(build_robust_abstraction(
        s, grid, InputGrid.from_box(s.inputs, 3)))))
    with pytest.raises(InvalidValueError, match="point start takes the exact first step of a linear system"):
        ss.synthesis.point_start(res, [-1.0, 1.0], dfa=dfa, horizon=None)
    with pytest.raises(InvalidValueError, match="waypoints need a linear system"):
        SynthesisProblem(s, dfa, regions)
    case = ss.load_case("van_der_pol")
    with pytest.raises(CaseFileError, match="not exported"):
        ss.workflow.export_case(case, storm=tmp_path / "storm")


def test_a_map_that_overflows_on_a_cell_is_refused_before_anything_is_written(tmp_path):
    s = NonlinearStochasticSystem(["x1 + exp(400*x2)", "x2"], 0.3 * np.eye(2), states=X, inputs=([-1.0], [1.0]))
    with pytest.raises(InvalidValueError, match=r"f is not finite \(or not bounded\) on the cell") as err:
        build_robust_abstraction(s, Grid(X, 6), InputGrid.from_box(s.inputs, 3))
    assert "\n" not in str(err.value)
    case = dataclasses.replace(ss.load_case("van_der_pol"), system=s, simulate=None)
    case = dataclasses.replace(case, grid=dataclasses.replace(case.grid, cells=(6, 6), inputs=(3,)))
    with pytest.raises(InvalidValueError, match="not finite"):
        ss.run_case(case, out=tmp_path / "out", quiet=True)
    assert not (tmp_path / "out").exists()


def test_a_function_with_a_user_enclosure_runs_and_is_reported_as_not_certified():
    def f(x, u):
        return np.stack([x[..., 0] + 0.1 * x[..., 1], x[..., 1] + 0.1 * (-x[..., 0] + (1 - x[..., 0] ** 2) * x[..., 1])
                         + u[..., 0]], axis=-1)

    reference = vdp_system()

    def enclosure(lower, upper, u):  # the tool's own enclosure: correct, but not verified as the user's
        return reference.enclose(lower, upper, u)

    s = NonlinearStochasticSystem(f, np.sqrt(0.2) * np.eye(2), states=X, inputs=([-1.0], [1.0]), enclosure=enclosure)
    assert not s.certified_enclosure
    grid, U = Grid(X, 20), InputGrid.from_box(s.inputs, 5)
    regions, dfa = _regions_and_dfa("F p2", p2=([-1.4, -2.9], [-0.7, -2.0]))
    user = synthesize(SynthesisProblem(s, dfa, regions, grid=GridLayers(build_robust_abstraction(s, grid, U))))
    own = synthesize(SynthesisProblem(reference, dfa, regions,
                                      grid=GridLayers(build_robust_abstraction(reference, grid, U))))
    assert not user.certified and "given by the user" in str(user.certification)
    assert own.certified
    np.testing.assert_array_equal(user.values.grid, own.values.grid)
    bad = NonlinearStochasticSystem(f, np.eye(2), states=X, inputs=([-1.0], [1.0]),
                                    enclosure=lambda lo, hi, u: (lo, hi[..., :1]))
    with pytest.raises(ss.ShapeError, match="enclosure\\(lower, upper, u\\) must return two arrays"):
        build_robust_abstraction(bad, grid, U)


def test_a_nonlinear_controller_is_kept_in_a_file_and_verified(tmp_path):
    """Saved with its expressions, loaded without the operator, stepped online, re-evaluated on a
    rebuilt abstraction (verify), and its closed loop in a fresh simulation."""
    s = vdp_system()
    regions, dfa = _regions_and_dfa("p1 U p2", p1=X, p2=([-1.4, -2.9], [-0.7, -2.0]))
    res = synthesize(SynthesisProblem(s, dfa, regions, grid=GridLayers(build_robust_abstraction(
        s, Grid(X, 30), InputGrid.from_box(s.inputs, 5), step_loss=1e-3))))
    path = res.save(tmp_path / "vdp.ctrl")
    ctrl = ss.load_controller(path)
    x0 = np.array([-1.0, 1.0])
    assert ctrl.result.certified and ctrl.bound(x0) == res.probability(x0)
    assert ctrl.result.problem.grid.abstraction.loss_target == 1e-3
    with pytest.raises(InvalidValueError, match="restored from a controller file without its operator"):
        ctrl.result.problem.grid.abstraction.expectation(np.zeros(900))
    ctrl.reset(x0)
    fresh = res.controller()
    state = fresh.start(x0[None, :])
    np.testing.assert_array_equal(ctrl.step(x0), fresh.control(state, np.arange(1), 0, x0[None, :])[0])
    report = ss.verify_controller(path)
    assert report.passed and report.max_difference == 0.0
    sim = ss.workflow.simulate_controller(path, x0, runs=500, horizon=300)
    assert res.probability(x0) <= sim.interval(level=0.99)[1]
    table = ss.controller.write_policy_table(path, csv=tmp_path / "p.csv")  # the CSV lookup table holds it
    assert table[0].read_text().count("\n") > 900
    with pytest.raises(InvalidValueError, match="robust abstraction has no C table"):
        ss.controller.write_policy_table(path, c_header=tmp_path / "p.h")
    function_f = NonlinearStochasticSystem(lambda x, u: x, np.eye(2), states=X, inputs=([-1.0], [1.0]),
                                           enclosure=lambda lo, hi, u: (lo, hi))
    fres = synthesize(SynthesisProblem(function_f, dfa, regions, grid=GridLayers(build_robust_abstraction(
        function_f, Grid(X, 6), InputGrid.from_box(s.inputs, 3), step_loss=1e-2))))
    with pytest.raises(InvalidValueError, match="Python function, which a file cannot hold"):
        fres.save(tmp_path / "f.ctrl")


def test_a_map_outside_its_domain_on_a_cell_is_refused_and_the_lower_face_is_exact():
    """sqrt(x1^9) is NaN for x1 < 0: refused however small the negative part (the review's
    example certified 0.9999 where the closed loop never succeeds); sqrt(x1 + 1) on a grid whose
    lower face is x1 = -1 is defined at every located point and accepted."""
    bad = NonlinearStochasticSystem(["0.5 + 0.1*sqrt(x1^9) + 0*u1"], [[0.05]], states=([-0.04], [1.0]),
                                    inputs=([-1.0], [1.0]))
    with pytest.raises(InvalidValueError, match="may be negative on a cell"):
        build_robust_abstraction(bad, Grid(bad.states, 26), InputGrid.from_box(bad.inputs, 1))
    edge = NonlinearStochasticSystem(["0.5*sqrt(x1 + 1) - 0.5 + u1"], [[0.05]], states=([-1.0], [1.0]),
                                     inputs=([-0.5], [0.5]))
    ab = build_robust_abstraction(edge, Grid(edge.states, 20), InputGrid.from_box(edge.inputs, 3))
    assert np.all(ab.reach_lower[0] >= -0.5 - 0.5 - 1e-12)


def test_regions_beyond_a_face_of_a_small_grid_are_labelled_without_error():
    """The review's crash: regions wholly beyond a face are only grown, never inverted."""
    s = NonlinearStochasticSystem(["0.9*x1 + u1"], [[0.05]], states=([0.0], [10.0]), inputs=([-0.1], [0.1]))
    ab = build_robust_abstraction(s, Grid(([0.0], [1.0]), 20), InputGrid.from_box(s.inputs, 3))
    for avoid in (([5.0], [10.0]), ([-10.0], [-5.0])):
        regions = ss.RegionSet({"a": {"lower": avoid[0], "upper": avoid[1]},
                                "g": {"lower": [0.4], "upper": [0.6]}}, dim=1)
        dfa = ss.scltl_to_dfa("!a U g", atoms=regions.atoms)
        res = synthesize(SynthesisProblem(s, dfa, regions, grid=GridLayers(ab)))
        assert res.certified and res.probability([0.5]) == 1.0


def test_a_kink_in_the_cell_is_no_certified_escape():
    """An abs kink inside a cell (the review's example): from -0.08 the map sends the state out
    of X (f = 2.25), so the bound must be 0, as the closed loop says."""
    X1 = ([-0.6], [1.4])
    s = NonlinearStochasticSystem(["0.65 + 10*(abs(x1) - x1) + 0*u1"], [[0.05]], states=X1, inputs=([-1.0], [1.0]))
    regions = ss.RegionSet({"safe": {"lower": X1[0], "upper": X1[1]}, "goal": {"lower": [0.35], "upper": [0.95]}},
                           dim=1)
    dfa = ss.scltl_to_dfa("safe U goal", atoms=regions.atoms)
    res = synthesize(SynthesisProblem(s, dfa, regions, grid=GridLayers(build_robust_abstraction(
        s, Grid(X1, 4), InputGrid.from_box(s.inputs, 1)))))
    sim = ss.simulate(s, res.controller(), [-0.08], runs=500, horizon=50, rng=np.random.default_rng(0))
    assert sim.successes == 0
    assert res.probability([-0.08]) <= sim.interval(level=0.99)[1]


def test_the_policy_evaluation_reads_the_interpolant_and_stays_below_the_exact_expectation():
    """Small covering boxes: the fixed-input operator takes the exact minimum of the multilinear
    interpolant over R, at least the covering minimum and below the exact expectation of every
    state of the cell."""
    s = vdp_system()
    grid = Grid(X, 120)
    ab = build_robust_abstraction(s, grid, InputGrid.from_box(s.inputs, 5), step_loss=1e-2)
    assert ab._query.is_small.mean() > 0.5
    rng = np.random.default_rng(6)
    W = rng.uniform(0, 1, grid.n_cells)
    inputs = rng.integers(5, size=grid.n_cells)
    tight = ab.fixed_input_operator(inputs[None])(W[None])[0]
    covering = ab.expectation(W)[np.arange(grid.n_cells), inputs]
    assert np.all(tight >= covering) and np.mean(tight > covering) > 0.3
    cells = rng.choice(grid.n_cells, 300, replace=False)
    lo, hi = grid.cell_bounds(cells)
    x = lo[:, None, :] + rng.uniform(0, 1, (300, 40, 2)) * (hi - lo)[:, None, :]
    x[:, :4] = np.stack([lo, hi, np.stack([lo[:, 0], hi[:, 1]], -1), np.stack([hi[:, 0], lo[:, 1]], -1)], axis=1)
    u = ab.inputs.points[inputs[cells]][:, None, :].repeat(40, axis=1)
    exact = exact_expectation(W, grid, ab.sigma, s.mean_next(x, u).reshape(-1, 2)).reshape(300, 40)
    assert np.all(exact.min(axis=1) >= tight[cells])


def test_a_region_on_the_grid_face_labels_its_edge_cells_as_inside():
    """p1 = X: a successor of the abstraction lies in the grid (else the sink), so the edge cells
    are inside p1; p1 wider than X gives the same values, and both stay below the closed loop."""
    s = vdp_system()
    grid, U = Grid(X, 30), InputGrid.from_box(s.inputs, 5)
    ab = build_robust_abstraction(s, grid, U)
    out = []
    for p1 in (X, ([-4.0, -4.0], [4.0, 4.0])):
        regions, dfa = _regions_and_dfa("p1 U p2", p1=p1, p2=([-1.4, -2.9], [-0.7, -2.0]))
        out.append(synthesize(SynthesisProblem(s, dfa, regions, grid=GridLayers(ab))))
    np.testing.assert_array_equal(out[0].values.grid, out[1].values.grid)
    x0 = np.array([-1.0, 1.0])
    sim = ss.simulate(s, out[0].controller(), x0, runs=1000, horizon=400, rng=np.random.default_rng(7))
    assert out[0].probability(x0) <= sim.interval(level=0.99)[1]


@pytest.mark.slow
def test_a_bounded_robust_problem_evaluates_its_policy_with_the_tight_operator():
    """With a horizon the certified values are the time-varying policy's evaluation with the
    interpolated reading (at least the sweeps' fixed point), below a DP over sampled means."""
    s = vdp_system()
    grid = Grid(X, 40)
    ab = build_robust_abstraction(s, grid, InputGrid.from_box(s.inputs, 5), step_loss=1e-2)
    assert ab._query.is_small.mean() > 0.3
    regions, dfa = _regions_and_dfa("F p2", p2=([-1.6, -2.9], [-0.3, -1.4]))
    H = 5
    res = synthesize(SynthesisProblem(s, dfa, regions, grid=GridLayers(ab), horizon=H))
    q0 = dfa.initial_index
    ours, fixed = res.values.grid[0, q0], res.fixed_point_values.grid[0, q0]
    assert res.stats.evaluation_sweeps == H and np.all(ours >= fixed) and np.any(ours > fixed + 1e-6)
    lo_c, hi_c = grid.cell_bounds(np.arange(grid.n_cells))
    target = np.all((lo_c >= [-1.6, -2.9]) & (hi_c <= [-0.3, -1.4]), axis=1)
    assert np.all(ours <= sampled_robust_dp(ab, target, H, k=7) + 1e-12)


def test_the_queries_built_in_chunks_read_the_same_bounds(monkeypatch):
    import stochsynth.abstraction._robust_lattice as lattice

    s = vdp_system()
    grid, U = Grid(X, 40), InputGrid.from_box(s.inputs, 5)
    whole = build_robust_abstraction(s, grid, U, step_loss=1e-2)
    monkeypatch.setattr(lattice, "_QUERY_CHUNK", 37)
    chunked = build_robust_abstraction(s, grid, U, step_loss=1e-2)
    W = np.random.default_rng(8).uniform(0, 1, (1, grid.n_cells))
    inputs = np.random.default_rng(9).integers(5, size=(1, grid.n_cells))
    np.testing.assert_array_equal(chunked.expectation(W), whole.expectation(W))
    np.testing.assert_array_equal(chunked.fixed_input_operator(inputs)(W), whole.fixed_input_operator(inputs)(W))


@pytest.mark.slow
def test_a_target_aligned_with_the_cells_keeps_its_border_cells():
    """The review's case: F b, b a 3 x 3 block of cells; the exact-cell labels count all 9 as in b,
    and the values stay below the robust DP over sampled means (and within its lattice terms)."""
    s = vdp_system()
    grid = Grid(X, 16)
    ab = build_robust_abstraction(s, grid, InputGrid.from_box(s.inputs, 5))
    lo_b, hi_b = [-1.5, -2.625], [-0.375, -1.5]  # cell faces of the 16 x 16 grid on [-3, 3]^2
    regions, dfa = _regions_and_dfa("F b", b=(lo_b, hi_b))
    H = 6
    res = synthesize(SynthesisProblem(s, dfa, regions, grid=GridLayers(ab), horizon=H))
    ours = res.values.grid[0, dfa.initial_index]
    lo_c, hi_c = grid.cell_bounds(np.arange(grid.n_cells))
    target = np.all((lo_c >= lo_b) & (hi_c <= hi_b), axis=1)
    assert target.sum() == 9
    V = sampled_robust_dp(ab, target, H, k=15)
    assert np.all(ours <= V + 1e-12)
    assert np.all(ours >= V - H * lattice_terms_per_step(ab, 15))
    assert V.max() > 0.5


def test_the_exact_cell_labels_hold_the_letter_of_every_point_of_the_cell():
    """A 3-D state whose outputs skip an axis (C = [[1, 0, 0], [0, 0, 1]]), regions on cell faces
    and a degenerate one: the successor sets of each cell (through the backup's output mapping)
    hold the DFA step of the true letter of its corners, face midpoints and random points."""
    from stochsynth.synthesis._grid_backup import GridBackup

    s = NonlinearStochasticSystem(["0.5*x1", "0.5*x2", "0.5*x3 + u1"], 0.3 * np.eye(3), C=[[1, 0, 0], [0, 0, 1]],
                                  states=([0.0] * 3, [5.0, 4.0, 6.0]), inputs=([-1.0], [1.0]))
    grid = Grid(s.states, (5, 4, 6))
    ab = build_robust_abstraction(s, grid, InputGrid.from_box(s.inputs, 3), step_loss=1e-2)
    regions = ss.RegionSet({"a": {"lower": [1.0, 2.0], "upper": [3.0, 4.0]},
                            "b": {"lower": [2.0, 0.5], "upper": [4.0, 0.5]}}, dim=2)
    dfa = ss.scltl_to_dfa("!a U b", atoms=regions.atoms)
    layers = GridLayers(ab)
    backup = GridBackup(layers, dfa, regions)
    assert backup.cell_boxes is not None
    succ = backup.successors_at(None)[0]  # (n_states, N, n_states)
    rng = np.random.default_rng(10)
    lo, hi = grid.cell_bounds(np.arange(grid.n_cells))
    corners = np.stack(np.meshgrid(*[[0.0, 0.5, 1.0]] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    fractions = np.vstack([corners, rng.uniform(0, 1, (50, 3))])
    table = np.asarray(dfa.table)
    for q in dfa.live_indices:
        points = lo[:, None, :] + fractions[None] * (hi - lo)[:, None, :]
        letters = regions.label(points.reshape(-1, 3) @ np.asarray(s.C).T).reshape(grid.n_cells, -1)
        nxt = table[q][letters]
        assert np.all(np.take_along_axis(succ[q], nxt, axis=1))


def test_the_build_shows_a_progress_bar_that_ends_at_its_predicted_work(monkeypatch):
    """Every chunk of enclosures and queries is one unit: the bar's total, fixed before the work, is met
    exactly; smaller chunks make several of each (and the same abstraction)."""
    import stochsynth.abstraction._robust as robust
    import stochsynth.abstraction._robust_lattice as lattice
    from support import record_progress_bars

    s = vdp_system()
    grid, U = Grid(X, 30), InputGrid.from_box(s.inputs, 5)
    whole = build_robust_abstraction(s, grid, U, progress=False)
    monkeypatch.setattr(robust, "_MEMORY_QUERIES", 2 * grid.n_cells)  # two inputs per chunk: 3 chunks
    monkeypatch.setattr(lattice, "_QUERY_CHUNK", 1000)  # 4500 queries: 5 chunks, two passes
    bars = record_progress_bars(monkeypatch, robust)
    ab = build_robust_abstraction(s, grid, U, progress=True)
    assert len(bars) == 1 and bars[0].total == bars[0].n == 13 and bars[0].closed  # 3 + 2 * 5
    np.testing.assert_array_equal(ab.reach_lower, whole.reach_lower)
    np.testing.assert_array_equal(ab.reach_upper, whole.reach_upper)

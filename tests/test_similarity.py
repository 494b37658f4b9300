"""Similarity quantification (Lemma A.1, App. A) and waypoint precision (App. B), issue 4."""

import math

import numpy as np
import pytest

from stochsynth import InfeasiblePrecisionError, InvalidValueError, LinearStochasticSystem, ShapeError, SolverError
from stochsynth.similarity import (
    LmiSettings,
    delta_from_r,
    precision_for_delta,
    quantify,
    r_from_delta,
    smallest_feasible_precision,
    waypoint_bound,
    waypoint_precision,
)
from stochsynth.similarity import _solver as solver_module
from stochsynth.similarity._solver import SolveOutcome

X = {"lower": [-5, -5], "upper": [5, 5]}
U = {"lower": [-1, -1], "upper": [1, 1]}
DEV_283 = np.full(2, 10 / 283)  # full cell width of a 283x283 grid on [-5, 5]^2 (tensor kernel)
I2 = np.eye(2)


def system(Bw, *, A=0.9 * I2, B=0.5 * I2, C=None, inputs=U):
    return LinearStochasticSystem(A, B, Bw, C=C, states=X, inputs=inputs)


CAR_PARK = system(math.sqrt(0.5) * I2)
DELIVERY = system(0.5 * I2, inputs={"lower": [-1.25, -1.25], "upper": [1.25, 1.25]})
UNIT_NOISE = system(I2)


# ------------------------------------------------------------------ paper reference values
def test_car_park_delta_matrix():
    """Sec. 7.1 (car park): eps = [0.5, 0.2] gives delta = [[0, 0.168], [0, 0.0169]], D = I."""
    res = quantify(CAR_PARK, DEV_283, [0.5, 0.2])
    np.testing.assert_allclose(res.delta, [[0, 0.168], [0, 0.0169]], atol=1e-3)
    np.testing.assert_array_equal(res.D, I2)
    assert res.delta.shape == (2, 2) and res.F.shape == (2, 2, 2, 2)
    assert res.r.shape == res.lam.shape == (2, 2)


def test_package_delivery_delta_matrix():
    """Sec. 4 and 7.2 (package delivery A): eps = [0.5, 0.3] gives [[0, 0.1586], [0, 0.0160]]."""
    res = quantify(DELIVERY, DEV_283, [0.5, 0.3])
    np.testing.assert_allclose(res.delta, [[0, 0.1586], [0, 0.0160]], atol=1e-3)


def test_single_layer_values():
    """Lemma A.1, single layer, A = 0.9I, Bw = I, deviation 0.1.

    Closed form: F = -c I with (0.9 - c) eps + ||beta|| = eps, r = c eps.
    """
    res = quantify(UNIT_NOISE, [0.1, 0.1], 1.005)
    assert isinstance(res.delta, float) and isinstance(res.eps, float)
    assert res.delta == pytest.approx(0.0163, abs=1e-3)
    c = math.sqrt(0.02) / 1.005 - 0.1  # shift gain needed: r = c eps
    assert res.delta == pytest.approx(math.erf(c * 1.005 / (2 * math.sqrt(2))), abs=1e-5)
    assert quantify(UNIT_NOISE, [0.1, 0.1], 1.4143).delta < 1e-4


def test_infeasible_precision_states_the_smallest_feasible_one():
    """Lemma A.1: eps below max ||beta||_D = 0.1 sqrt(2) has no solution of the contraction LMI."""
    with pytest.raises(InfeasiblePrecisionError) as info:
        quantify(UNIT_NOISE, [0.1, 0.1], 0.14)
    err = info.value
    assert err.eps == 0.14
    assert err.smallest_feasible == pytest.approx(0.1 * math.sqrt(2), rel=1e-3)
    assert err.smallest_feasible >= 0.1 * math.sqrt(2)  # the necessary bound
    assert f"{err.smallest_feasible:.6g}" in str(err) and "smallest feasible precision" in str(err)
    assert quantify(UNIT_NOISE, [0.1, 0.1], err.smallest_feasible).delta < 1
    assert quantify(UNIT_NOISE, [0.1, 0.1], err.smallest_feasible * 1.001).delta < 1
    assert smallest_feasible_precision(UNIT_NOISE, [0.1, 0.1]) == pytest.approx(
        err.smallest_feasible, rel=1e-4
    )


def test_infeasible_layer_in_a_vector_raises():
    with pytest.raises(InfeasiblePrecisionError) as info:
        quantify(UNIT_NOISE, [0.1, 0.1], [1.0, 0.1])
    assert info.value.smallest_feasible == pytest.approx(0.1 * math.sqrt(2), rel=1e-3)


# ------------------------------------------------------------------ independent a-posteriori check
def _paper_lmis(system_, deviation, eps_i, eps_j, D, F, lam, r, K=None):
    """Smallest eigenvalues of eq:LMI_delta built here with numpy (all 2^n vertices)."""
    A = system_.A if K is None else system_.A + system_.B @ K
    n, nw = system_.n, system_.nw
    alpha = eps_j / eps_i
    inp = np.block([[D / eps_i**2, F.T], [F, r**2 * np.eye(nw)]])
    worst = np.linalg.eigvalsh(inp)[0]
    for signs in np.array(np.meshgrid(*[[-1, 1]] * n)).T.reshape(-1, n):
        beta = (signs * deviation).reshape(n, 1)
        DM = D @ (A + system_.Bw @ F)
        L = np.block(
            [
                [lam * D, np.zeros((n, 1)), DM.T],
                [np.zeros((1, n)), np.array([[(alpha**2 - lam) * eps_i**2]]), (D @ beta).T],
                [DM, D @ beta, D],
            ]
        )
        worst = min(worst, np.linalg.eigvalsh(L)[0])
    return worst


@pytest.mark.parametrize(
    "sys_, eps", [(CAR_PARK, [0.5, 0.2]), (DELIVERY, [0.5, 0.3]), (UNIT_NOISE, [1.005, 0.3])]
)
def test_returned_point_satisfies_the_lmis(sys_, eps):
    """Lemma A.1: at the returned (lambda_ij, F_ij, r_ij) both LMIs hold (numpy eigenvalues)."""
    dev = DEV_283 if sys_ is not UNIT_NOISE else np.array([0.1, 0.1])
    res = quantify(sys_, dev, eps)
    for i in range(2):
        for j in range(2):
            worst = _paper_lmis(sys_, dev, eps[i], eps[j], res.D, res.F[i, j], res.lam[i, j],
                                res.r[i, j])
            assert worst >= -1e-12, (i, j, worst)
            assert res.delta[i, j] >= math.erf(res.r[i, j] / (2 * math.sqrt(2)))  # 2 Phi(r/2) - 1


def test_delta_formula_direction():
    """Lemma A.1: r = |2 idf((1 - delta)/2)|, i.e. delta = 2 Phi(r/2) - 1, increasing in r."""
    assert delta_from_r(0.0) == 0.0
    assert delta_from_r(0.424225) == pytest.approx(0.168, abs=1e-3)
    assert delta_from_r(1.0) > delta_from_r(0.5)
    for d in (0.0, 0.0169, 0.168, 0.9):
        assert delta_from_r(r_from_delta(d)) == pytest.approx(d, abs=1e-12)
        assert delta_from_r(r_from_delta(d)) >= d  # rounded up


# ------------------------------------------------------------------ inverse question
def test_precision_for_delta_round_trip():
    eps = precision_for_delta(UNIT_NOISE, [0.1, 0.1], 0.0163)
    assert quantify(UNIT_NOISE, [0.1, 0.1], eps).delta <= 0.0163
    assert eps == pytest.approx(1.005, rel=2e-3)
    assert quantify(UNIT_NOISE, [0.1, 0.1], eps * 0.99).delta > 0.0163
    with pytest.raises(InvalidValueError, match="delta"):
        precision_for_delta(UNIT_NOISE, [0.1, 0.1], 1.0)


# ------------------------------------------------------------------ weighting matrix D
def test_optimised_D_is_not_worse_and_bounds_the_output():
    """eq:LMI_D: C^T C <= D; with C = I the optimised D is not worse than D = I (App. A)."""
    base = quantify(CAR_PARK, DEV_283, 0.2)
    opt = quantify(CAR_PARK, DEV_283, 0.2, optimize_D=True)
    assert opt.delta <= base.delta + 1e-12
    assert np.linalg.eigvalsh(opt.D - CAR_PARK.C.T @ CAR_PARK.C)[0] >= 0
    base2 = quantify(CAR_PARK, DEV_283, [0.5, 0.2])
    opt2 = quantify(CAR_PARK, DEV_283, [0.5, 0.2], optimize_D=True)
    assert np.all(np.diag(opt2.delta) <= np.diag(base2.delta) + 1e-12)
    assert np.linalg.eigvalsh(opt2.D - I2)[0] >= 0
    for i in range(2):
        for j in range(2):
            assert _paper_lmis(CAR_PARK, DEV_283, [0.5, 0.2][i], [0.5, 0.2][j], opt2.D,
                               opt2.F[i, j], opt2.lam[i, j], opt2.r[i, j]) >= -1e-12


def test_optimised_D_helps_an_anisotropic_system():
    """App. A, P = D^-1: a coupled A and unequal noise gain from a non-identity D."""
    sys_ = system(np.diag([0.7, 0.2]), A=[[0.9, 0.4], [0.0, 0.7]])
    base = quantify(sys_, DEV_283, 0.3)
    opt = quantify(sys_, DEV_283, 0.3, optimize_D=True)
    assert opt.D_source == "optimised" and opt.delta < 0.9 * base.delta
    assert np.linalg.eigvalsh(opt.D - I2)[0] >= 0
    assert _paper_lmis(sys_, DEV_283, 0.3, 0.3, opt.D, opt.F[0, 0], opt.lam[0, 0],
                       opt.r[0, 0]) >= -1e-12


def test_singular_output_matrix_optimises_D():
    """C = [1 0]: C^T C is singular, so D is optimised and must still satisfy C^T C <= D."""
    sys_ = system(math.sqrt(0.5) * I2, C=[[1.0, 0.0]])
    res = quantify(sys_, DEV_283, 0.3)
    assert res.D_source == "optimised"
    assert np.linalg.eigvalsh(res.D - sys_.C.T @ sys_.C)[0] >= 0
    assert np.linalg.eigvalsh(res.D)[0] > 0
    assert 0 <= res.delta < 1


def test_given_D_is_checked():
    with pytest.raises(InvalidValueError, match="C\\^T C <= D"):
        quantify(CAR_PARK, DEV_283, 0.3, D=0.5 * I2)
    with pytest.raises(InvalidValueError, match="symmetric"):
        quantify(CAR_PARK, DEV_283, 0.3, D=[[2.0, 1.0], [0.0, 2.0]])
    res = quantify(CAR_PARK, DEV_283, 0.3, D=2 * I2)
    assert res.D_source == "given"
    np.testing.assert_array_equal(res.D, 2 * I2)


# ------------------------------------------------------------------ interface u = uh + K e
def test_zero_feedback_equals_no_feedback():
    a = quantify(CAR_PARK, DEV_283, [0.5, 0.2])
    b = quantify(CAR_PARK, DEV_283, [0.5, 0.2], K=np.zeros((2, 2)))
    np.testing.assert_allclose(a.delta, b.delta, atol=1e-9)
    assert b.input_share == 0.0 and b.abstract_inputs == CAR_PARK.inputs


def test_feedback_changes_the_result_consistently():
    """K = -0.2 I makes A + B K = 0.8 I: the same result as the system with A = 0.8 I."""
    K = -0.2 * I2
    with_k = quantify(CAR_PARK, DEV_283, [0.5, 0.2], K=K)
    equivalent = quantify(system(math.sqrt(0.5) * I2, A=0.8 * I2), DEV_283, [0.5, 0.2])
    np.testing.assert_allclose(with_k.delta, equivalent.delta, atol=1e-6)
    assert with_k.delta[0, 1] < quantify(CAR_PARK, DEV_283, [0.5, 0.2]).delta[0, 1]
    worst = _paper_lmis(CAR_PARK, DEV_283, 0.5, 0.2, with_k.D, with_k.F[0, 1], with_k.lam[0, 1],
                        with_k.r[0, 1], K=K)
    assert worst >= -1e-12
    # |K e|_k <= 0.2 * 0.5 on ||e|| <= 0.5, half width 1: share 0.1
    assert with_k.input_share == pytest.approx(0.1, rel=1e-6)
    np.testing.assert_allclose(with_k.abstract_inputs.upper, [0.9, 0.9], rtol=1e-6)
    with pytest.raises(InvalidValueError, match="input axis"):
        quantify(CAR_PARK, DEV_283, [0.5, 0.2], K=K, input_share=0.05)
    assert quantify(CAR_PARK, DEV_283, [0.5, 0.2], K=K, input_share=0.3).input_share == 0.3


# ------------------------------------------------------------------ errors and result object
def test_shape_errors_name_the_argument():
    with pytest.raises(ShapeError, match="deviation.*length 2"):
        quantify(CAR_PARK, [0.1, 0.1, 0.1], 0.3)
    with pytest.raises(ShapeError, match="eps"):
        quantify(CAR_PARK, DEV_283, [[0.3, 0.2]])
    with pytest.raises(ShapeError, match="D must have shape \\(2, 2\\)"):
        quantify(CAR_PARK, DEV_283, 0.3, D=np.eye(3))
    with pytest.raises(ShapeError, match="K must have shape \\(2, 2\\)"):
        quantify(CAR_PARK, DEV_283, 0.3, K=np.zeros((1, 2)))
    with pytest.raises(InvalidValueError, match="eps"):
        quantify(CAR_PARK, DEV_283, [0.3, -0.1])
    with pytest.raises(InvalidValueError, match="deviation"):
        quantify(CAR_PARK, [-0.1, 0.1], 0.3)


def test_solver_failure_is_reported_with_its_status(monkeypatch):
    monkeypatch.setattr(solver_module, "run_solver",
                        lambda problem, name: SolveOutcome(name, "solver_error"))
    with pytest.raises(SolverError, match="solver_error"):
        quantify(CAR_PARK, DEV_283, 0.3)


def test_infeasible_switch_can_be_given_delta_one():
    """Noise on axis 0 only: axis 1 contracts by 0.9 alone, so 0.5 -> 0.2 is impossible."""
    sys_ = system(np.array([[1.0], [0.0]]))
    dev = np.array([0.01, 0.01])
    with pytest.raises(InfeasiblePrecisionError, match="reachable from 0.5"):
        quantify(sys_, dev, [0.5, 0.2])
    res = quantify(sys_, dev, [0.5, 0.2], lmi=LmiSettings(infeasible_switch="one"))
    assert res.delta[0, 1] == 1.0 and math.isinf(res.r[0, 1])
    assert res.delta[1, 1] < 1 and res.F.shape == (2, 2, 1, 2)


def test_result_explains_itself():
    res = quantify(CAR_PARK, DEV_283, [0.5, 0.2])
    text = str(res)
    assert "switch 0->1" in text and "CLARABEL" in text and "D (C^T C)" in text
    assert res.status[0][1].startswith("optimal")
    with pytest.raises(ValueError):
        res.delta[0, 0] = 1.0


# ------------------------------------------------------------------ waypoint precision (App. B)
def test_waypoint_precision_paper_value():
    """Sec. 7.3 / App. B: A = 0.9I, B = 0.5I, K = -1.4I, Bw = 0.5I, Delta_w = 1e-4: 2.6825."""
    sys_ = system(0.5 * I2, inputs={"lower": [-5, -5], "upper": [5, 5]})
    eps_w = waypoint_precision(sys_, -1.4 * I2, 1e-4)
    assert eps_w == pytest.approx(2.6825, abs=1e-3)
    info = waypoint_bound(sys_, -1.4 * I2, 1e-4)
    assert info.closed_loop_norm == pytest.approx(0.2)
    assert info.chi2_quantile == pytest.approx(-2 * math.log(1e-4))
    # scaling Dw describes the same ellipsoid: eps_w scales by sqrt(c)
    assert waypoint_precision(sys_, -1.4 * I2, 1e-4, Dw=4 * I2) == pytest.approx(2 * eps_w)


def test_waypoint_precision_needs_a_contraction():
    with pytest.raises(InvalidValueError, match="1.1"):
        waypoint_precision(CAR_PARK, 0.4 * I2, 1e-4)
    with pytest.raises(ShapeError, match="K"):
        waypoint_precision(CAR_PARK, np.eye(3), 1e-4)
    with pytest.raises(InvalidValueError, match="delta_w"):
        waypoint_precision(CAR_PARK, -1.4 * I2, 0.0)


def test_a_discarded_candidate_d_is_not_diagnosed(monkeypatch):
    """The infeasibility diagnosis (a bisection of SDP solves) runs only for an error the user
    sees: the default D fails at 0.5 here and the optimised one is used (4 pair solves, 64
    before)."""
    calls = []
    solve = solver_module.PairSolver.solve
    monkeypatch.setattr(solver_module.PairSolver, "solve", lambda self, *a, **k: calls.append(a) or solve(self, *a, **k))
    sys_ = LinearStochasticSystem([[0.5, 2.0], [0.0, 0.5]], np.eye(2), [[0.0], [0.1]],
                                  states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
    res = quantify(sys_, np.array([0.05, 0.05]), 0.5, optimize_D=True)
    assert res.delta < 0.1
    assert len(calls) <= 4


def test_tables_certified_by_the_weighting_design_are_not_solved_again(monkeypatch):
    """quantify(optimize_D=True) reuses the table design() certified for the default D, and
    interface_gain the one of its optimised (D, K): same results, 16 and 6 pair solves (20 and 8
    before)."""
    from stochsynth.similarity import interface_gain

    calls = []
    solve = solver_module.PairSolver.solve
    monkeypatch.setattr(solver_module.PairSolver, "solve", lambda self, *a, **k: calls.append(a) or solve(self, *a, **k))
    res = quantify(CAR_PARK, DEV_283, [0.5, 0.2], optimize_D=True)
    np.testing.assert_allclose(res.delta, [[0, 0.168], [0, 0.0169]], atol=1e-3)
    assert res.D_source == "C^T C" and len(calls) <= 16
    chain = LinearStochasticSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], noise_cov=0.01 * np.eye(2),
                                   states=([-10, -10], [10, 10]), inputs=([-1.0], [1.0]))
    calls.clear()
    K, res = interface_gain(chain, np.array([0.02, 0.02]), 0.2, input_share=0.5, optimize_D=True)
    assert res.D_source == "optimised" and res.delta < 0.06 and len(calls) <= 6
    again = quantify(chain, np.array([0.02, 0.02]), 0.2, D=res.D, K=K)
    assert again.delta == res.delta


def test_no_weighting_diagnosis_designs_each_precision_once(monkeypatch):
    """C = [1, 0] (C^T C singular, D optimised), eps = [0.3, 0.02]: 0.02 fails for every D; the
    diagnosis designs each single precision once (0.3 and 0.02 were designed twice before)."""
    from stochsynth.similarity import _quantify as quantify_module

    calls = []
    design = quantify_module.design
    monkeypatch.setattr(quantify_module, "design",
                        lambda data, **k: calls.append(tuple(np.atleast_1d(data.precisions))) or design(data, **k))
    sys_ = system(math.sqrt(0.5) * I2, C=[[1.0, 0.0]])
    with pytest.raises(InfeasiblePrecisionError, match=r"layer precision eps = 0.02 is infeasible for every weighting D"):
        quantify(sys_, DEV_283, [0.3, 0.02])
    singles = [c for c in calls if len(c) == 1]
    assert (0.3,) in singles and (0.02,) in singles and len(singles) == len(set(singles))

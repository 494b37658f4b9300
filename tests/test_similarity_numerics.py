"""Numerics of the similarity quantification: a 4-D model, quiet solvers, safe-side rounding.

BAS 4-D (ARCH-COMP CS1, notes/benchmarks.md, standard-deviation reading), deviation
(0.01, 0.01, 0.5, 0.5), C = [I 0]: C^T C is singular, so D is optimised.
"""

import math
import warnings

import numpy as np
import pytest

from lemma_a1_reference import check_result, exactly_positive_semidefinite
from stochsynth import InfeasiblePrecisionError, LinearStochasticSystem, SolverError
from stochsynth.similarity import _solver as solver_module
from stochsynth.similarity import delta_from_r, quantify, r_from_delta
from stochsynth.similarity._checks import default_D
from stochsynth.similarity._verify import ContractionData, certified_radius, contraction_holds

BAS = LinearStochasticSystem(
    [[.6682, 0, .02632, 0], [0, .6830, 0, .02096], [1.0005, 0, -.000499, 0],
     [0, .8004, 0, .1996]],
    [[.1320], [.1402], [0], [0]],
    np.diag([0.0774, 0.0774, 0.3872, 0.3098]),
    C=[[1, 0, 0, 0], [0, 1, 0, 0]], states=([15] * 4, [25] * 4), inputs=([15], [22]),
)
BAS_DEV = np.array([0.01, 0.01, 0.5, 0.5])
I2 = np.eye(2)
CAR_PARK = LinearStochasticSystem(0.9 * I2, 0.5 * I2, math.sqrt(0.5) * I2,
                                  states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
DEV_283 = np.full(2, 10 / 283)


@pytest.mark.parametrize("eps", [0.1, 0.05, 0.02])
def test_bas_4d_is_certified_and_quiet(eps, capfd):
    """Lemma A.1 on a 4-D model: every eps certified (checked here), nothing printed or warned."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = quantify(BAS, BAS_DEV, eps)
    out, err = capfd.readouterr()
    assert caught == [] and out == "" and err == ""
    assert res.D_source == "optimised" and 0 < res.delta < 1
    check_result(BAS, res, BAS_DEV)  # both LMIs at all 16 vertices and C^T C <= D exactly


@pytest.mark.slow
def test_bas_4d_infeasible_precision_says_what_is_feasible():
    """eps = 0.01 < ||C beta||_2 = 0.0141 is infeasible for every D >= C^T C (eq:LMI_D)."""
    with pytest.raises(InfeasiblePrecisionError) as info:
        quantify(BAS, BAS_DEV, 0.01)
    err = info.value
    assert err.smallest_feasible >= 0.01 * math.sqrt(2)  # necessary bound, independent
    assert f"{err.smallest_feasible:.4g}" in str(err)
    assert quantify(BAS, BAS_DEV, err.smallest_feasible).delta < 1


# ------------------------------------------------------------------ solver statuses
def test_run_solver_captures_warnings(capfd):
    class Noisy:
        status = "optimal_inaccurate"

        def solve(self, **options):
            warnings.warn("Solution may be inaccurate. Try another solver.", UserWarning, stacklevel=2)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = solver_module.run_solver(Noisy(), "CLARABEL")
    assert caught == [] and capfd.readouterr() == ("", "")
    assert out.status == "optimal_inaccurate" and out.candidate
    assert out.messages == ("Solution may be inaccurate",)


def test_inaccurate_point_accepted_only_after_verification(monkeypatch):
    real = solver_module.run_solver

    def inaccurate(problem, name):
        real(problem, name)
        return solver_module.SolveOutcome(name, "optimal_inaccurate", ("Solution may be inaccurate",))

    monkeypatch.setattr(solver_module, "run_solver", inaccurate)
    res = quantify(CAR_PARK, DEV_283, 0.2)
    assert res.status[0][0] == "optimal_inaccurate, verified"
    assert any("independent eigenvalue check" in note for note in res.notes)
    assert "note:" in str(res)
    check_result(CAR_PARK, res, DEV_283)


def test_corrupted_inaccurate_point_is_rejected(monkeypatch):
    """A returned point that violates the LMI is never accepted, whatever the status says."""
    real = solver_module.run_solver

    def corrupt(problem, name):
        real(problem, name)
        for var in problem.variables():
            if var.name().startswith("F_"):
                var.value = var.value + 5.0  # far off: the contraction fails
        return solver_module.SolveOutcome(name, "optimal_inaccurate")

    monkeypatch.setattr(solver_module, "run_solver", corrupt)
    with pytest.raises(SolverError, match="no solver certified.*optimal_inaccurate"):
        quantify(CAR_PARK, DEV_283, 0.2)


# ------------------------------------------------------------------ safe-side rounding
def test_contraction_on_the_boundary_is_rejected():
    """Scalar case with a singular (exactly PSD) contraction matrix: the margin rejects it.

    n = 1, D = 1, beta = 0: L = [[lam, 0, m], [0, alpha^2 - lam, 0], [m, 0, 1]] with
    m = a + f is PSD with a zero eigenvalue for lam = m^2; lam = 1.01 m^2 is strictly PSD.
    """
    a, f = 0.9, -0.3
    m2 = (a + f) ** 2
    args = dict(data=ContractionData(Abar=[[a]], Bw=[[1.0]], D=[[1.0]], vertices=[[0.0]]), F=[[f]], eps_i=1.0)
    assert not contraction_holds(lam=m2, alpha=math.sqrt(m2), **args)
    assert contraction_holds(lam=1.01 * m2, alpha=math.sqrt(1.02 * m2), **args)
    assert not contraction_holds(lam=-1e-3, alpha=1.0, **args)


def test_radius_is_rounded_up():
    rng = np.random.default_rng(3)
    M = rng.standard_normal((3, 3))
    D = M @ M.T + 0.1 * np.eye(3)
    F = rng.standard_normal((2, 3))
    eps = 0.37
    exact = eps * math.sqrt(np.linalg.eigvalsh(F @ np.linalg.inv(D) @ F.T)[-1])
    r = certified_radius(D, F, eps)
    assert exact < r <= exact * (1 + 1e-6)
    assert certified_radius(D, np.zeros((2, 3)), eps) == 0.0


def test_delta_and_r_round_to_the_safe_side():
    """delta = 2 Phi(r/2) - 1 rounded up against math.erf; r from delta rounded down."""
    for r in (1e-6, 0.0424, 0.424225, 1.0, 3.0):
        assert delta_from_r(r) >= math.erf(r / (2 * math.sqrt(2)))
    for d in (1e-6, 0.0169, 0.168, 0.9):
        assert math.erf(r_from_delta(d) / (2 * math.sqrt(2))) <= d


def test_default_D_dominates_an_inexact_gram_exactly():
    """C with entries whose products round: the default D satisfies C^T C <= D exactly."""
    C = np.array([[0.1, 0.2], [0.3, 0.7]])
    sys_ = LinearStochasticSystem(0.9 * I2, I2, I2, C=C, states=([-1, -1], [1, 1]),
                                  inputs=([-1, -1], [1, 1]))
    D = default_D(sys_)
    assert exactly_positive_semidefinite(D, C)
    assert not exactly_positive_semidefinite(C.T @ C - 1e-15 * np.eye(2), C)  # the check bites
    np.testing.assert_allclose(D, C.T @ C, rtol=0, atol=1e-13)  # lifted by round-off only
    res = quantify(sys_, [0.01, 0.01], 0.5)
    check_result(sys_, res, [0.01, 0.01])

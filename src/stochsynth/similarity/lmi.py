"""Similarity quantification (eps, delta) by the LMIs of Lemma A.1 (paper, Appendix A).

Setting
-------
Real model ``x+ = A x + B u + Bw w`` and grid abstraction ``xh+ = Pi(A xh + B uh + Bw wh)``,
written as ``xh+ = A xh + B uh + Bw (wh_gamma - gamma) + beta`` with ``beta`` in the
abstraction's deviation box ``[-deviation, deviation]`` (``GridAbstraction.deviation``).
Relations ``R_i = {(xh, x) : ||x - xh||_D <= eps_i}``, ``||e||_D = sqrt(e^T D e)`` with one
``D`` for all layers and ``C^T C <= D`` (eq:LMI_D), so that ``||y - yh||_2 <= eps_i``.

Interface ``u = uh + K (x - xh)`` (``K = 0``, the paper's ``u = uh``, by default).  The error
``e = x - xh`` then evolves, on the coupling event ``w = wh_gamma``, as
``e+ = (A + B K) e + Bw gamma - beta`` with the noise shift ``gamma = F e``.

For a switch from layer i to layer j (``alpha = eps_j / eps_i``) Lemma A.1 asks for
``lambda >= 0``, ``F`` and ``r`` with, for every vertex ``beta_l`` of the deviation box,

    [ D/eps_i^2  F^T   ]                       (input bound: ||F e||_2 <= r on R_i)
    [ F          r^2 I ]  >= 0,

    [ lambda D    0                        (D M)^T    ]
    [ 0           (alpha^2-lambda) eps_i^2 (D beta_l)^T ]  >= 0,   M = A + B K + Bw F
    [ D M         D beta_l                 D          ]
                                               (contraction: R_i is mapped into R_j),

and then ``delta_ij = 2 Phi(r/2) - 1`` (equivalently ``r = |2 Phi^-1((1 - delta)/2)|``, the
paper's formula): the total-variation distance between ``N(0, I)`` and ``N(gamma, I)`` with
``||gamma|| = r``.  It grows with r; r = 0 gives delta = 0.

How it is solved
----------------
With D fixed both inequalities are linear in ``(lambda, F, r^2)``.  The solver works on the
congruent, eps-normalised form (congruence by ``diag(I, 1/eps_i, I)`` and ``diag(I, eps_i I)``):

    [ D  F^T   ]            [ lambda D  0            (D M)^T   ]
    [ F  rho I ] >= 0,      [ 0         alpha^2-lambda (D b_l)^T ] >= tau I,   b_l = beta_l/eps_i,
                            [ D M       D b_l        D         ]

minimising ``rho = r^2 / eps_i^2``.  Soundness does not rest on the solver's optimal value:

1. the contraction LMI is solved with a small margin ``tau`` and then *verified* in the paper's
   form with numpy eigenvalues at the returned ``(lambda, F)``, at every vertex;
2. the radius is recomputed in closed form from the returned F,
   ``r = eps_i ||F D^{-1/2}||_2`` (the exact smallest r of the input bound for this F), rounded
   up and increased until the input-bound matrix has a non-negative smallest eigenvalue;
3. delta is computed from that r and rounded up.

When the optimal radius is (near) zero, ``F = 0`` is tried separately, so that switches the
contraction of A alone achieves get delta exactly 0 (the paper's zero entries).

The symmetric deviation box makes the LMI for ``-beta`` congruent to the one for ``beta``, so
only half of the ``2**n`` vertices enter the SDP (the verification uses all of them).

Weighting matrix D
------------------
* given: checked (symmetric, positive definite, ``C^T C <= D``, else an error);
* ``D=None`` (default): ``D = C^T C`` when it is positive definite (``D = I`` for ``C = I``:
  the paper's choice, reproducing its numbers), otherwise D is optimised;
* ``optimize_D=True``: optimised by the change of variables ``P = D^{-1}``, ``G = F P``
  (congruence of the contraction LMI by ``diag(P, 1, P)`` and of the input bound by
  ``diag(P, I)``), under which everything is linear in ``(P, G, rho)`` for fixed lambdas, and
  ``C^T C <= D`` becomes ``C P C^T <= I``.  The lambdas are searched on a grid of a common
  fraction ``lambda_ij = t alpha_ij^2``, then improved by alternating fixed-D solves (lambda
  free) and fixed-lambda solves (P free).  Objective: ``sum_ij w_ij r_ij^2`` with ``w_ii = 1``
  and ``w_ij = SWITCH_WEIGHT`` (1e-2) for switches: staying in a layer is paid at every step,
  a switch only when taken (an unweighted sum would favour a large D that makes the switches
  cheap and every stay dearer).  Only the relative shape and scale of D beyond ``C^T C`` are
  free; a larger D is a tighter relation at the same labelled precision.  The final D is
  re-certified and the candidate (optimised or default/given) with the smaller weighted delta
  ``sum_ij w_ij delta_ij`` is kept, so optimising never makes that objective worse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy.special import erf, erfinv

from ..errors import InfeasiblePrecisionError, InvalidValueError, ShapeError, SolverError
from ..model.system import Box, LinearStochasticSystem, as_matrix, as_positive_definite, as_vector

__all__ = [
    "SimilarityResult",
    "quantify",
    "precision_for_delta",
    "smallest_feasible_precision",
    "optimize_weighting",
    "delta_from_r",
    "r_from_delta",
    "deviation_vertices",
    "contraction_matrix",
    "input_bound_matrix",
    "feedback_input_bound",
]

#: Default margin of the contraction LMI in its normalised form (relative to max(1, ||D||)).
DEFAULT_MARGIN = 1e-7
#: Below this optimal ``r/eps_i`` the choice ``F = 0`` (delta exactly 0) is tried.
_ZERO_F_THRESHOLD = 1e-3
_FEASIBLE = ("optimal", "optimal_inaccurate")
_INFEASIBLE = ("infeasible", "infeasible_inaccurate")


# --------------------------------------------------------------------------------------------
# delta <-> r
# --------------------------------------------------------------------------------------------
def delta_from_r(r: float) -> float:
    """``delta = 2 Phi(r/2) - 1`` (Lemma A.1 solved for delta), rounded up.

    Parameters
    ----------
    r : float
        Bound on the norm of the noise shift, ``r >= 0``.

    Returns
    -------
    float
        The total-variation distance of ``N(0, I)`` and ``N(gamma, I)`` for ``||gamma|| = r``,
        increased by a relative ``1e-12`` so that floating point never rounds it down.
    """
    if not r >= 0:
        raise InvalidValueError(f"r must be >= 0, got {r}")
    if r == 0:
        return 0.0
    value = float(erf(r / (2.0 * math.sqrt(2.0))))
    return min(1.0, value * (1.0 + 1e-12) + 5e-324)


def r_from_delta(delta: float) -> float:
    """``r = |2 Phi^{-1}((1 - delta)/2)|``: the paper's formula, inverse of :func:`delta_from_r`."""
    if not 0 <= delta < 1:
        raise InvalidValueError(f"delta must lie in [0, 1), got {delta}")
    return float(2.0 * math.sqrt(2.0) * erfinv(delta))


# --------------------------------------------------------------------------------------------
# LMI matrices (paper form) and their numerical verification
# --------------------------------------------------------------------------------------------
def deviation_vertices(deviation) -> np.ndarray:
    """All distinct vertices of the box ``[-deviation, deviation]``, shape ``(k, n)``."""
    dev = np.asarray(deviation, dtype=float)
    n = dev.shape[0]
    bits = (np.arange(2**n)[:, None] >> np.arange(n)) & 1
    return np.unique(np.where(bits == 1, dev, -dev), axis=0)


def _half_vertices(deviation: np.ndarray) -> np.ndarray:
    """One vertex of each pair ``{beta, -beta}`` (the LMI is the same for both)."""
    verts = deviation_vertices(deviation)
    keep = []
    for v in verts:
        if not any(np.array_equal(-v, k) for k in keep):
            keep.append(v)
    return np.array(keep)


def contraction_matrix(Abar, Bw, D, F, lam, alpha, eps_i, beta) -> np.ndarray:
    """The contraction matrix of eq:LMI_delta (paper form) for one vertex ``beta``.

    ``Abar = A + B K`` (``A`` when the interface is ``u = uh``).
    """
    Abar, Bw, D, F = (np.asarray(a, dtype=float) for a in (Abar, Bw, D, F))
    beta = np.asarray(beta, dtype=float).reshape(-1, 1)
    n = Abar.shape[0]
    DM = D @ (Abar + Bw @ F)
    Db = D @ beta
    middle = np.array([[(alpha**2 - lam) * eps_i**2]])
    return np.block(
        [
            [lam * D, np.zeros((n, 1)), DM.T],
            [np.zeros((1, n)), middle, Db.T],
            [DM, Db, D],
        ]
    )


def input_bound_matrix(D, F, r, eps_i) -> np.ndarray:
    """The input-bound matrix ``[[D/eps_i^2, F^T], [F, r^2 I]]`` of eq:LMI_delta."""
    D, F = np.asarray(D, dtype=float), np.asarray(F, dtype=float)
    nw = F.shape[0]
    return np.block([[D / eps_i**2, F.T], [F, r**2 * np.eye(nw)]])


def _min_eig(matrix: np.ndarray) -> float:
    sym = 0.5 * (matrix + matrix.T)
    return float(np.linalg.eigvalsh(sym)[0])


def _contraction_holds(Abar, Bw, D, F, lam, alpha, eps_i, vertices) -> bool:
    """Whether the contraction LMI holds at every vertex.

    The normalised form (congruent to the paper's) must have a smallest eigenvalue above the
    floating-point error bound ``64 k eps_mach ||L||_2`` of the eigenvalue computation, so that
    a computed non-negative value is a true one; the paper's form must be non-negative too.
    """
    if lam < 0:
        return False
    for beta in vertices:
        if _min_eig(contraction_matrix(Abar, Bw, D, F, lam, alpha, eps_i, beta)) < 0:
            return False
        normalised = contraction_matrix(Abar, Bw, D, F, lam, alpha, 1.0, beta / eps_i)
        bound = 64 * normalised.shape[0] * np.finfo(float).eps * np.linalg.norm(normalised, 2)
        if _min_eig(normalised) < bound:
            return False
    return True


def _certified_radius(D: np.ndarray, F: np.ndarray, eps_i: float) -> float:
    """Smallest r of the input bound for this F (closed form), rounded up until it verifies."""
    chol = np.linalg.cholesky(D)
    FL = np.linalg.solve(chol, F.T).T  # F L^{-T}: ||F L^{-T}||_2 = ||F D^{-1/2}||_2
    r0 = eps_i * float(np.linalg.norm(FL, 2)) if F.size else 0.0
    if r0 == 0.0 and not np.any(F):
        return 0.0
    bump = max(1e-9 * r0, 1e-12)
    for _ in range(40):
        r = r0 + bump
        if _min_eig(input_bound_matrix(D, F, r, eps_i)) >= 0:
            return r
        bump *= 4.0
    raise SolverError(f"could not certify the input bound for F with radius near {r0:.6g}")


def feedback_input_bound(K, D, eps) -> np.ndarray:
    """Largest ``|(K e)_k|`` over ``{e : e^T D e <= eps^2}``, per input axis (exact).

    The support function of the ellipsoid: ``eps * sqrt((K D^{-1} K^T)_kk)``.

    Parameters
    ----------
    K : array_like, shape (m, n)
    D : array_like, shape (n, n), positive definite
    eps : float

    Returns
    -------
    numpy.ndarray, shape (m,)
    """
    K, D = np.asarray(K, dtype=float), np.asarray(D, dtype=float)
    KDK = K @ np.linalg.solve(D, K.T)
    return float(eps) * np.sqrt(np.maximum(np.diag(KDK), 0.0))


# --------------------------------------------------------------------------------------------
# Solvers
# --------------------------------------------------------------------------------------------
def _solver_order(solver: str | Sequence[str] | None) -> tuple[str, ...]:
    """The solvers to try in turn: MOSEK when installed, then Clarabel, then SCS."""
    import cvxpy as cp

    installed = set(cp.installed_solvers())
    if solver is not None:
        names = (solver,) if isinstance(solver, str) else tuple(solver)
        names = tuple(s.upper() for s in names)
        missing = [s for s in names if s not in installed]
        if missing:
            raise InvalidValueError(
                f"solver {missing[0]!r} is not installed; installed: {sorted(installed)}"
            )
        return names
    order = tuple(s for s in ("MOSEK", "CLARABEL", "SCS") if s in installed)
    if not order:
        raise SolverError(
            f"no SDP solver installed (need CLARABEL or SCS), have {sorted(installed)}"
        )
    return order


def _run_solver(problem, name: str) -> str:
    """Solve ``problem`` with solver ``name``; return cvxpy's status (``'error'`` on a crash)."""
    import cvxpy as cp

    try:
        if name == "SCS":
            problem.solve(solver=name, eps=1e-9, max_iters=200_000)
        else:
            problem.solve(solver=name)
    except (cp.error.SolverError, ArithmeticError, ValueError) as exc:
        return f"error ({type(exc).__name__}: {exc})"
    return str(problem.status)


@dataclass
class _PairSolution:
    lam: float
    F: np.ndarray
    r: float
    delta: float
    status: str
    solver: str


class _FixedDProblem:
    """Parametrised SDP of Lemma A.1 for a fixed D (normalised form), reused for every pair.

    Parameters set per pair: ``alpha^2``, the scaled vertices ``D beta_l / eps_i`` and the margin.
    With ``zero_F=True`` the shift is fixed to ``F = 0`` and the margin of the contraction is
    maximised instead (a check whether delta = 0 is achievable).
    """

    def __init__(self, Abar, Bw, D, n_vertices: int, *, zero_F: bool = False):
        import cvxpy as cp

        n, nw = Abar.shape[0], Bw.shape[1]
        self.n, self.nw, self.zero_F = n, nw, zero_F
        self.lam = cp.Variable(nonneg=True, name="lambda")
        self.a2 = cp.Parameter(nonneg=True, name="alpha2")
        self.tau = cp.Parameter(nonneg=True, name="tau")
        self.Db = [cp.Parameter(n, name=f"Db{l}") for l in range(n_vertices)]
        if zero_F:
            self.F = None
            self.t = cp.Variable(name="margin")
            MD = cp.Constant(D @ Abar)
            shift = self.t
        else:
            self.F = cp.Variable((nw, n), name="F")
            self.rho = cp.Variable(nonneg=True, name="rho")
            MD = D @ Abar + D @ Bw @ self.F
            shift = self.tau
        cons = []
        for Db in self.Db:
            L = cp.bmat(
                [
                    [self.lam * D, np.zeros((n, 1)), MD.T],
                    [
                        np.zeros((1, n)),
                        cp.reshape(self.a2 - self.lam, (1, 1), order="C"),
                        cp.reshape(Db, (1, n), order="C"),
                    ],
                    [MD, cp.reshape(Db, (n, 1), order="C"), D],
                ]
            )
            cons.append(0.5 * (L + L.T) - shift * np.eye(2 * n + 1) >> 0)
        if zero_F:
            cons.append(self.t <= 1.0)
            objective = cp.Maximize(self.t)
        else:
            Lin = cp.bmat([[D, self.F.T], [self.F, self.rho * np.eye(nw)]])
            cons.append(0.5 * (Lin + Lin.T) >> 0)
            objective = cp.Minimize(self.rho)
        self.problem = cp.Problem(objective, cons)

    def set_pair(self, D, alpha: float, eps_i: float, half_vertices: np.ndarray, tau: float):
        self.a2.value = float(alpha) ** 2
        self.tau.value = float(tau)
        for param, beta in zip(self.Db, half_vertices):
            param.value = D @ beta / eps_i

    def candidate(self) -> tuple[float, np.ndarray] | None:
        lam = self.lam.value
        if lam is None:
            return None
        F = np.zeros((self.nw, self.n)) if self.zero_F else self.F.value
        if F is None:
            return None
        return max(float(lam), 0.0), np.array(F, dtype=float)

    def optimal_rho(self) -> float:
        return float(self.rho.value) if not self.zero_F and self.rho.value is not None else math.inf


class _PairSolver:
    """Solves and certifies one switch ``eps_i -> eps_j`` for fixed D (see the module notes)."""

    def __init__(self, Abar, Bw, D, deviation, solvers, margin: float):
        self.Abar, self.Bw, self.D = Abar, Bw, D
        self.vertices = deviation_vertices(deviation)
        self.half = _half_vertices(deviation)
        self.solvers = solvers
        self.tau0 = margin * max(1.0, float(np.linalg.norm(D, 2)))
        self.main = _FixedDProblem(Abar, Bw, D, len(self.half))
        self._zero = None

    def _zero_problem(self) -> _FixedDProblem:
        if self._zero is None:
            self._zero = _FixedDProblem(self.Abar, self.Bw, self.D, len(self.half), zero_F=True)
        return self._zero

    def _verified(self, cand, alpha, eps_i) -> bool:
        if cand is None:
            return False
        lam, F = cand
        return _contraction_holds(self.Abar, self.Bw, self.D, F, lam, alpha, eps_i, self.vertices)

    def _attempt(self, prob: _FixedDProblem, alpha, eps_i):
        """Try each solver and margin.

        Returns ``(candidate or None, status, solver, certified_infeasible, log)``.
        """
        log = []
        for name in self.solvers:
            for tau in (self.tau0, 10 * self.tau0, 100 * self.tau0):
                prob.set_pair(self.D, alpha, eps_i, self.half, tau)
                status = _run_solver(prob.problem, name)
                log.append(f"{name}: {status}")
                if status in _INFEASIBLE:
                    return None, status, name, True, log
                if status in _FEASIBLE:
                    cand = prob.candidate()
                    if self._verified(cand, alpha, eps_i):
                        return cand, status, name, False, log
                    continue  # unverified: retry with a larger margin
                break  # solver error or unbounded: next solver
        return None, log[-1] if log else "not run", "", False, log

    def solve(self, eps_i: float, eps_j: float) -> _PairSolution | None:
        """Certified solution, or None when the contraction LMI is infeasible.

        Raises
        ------
        SolverError
            When no solver returns a verified point nor an infeasibility certificate.
        """
        alpha = eps_j / eps_i
        cand, status, name, infeasible, log = self._attempt(self.main, alpha, eps_i)
        if infeasible:
            return None
        if cand is None:
            raise SolverError(
                f"no solver certified the switch eps {eps_i:g} -> {eps_j:g}; statuses: "
                + "; ".join(log)
            )
        if math.sqrt(max(self.main.optimal_rho(), 0.0)) <= _ZERO_F_THRESHOLD:
            zero = self._try_zero_F(alpha, eps_i)
            if zero is not None:
                return zero
        lam, F = cand
        r = _certified_radius(self.D, F, eps_i)
        return _PairSolution(lam, F, r, delta_from_r(r), status, name)

    def _try_zero_F(self, alpha, eps_i) -> _PairSolution | None:
        prob = self._zero_problem()
        for name in self.solvers:
            prob.set_pair(self.D, alpha, eps_i, self.half, 0.0)
            status = _run_solver(prob.problem, name)
            if status in _FEASIBLE:
                cand = prob.candidate()
                if self._verified(cand, alpha, eps_i):
                    return _PairSolution(cand[0], cand[1], 0.0, 0.0, f"{status} (F = 0)", name)
                return None
            if status in _INFEASIBLE:
                return None
        return None

    def feasible(self, eps_i: float, eps_j: float) -> bool:
        """Whether a certified point of the contraction LMI exists (solver errors count as no)."""
        try:
            return self.solve(eps_i, eps_j) is not None
        except SolverError:
            return False


# --------------------------------------------------------------------------------------------
# Input checking
# --------------------------------------------------------------------------------------------
def _check_system(system) -> LinearStochasticSystem:
    if not isinstance(system, LinearStochasticSystem):
        raise InvalidValueError(
            f"system must be a LinearStochasticSystem, got {type(system).__name__}"
        )
    return system


def _check_deviation(system, deviation) -> np.ndarray:
    dev = as_vector("deviation", deviation, system.n)
    if np.any(dev < 0):
        i = int(np.flatnonzero(dev < 0)[0])
        raise InvalidValueError(
            f"deviation is a per-axis half width and must be >= 0, got deviation[{i}] = {dev[i]}"
        )
    return dev


def _check_eps(eps) -> tuple[np.ndarray, bool]:
    a = np.asarray(eps, dtype=float)
    if a.ndim > 1:
        raise ShapeError(f"eps must be a scalar or a 1-D vector of precisions, got shape {a.shape}")
    scalar = a.ndim == 0
    vec = as_vector("eps", a.reshape(-1))
    if vec.size == 0:
        raise ShapeError("eps must hold at least one precision, got shape (0,)")
    bad = np.flatnonzero(vec <= 0)
    if bad.size:
        raise InvalidValueError(f"eps must be > 0, got eps[{int(bad[0])}] = {vec[bad[0]]}")
    return vec, scalar


def _check_K(system, K) -> np.ndarray | None:
    if K is None:
        return None
    return as_matrix("K", K, (system.m, system.n))


def _check_D(system, D) -> np.ndarray:
    """Check a given D: shape (n, n), symmetric, positive definite and ``C^T C <= D``."""
    D = as_positive_definite("D", D, system.n)
    gap = float(np.linalg.eigvalsh(D - system.C.T @ system.C)[0])
    if gap < 0:
        raise InvalidValueError(
            f"D must satisfy C^T C <= D (eq:LMI_D) so that ||y - yh|| <= eps; the smallest "
            f"eigenvalue of D - C^T C is {gap:.6g}"
        )
    return D


def _default_D(system) -> np.ndarray | None:
    """``C^T C`` when it is positive definite (the paper's D = I for C = I), else None."""
    CtC = system.C.T @ system.C
    CtC = 0.5 * (CtC + CtC.T)
    if float(np.linalg.eigvalsh(CtC)[0]) > 1e-9 * max(1.0, float(np.linalg.norm(CtC, 2))):
        return CtC
    return None


def _input_share(system, K, D, precisions, input_share) -> tuple[float, Box, np.ndarray]:
    """Check that the feedback ``K e`` fits in the reserved share of the input box.

    Returns the share, the box left to the abstraction's inputs and the needed share per axis.
    """
    half = 0.5 * system.inputs.width
    if K is None:
        needed = np.zeros(system.m)
    else:
        reach = feedback_input_bound(K, D, float(np.max(precisions)))
        with np.errstate(divide="ignore", invalid="ignore"):
            needed = np.where(half > 0, reach / np.where(half > 0, half, 1.0),
                              np.where(reach > 0, np.inf, 0.0))
    if input_share is None:
        share = float(np.max(needed)) if needed.size else 0.0
        if share > 0:
            share = min(1.0, share * (1 + 1e-12))
    else:
        share = float(input_share)
        if not 0.0 <= share <= 1.0:
            raise InvalidValueError(f"input_share must lie in [0, 1], got {input_share}")
    worst = int(np.argmax(needed)) if needed.size else 0
    if needed.size and needed[worst] > share:
        raise InvalidValueError(
            f"the feedback K (x - xh) needs {needed[worst]:.6g} of the half width of input axis "
            f"{worst} for ||x - xh||_D <= {float(np.max(precisions)):g}, but input_share is "
            f"{share:g}"
        )
    if share >= 1.0 and K is not None and np.any(needed > 0):
        raise InvalidValueError(
            f"the feedback K (x - xh) needs the whole input box (share {np.max(needed):.6g} >= 1)"
        )
    center = system.inputs.center
    abstract = Box(center - (1 - share) * half, center + (1 - share) * half, name="abstract inputs")
    return share, abstract, needed


# --------------------------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------------------------
def _ro(a) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class SimilarityResult:
    """Certified (eps, delta) of a grid abstraction (Lemma A.1), one entry per switch i -> j.

    Attributes
    ----------
    precisions : numpy.ndarray, shape (NR,)
        The precisions ``eps_i`` of the layers.
    delta_matrix : numpy.ndarray, shape (NR, NR)
        ``delta_ij`` for the switch from layer i to layer j (rounded up; 1 for a switch marked
        infeasible with ``infeasible_switch="one"``).
    alpha : numpy.ndarray, shape (NR, NR)
        ``eps_j / eps_i``.
    D : numpy.ndarray, shape (n, n)
        Weighting matrix of the relations, ``C^T C <= D`` holds.
    F : numpy.ndarray, shape (NR, NR, nw, n)
        Noise-shift gains ``gamma = F_ij (x - xh)`` (used by the coupling kernel).
    r : numpy.ndarray, shape (NR, NR)
        Certified shift radii (``inf`` for an infeasible switch).
    lam : numpy.ndarray, shape (NR, NR)
        S-procedure multipliers ``lambda_ij`` (NaN for an infeasible switch).
    status, solver : tuple of tuple of str
        Solver status and solver name per switch.
    deviation : numpy.ndarray, shape (n,)
        Per-axis bound of the abstraction's deviation set.
    K : numpy.ndarray or None, shape (m, n)
        Interface gain of ``u = uh + K (x - xh)``; None for ``u = uh``.
    input_share : float
        Fraction of the input box's half width reserved for ``K (x - xh)``.
    abstract_inputs : Box
        The part of the input box left to the abstract inputs ``uh``.
    D_source : str
        ``"given"``, ``"C^T C"`` or ``"optimised"``.
    scalar : bool
        Whether a single scalar precision was asked for.
    """

    precisions: np.ndarray
    delta_matrix: np.ndarray
    alpha: np.ndarray
    D: np.ndarray
    F: np.ndarray
    r: np.ndarray
    lam: np.ndarray
    status: tuple
    solver: tuple
    deviation: np.ndarray
    K: np.ndarray | None
    input_share: float
    abstract_inputs: Box
    D_source: str
    scalar: bool

    def __post_init__(self):
        for name in ("precisions", "delta_matrix", "alpha", "D", "F", "r", "lam", "deviation"):
            object.__setattr__(self, name, _ro(getattr(self, name)))
        if self.K is not None:
            object.__setattr__(self, "K", _ro(self.K))

    @property
    def n_layers(self) -> int:
        return int(self.precisions.shape[0])

    @property
    def eps(self):
        """The precision(s): a float for a scalar request, else the array of precisions."""
        return float(self.precisions[0]) if self.scalar else self.precisions

    @property
    def delta(self):
        """delta: a float for a scalar precision, else the ``(NR, NR)`` matrix ``delta_ij``."""
        return float(self.delta_matrix[0, 0]) if self.scalar else self.delta_matrix

    def summary(self) -> str:
        """A few lines explaining the result."""
        interface = "u = uh" if self.K is None else (
            f"u = uh + K (x - xh), {self.input_share:.3g} of the input half width reserved"
        )
        lines = [
            f"similarity quantification (Lemma A.1), {self.n_layers} layer(s), "
            f"interface {interface}",
            f"  deviation box: +-{np.array2string(self.deviation, precision=5)}",
            f"  D ({self.D_source}) = {np.array2string(self.D, precision=5).replace(chr(10), ' ')}",
            "  relations: ||x - xh||_D <= eps_i, eps = "
            + np.array2string(self.precisions, precision=5),
        ]
        for i in range(self.n_layers):
            for j in range(self.n_layers):
                lines.append(
                    f"  switch {i}->{j} (eps {self.precisions[i]:g} -> {self.precisions[j]:g}, "
                    f"alpha {self.alpha[i, j]:.4g}): delta = {self.delta_matrix[i, j]:.6g}, "
                    f"r = {self.r[i, j]:.6g}, lambda = {self.lam[i, j]:.4g} "
                    f"[{self.solver[i][j] or '-'}: {self.status[i][j]}]"
                )
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()

    def __repr__(self) -> str:
        return (
            f"SimilarityResult(eps={self.eps!r}, delta={np.round(self.delta, 6).tolist()!r}, "
            f"D_source={self.D_source!r})"
        )


# --------------------------------------------------------------------------------------------
# Infeasibility: the smallest feasible precision
# --------------------------------------------------------------------------------------------
def _largest_deviation_norm(D: np.ndarray, deviation: np.ndarray) -> float:
    """``max_l ||beta_l||_D``: no precision below it is feasible (x = 0 in the contraction LMI)."""
    verts = deviation_vertices(deviation)
    return float(np.sqrt(np.max(np.einsum("ki,ij,kj->k", verts, D, verts))))


def _bisect_smallest(feasible: Callable[[float], bool], lower: float, start: float,
                     *, rtol: float = 1e-5) -> float:
    """Smallest x >= lower with ``feasible(x)`` (assumed monotone); returns a feasible x or inf."""
    hi = max(start, 2 * lower, 1e-12)
    for _ in range(60):
        if feasible(hi):
            break
        lower, hi = hi, 2 * hi
    else:
        return math.inf
    lo = lower
    for _ in range(200):
        if hi - lo <= rtol * hi:
            break
        mid = 0.5 * (lo + hi)
        if feasible(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _single_layer_smallest(pair: _PairSolver, D, deviation, start: float) -> float:
    lower = _largest_deviation_norm(D, deviation)
    return _bisect_smallest(lambda e: pair.feasible(e, e), lower, max(start, lower))


def _raise_infeasible(pair: _PairSolver, D, deviation, eps_i: float, eps_j: float, scalar: bool):
    if eps_i == eps_j:
        smallest = _single_layer_smallest(pair, D, deviation, eps_i)
        what = "the precision" if scalar else f"the layer precision"
        msg = (
            f"{what} eps = {eps_i:g} is infeasible: the deviation set (+-"
            f"{np.array2string(np.asarray(deviation), precision=5)}) is too large for it, no "
            f"delta < 1 keeps ||x - xh||_D <= eps (the contraction LMI of Lemma A.1 has no "
            f"solution); the smallest feasible precision is {smallest:.6g}"
        )
    else:
        lower = _largest_deviation_norm(D, deviation)
        smallest = _bisect_smallest(lambda e: pair.feasible(eps_i, e), lower, max(eps_j, lower))
        msg = (
            f"the switch from precision {eps_i:g} to precision eps = {eps_j:g} is infeasible (the "
            f"contraction LMI of Lemma A.1 has no solution); the smallest precision reachable "
            f"from {eps_i:g} in one step is {smallest:.6g}"
        )
    if math.isinf(smallest):
        msg += " (none: the error dynamics cannot be made contractive)"
    raise InfeasiblePrecisionError(msg, eps=eps_j, smallest_feasible=smallest)


# --------------------------------------------------------------------------------------------
# Solving all pairs for a fixed D
# --------------------------------------------------------------------------------------------
@dataclass
class _Table:
    delta: np.ndarray
    F: np.ndarray
    r: np.ndarray
    lam: np.ndarray
    status: list
    solver: list


def _solve_pairs(pair: _PairSolver, precisions, deviation, D, *, scalar, infeasible_switch,
                 nw, n) -> _Table:
    NR = precisions.shape[0]
    table = _Table(
        delta=np.ones((NR, NR)), F=np.zeros((NR, NR, nw, n)), r=np.full((NR, NR), np.inf),
        lam=np.full((NR, NR), np.nan), status=[[""] * NR for _ in range(NR)],
        solver=[[""] * NR for _ in range(NR)],
    )
    order = [(i, i) for i in range(NR)] + [(i, j) for i in range(NR) for j in range(NR) if i != j]
    for i, j in order:
        sol = pair.solve(float(precisions[i]), float(precisions[j]))
        if sol is None:
            if i == j or infeasible_switch == "raise":
                _raise_infeasible(pair, D, deviation, float(precisions[i]), float(precisions[j]),
                                  scalar)
            table.status[i][j] = "infeasible (delta = 1: switch never useful)"
            continue
        table.delta[i, j], table.r[i, j], table.lam[i, j] = sol.delta, sol.r, sol.lam
        table.F[i, j] = sol.F
        table.status[i][j], table.solver[i][j] = sol.status, sol.solver
    return table


# --------------------------------------------------------------------------------------------
# Optimising D (change of variables P = D^-1, G = F P)
# --------------------------------------------------------------------------------------------
class _JointWeightingProblem:
    """SDP in ``(P, G_ij, rho_ij)`` for fixed lambdas: one P for every switch (all pairs)."""

    def __init__(self, system, Abar, precisions, half_vertices, margin):
        import cvxpy as cp

        n, nw = system.n, system.nw
        NR = precisions.shape[0]
        self.pairs = [(i, j) for i in range(NR) for j in range(NR)]
        self.P = cp.Variable((n, n), symmetric=True, name="P")
        self.G = {p: cp.Variable((nw, n), name=f"G{p}") for p in self.pairs}
        self.rho = {p: cp.Variable(nonneg=True, name=f"rho{p}") for p in self.pairs}
        self.lam = {p: cp.Parameter(nonneg=True, name=f"lam{p}") for p in self.pairs}
        Bw, C = system.Bw, system.C
        cons = [self.P >> margin * np.eye(n),
                np.eye(C.shape[0]) - C @ self.P @ C.T >> 0]
        objective = 0
        for (i, j) in self.pairs:
            eps_i = float(precisions[i])
            a2 = (float(precisions[j]) / eps_i) ** 2
            MP = Abar @ self.P + Bw @ self.G[(i, j)]
            lam = self.lam[(i, j)]
            for beta in half_vertices:
                b = (beta / eps_i).reshape(-1, 1)
                L = cp.bmat(
                    [
                        [lam * self.P, np.zeros((n, 1)), MP.T],
                        [np.zeros((1, n)), cp.reshape(a2 - lam, (1, 1), order="C"), b.T],
                        [MP, b, self.P],
                    ]
                )
                cons.append(0.5 * (L + L.T) >> margin * np.eye(2 * n + 1))
            G = self.G[(i, j)]
            Lin = cp.bmat([[self.P, G.T], [G, self.rho[(i, j)] * np.eye(nw)]])
            cons.append(0.5 * (Lin + Lin.T) >> 0)
            weight = 1.0 if i == j else SWITCH_WEIGHT
            objective = objective + weight * eps_i**2 * self.rho[(i, j)]
        self.alpha2 = {(i, j): (float(precisions[j]) / float(precisions[i])) ** 2
                       for (i, j) in self.pairs}
        self.problem = cp.Problem(cp.Minimize(objective), cons)

    def solve(self, lams: dict, solvers) -> tuple[np.ndarray, float] | None:
        for p in self.pairs:
            self.lam[p].value = float(min(max(lams[p], 0.0), self.alpha2[p]))
        for name in solvers:
            status = _run_solver(self.problem, name)
            if status in _FEASIBLE and self.P.value is not None:
                P = 0.5 * (self.P.value + self.P.value.T)
                if np.linalg.eigvalsh(P)[0] > 0:
                    return P, float(self.problem.value)
            if status in _INFEASIBLE:
                return None
        return None


def _weighting_from_P(system, P: np.ndarray) -> np.ndarray:
    """``D = P^-1``, symmetrised and lifted (if rounding requires) so that ``C^T C <= D``."""
    D = np.linalg.inv(P)
    D = 0.5 * (D + D.T)
    CtC = system.C.T @ system.C
    gap = float(np.linalg.eigvalsh(D - CtC)[0])
    if gap < 0:
        D = D + (-gap + 1e-12 * max(1.0, float(np.linalg.norm(D, 2)))) * np.eye(system.n)
    return D


#: Weight of the switches i != j relative to the stays i -> i in the D objective.
SWITCH_WEIGHT = 1e-2


def _pair_weights(NR: int) -> np.ndarray:
    """1 on the diagonal (staying in a layer, paid at every step), SWITCH_WEIGHT elsewhere."""
    return np.where(np.eye(NR, dtype=bool), 1.0, SWITCH_WEIGHT)


def _weighted_r2(table: _Table) -> float:
    r = np.where(np.isfinite(table.r), table.r, 1e6)
    return float(np.sum(_pair_weights(r.shape[0]) * r**2))


def _weighted_delta(table: _Table) -> float:
    return float(np.sum(_pair_weights(table.delta.shape[0]) * table.delta))


def optimize_weighting(system, deviation, eps, *, K=None, D0=None, lam_grid: Sequence[float] = (
        0.05, 0.15, 0.25, 0.35, 0.45, 0.55, 0.65, 0.75, 0.85, 0.95), rounds: int = 3,
        solver=None, margin: float = DEFAULT_MARGIN) -> np.ndarray:
    """Optimise the weighting matrix D (eq:LMI_D) for the switches between the precisions ``eps``.

    Variables ``P = D^{-1}`` and ``G_ij = F_ij P`` make the LMIs linear for fixed lambdas (see the
    module notes); ``C^T C <= D`` is imposed as ``C P C^T <= I``.  The lambdas are first taken as
    ``t alpha_ij^2`` for each ``t`` in ``lam_grid`` (best t kept), then improved by ``rounds``
    alternations of fixed-D and fixed-lambda solves; the objective is ``sum_ij w_ij r_ij^2``
    (``w_ii = 1``, ``w_ij = SWITCH_WEIGHT`` for i != j).

    Parameters
    ----------
    system : LinearStochasticSystem
    deviation : array_like, shape (n,)
    eps : float or array_like, shape (NR,)
    K : array_like, shape (m, n), optional
    D0 : array_like, shape (n, n), optional
        Starting point of the alternation (besides the lambda grid).
    lam_grid : sequence of float in (0, 1)
    rounds : int
    solver : str or sequence of str, optional
    margin : float

    Returns
    -------
    numpy.ndarray, shape (n, n)
        D with ``C^T C <= D`` (verified with eigenvalues).  The LMIs are *not* certified here:
        :func:`quantify` re-solves and certifies them at this D.

    Raises
    ------
    SolverError
        When no lambda of the grid gives a feasible weighting problem.
    """
    system = _check_system(system)
    deviation = _check_deviation(system, deviation)
    precisions, _ = _check_eps(eps)
    K = _check_K(system, K)
    Abar = system.A if K is None else system.A + system.B @ K
    solvers = _solver_order(solver)
    half = _half_vertices(deviation)
    joint = _JointWeightingProblem(system, Abar, precisions, half, margin)
    starts = []
    grid_P, grid_val = None, math.inf
    for t in lam_grid:
        out = joint.solve({p: t * joint.alpha2[p] for p in joint.pairs}, solvers)
        if out is not None and out[1] < grid_val:
            grid_P, grid_val = out
    if grid_P is not None:
        starts.append(_weighting_from_P(system, grid_P))
    if D0 is not None:
        starts.append(np.asarray(D0, dtype=float))
    best_D, best_val = None, math.inf
    for start in starts:
        D, val = _alternate(system, Abar, deviation, precisions, joint, start, rounds, solvers,
                            margin)
        if val < best_val:
            best_D, best_val = D, val
    if best_D is None:
        raise SolverError(
            "optimising D failed: the weighting problem is infeasible or unsolved for every "
            f"lambda fraction in {tuple(lam_grid)}, and no starting D certifies"
        )
    return best_D


def _alternate(system, Abar, deviation, precisions, joint, D, rounds, solvers, margin):
    """Alternate certified fixed-D solves (lambda free) and fixed-lambda solves (P free).

    Returns the best D met and its certified ``sum_ij w_ij r_ij^2`` (inf when none certifies).
    """
    best_D, best_val = None, math.inf
    for _ in range(rounds):
        pair = _PairSolver(Abar, system.Bw, D, deviation, solvers, margin)
        try:
            table = _solve_pairs(pair, precisions, deviation, D, scalar=False,
                                 infeasible_switch="raise", nw=system.nw, n=system.n)
        except (InfeasiblePrecisionError, SolverError):
            break
        val = _weighted_r2(table)
        if val >= best_val * (1 - 1e-6):
            break
        best_D, best_val = D, val
        out = joint.solve({p: float(table.lam[p]) for p in joint.pairs}, solvers)
        if out is None:
            break
        D = _weighting_from_P(system, out[0])
    return best_D, best_val


# --------------------------------------------------------------------------------------------
# Public entry points
# --------------------------------------------------------------------------------------------
def quantify(system, deviation, eps, *, D=None, K=None, input_share: float | None = None,
             optimize_D: bool = False, solver: str | Sequence[str] | None = None,
             infeasible_switch: str = "raise", margin: float = DEFAULT_MARGIN) -> SimilarityResult:
    """Certified deviation bounds (eps, delta) of a grid abstraction by Lemma A.1.

    Parameters
    ----------
    system : LinearStochasticSystem
    deviation : array_like, shape (n,)
        Per-axis bound of the abstraction's deviation set: ``beta`` in
        ``[-deviation, deviation]`` (``GridAbstraction.deviation``).
    eps : float or array_like, shape (NR,)
        One precision (then ``result.delta`` is a float) or the precisions of the layers (then
        ``result.delta[i, j]`` is the delta of the switch from layer i to layer j).
    D : array_like, shape (n, n), optional
        Weighting matrix; must be symmetric positive definite with ``C^T C <= D``.  Default:
        ``C^T C`` when positive definite (``I`` for ``C = I``, the paper's choice), else optimised.
    K : array_like, shape (m, n), optional
        Interface gain of ``u = uh + K (x - xh)``; default ``u = uh``.  ``K = 0`` gives the same
        result as no K.
    input_share : float in [0, 1], optional
        Fraction of the input box's half width reserved for the feedback ``K (x - xh)``: the
        abstraction must use inputs in ``result.abstract_inputs`` (the box shrunk around its
        centre by ``1 - input_share``), and ``|(K e)_k| <= input_share * width_k / 2`` must hold
        for every ``e`` with ``||e||_D <= max(eps)`` (checked exactly by the support function of
        the ellipsoid).  Default: the smallest share that fits (0 without K).
    optimize_D : bool
        Optimise D (see :func:`optimize_weighting`); a given D is then the starting point.
        The optimised D is kept only when its weighted delta ``sum_ij w_ij delta_ij``
        (``w_ii = 1``, ``w_ij = 1e-2``) is smaller than that of the default/given D.
    solver : str or sequence of str, optional
        cvxpy solver name(s) to try in turn; default MOSEK (when installed), CLARABEL, SCS.
    infeasible_switch : {"raise", "one"}
        What to do with an infeasible switch i -> j (i != j): raise, or set its delta to 1
        (sound: such a switch is never useful).  An infeasible precision (i = i) always raises.
    margin : float
        Margin of the contraction LMI in the solver (relative to ``max(1, ||D||)``).

    Returns
    -------
    SimilarityResult

    Raises
    ------
    ShapeError
        deviation, eps, D or K of the wrong shape (the message names it).
    InvalidValueError
        D not symmetric positive definite, ``C^T C <= D`` violated, the feedback does not fit
        in the input share, negative deviation or non-positive eps.
    InfeasiblePrecisionError
        A precision no delta < 1 achieves; ``smallest_feasible`` holds the smallest feasible one.
    SolverError
        No solver returned a certified point nor an infeasibility certificate (statuses listed).
    """
    system = _check_system(system)
    deviation = _check_deviation(system, deviation)
    precisions, scalar = _check_eps(eps)
    K = _check_K(system, K)
    if infeasible_switch not in ("raise", "one"):
        raise InvalidValueError(
            f"infeasible_switch must be 'raise' or 'one', got {infeasible_switch!r}"
        )
    Abar = system.A if K is None else system.A + system.B @ K
    solvers = _solver_order(solver)

    candidates = []
    if D is not None:
        candidates.append((_check_D(system, D), "given"))
    elif (D_default := _default_D(system)) is not None:
        candidates.append((D_default, "C^T C"))
    if optimize_D or not candidates:
        D0 = candidates[0][0] if candidates else None
        D_opt = optimize_weighting(system, deviation, precisions, K=K, D0=D0, solver=solvers,
                                   margin=margin)
        candidates.append((_check_D(system, D_opt), "optimised"))

    best = None
    for D_c, source in candidates:
        pair = _PairSolver(Abar, system.Bw, D_c, deviation, solvers, margin)
        try:
            table = _solve_pairs(pair, precisions, deviation, D_c, scalar=scalar,
                                 infeasible_switch=infeasible_switch, nw=system.nw, n=system.n)
        except (InfeasiblePrecisionError, SolverError):
            if source != "optimised" and len(candidates) > 1:
                continue
            if best is not None:
                break
            raise
        if best is None or _weighted_delta(table) < _weighted_delta(best[0]):
            best = (table, D_c, source)
    table, D_final, source = best
    share, abstract, _ = _input_share(system, K, D_final, precisions, input_share)
    alpha = precisions[None, :] / precisions[:, None]
    return SimilarityResult(
        precisions=precisions, delta_matrix=table.delta, alpha=alpha, D=D_final, F=table.F,
        r=table.r, lam=table.lam, status=tuple(tuple(s) for s in table.status),
        solver=tuple(tuple(s) for s in table.solver), deviation=deviation, K=K,
        input_share=share, abstract_inputs=abstract, D_source=source, scalar=scalar,
    )


def _single_layer_problem(system, deviation, *, D, K, solver, margin):
    """Checked inputs and the pair solver of a single layer (shared by the inverse questions)."""
    system = _check_system(system)
    deviation = _check_deviation(system, deviation)
    K = _check_K(system, K)
    D = _check_D(system, D) if D is not None else _default_D(system)
    if D is None:
        raise InvalidValueError("C^T C is singular: give D explicitly")
    Abar = system.A if K is None else system.A + system.B @ K
    return _PairSolver(Abar, system.Bw, D, deviation, _solver_order(solver), margin), D, deviation


def smallest_feasible_precision(system, deviation, *, D=None, K=None, solver=None,
                                margin: float = DEFAULT_MARGIN) -> float:
    """Smallest single-layer precision for which some delta < 1 exists (bisection, rtol 1e-5).

    Bracketed below by ``max_l ||beta_l||_D`` (necessary).  The returned precision is feasible
    (certified); ``inf`` when none is.
    """
    pair, D, deviation = _single_layer_problem(system, deviation, D=D, K=K, solver=solver, margin=margin)
    return _single_layer_smallest(pair, D, deviation, _largest_deviation_norm(D, deviation))


def precision_for_delta(system, deviation, delta: float, *, D=None, K=None, solver=None,
                        rtol: float = 1e-4, margin: float = DEFAULT_MARGIN) -> float:
    """Smallest single-layer precision eps whose certified delta is ``<= delta`` (bisection).

    Parameters
    ----------
    system : LinearStochasticSystem
    deviation : array_like, shape (n,)
    delta : float in [0, 1)
        Target delta of the self-switch (single layer).
    D, K, solver, margin
        As in :func:`quantify` (D default ``C^T C``; the input share of K is not checked here).
    rtol : float
        Relative width of the final bisection bracket: the returned eps is at most about
        ``(1 + rtol)`` times the smallest eps meeting the target.

    Returns
    -------
    float
        An eps with ``quantify(system, deviation, eps, D=D, K=K).delta <= delta`` (the upper
        end of the bracket, rounded in the safe direction).  The bisection assumes delta
        decreases with eps (true when ``A + B K`` is a contraction in the D-norm); the returned
        eps always meets the target, it may not be the smallest one otherwise.

    Raises
    ------
    InvalidValueError
        When delta is outside [0, 1) or no eps (up to ``2**60`` times the start) meets it.
    """
    if not 0 <= float(delta) < 1:
        raise InvalidValueError(f"delta must lie in [0, 1), got {delta}")
    pair, D, deviation = _single_layer_problem(system, deviation, D=D, K=K, solver=solver, margin=margin)
    lower = _largest_deviation_norm(D, deviation)

    def meets(e: float) -> bool:
        try:
            sol = pair.solve(e, e)
        except SolverError:
            return False
        return sol is not None and sol.delta <= delta

    found = _bisect_smallest(meets, lower, max(lower, 1e-6), rtol=rtol)
    if math.isinf(found):
        raise InvalidValueError(f"no precision achieves delta <= {delta} (searched up to 2**60)")
    return found

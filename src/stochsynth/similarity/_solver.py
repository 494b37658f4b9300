"""cvxpy plumbing of Lemma A.1: solver order, captured solver messages, the fixed-D SDP of
eq:LMI_delta in whitened coordinates and the certified solve of one switch ``eps_i -> eps_j``.

The solver's answer is only a candidate: :mod:`._verify` certifies it.  Derivation of the
coordinates and the normalisation: ``docs/theory/similarity.md``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import InvalidValueError, SolverError
from ._formulas import delta_from_r, deviation_vertices, half_vertices
from ._verify import ContractionData, certified_radius, contraction_holds

__all__ = [
    "Coordinates",
    "FixedDProblem",
    "PairSolution",
    "PairSolver",
    "SolveOutcome",
    "run_solver",
    "solver_order",
]

#: Below this optimal ``r / eps_i`` the choice ``F = 0`` (delta exactly 0) is tried.
ZERO_F_THRESHOLD = 1e-3
FEASIBLE = frozenset({"optimal", "optimal_inaccurate"})
INFEASIBLE = frozenset({"infeasible", "infeasible_inaccurate"})
#: Options per solver.  SCS is a first-order fallback: its points are only kept after the
#: independent verification, so a moderate accuracy and iteration cap suffice.
SOLVER_OPTIONS = {"SCS": {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iters": 10_000}}


@dataclass(frozen=True)
class SolveOutcome:
    """What one solver call returned: the status and the messages it emitted (captured)."""

    solver: str
    status: str
    messages: tuple[str, ...] = ()

    @property
    def candidate(self) -> bool:
        """A point was returned (``optimal`` or ``optimal_inaccurate``): verify it."""
        return self.status in FEASIBLE

    @property
    def infeasible(self) -> bool:
        return self.status in INFEASIBLE

    def __str__(self) -> str:
        return f"{self.solver}: {self.status}"


def solver_order(solver: str | Sequence[str] | None) -> tuple[str, ...]:
    """The solvers to try in turn: MOSEK when installed, then Clarabel, then SCS.

    Parameters
    ----------
    solver : str or sequence of str or None
        cvxpy solver name(s); None for the default order.
    """
    import cvxpy as cp

    installed = set(cp.installed_solvers())
    if solver is not None:
        names = (solver,) if isinstance(solver, str) else tuple(solver)
        names = tuple(str(s).upper() for s in names)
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


def run_solver(problem, name: str) -> SolveOutcome:
    """Solve ``problem`` with solver ``name``; warnings are captured, never printed.

    Parameters
    ----------
    problem : cvxpy.Problem
    name : str

    Returns
    -------
    SolveOutcome
        Status ``'error (...)'`` when the solver raised.
    """
    import cvxpy as cp

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            problem.solve(solver=name, **SOLVER_OPTIONS.get(name, {}))
            status = str(problem.status)
        except (cp.SolverError, ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
            status = f"error ({type(exc).__name__}: {exc})"
    messages = tuple(dict.fromkeys(str(w.message).split(". ")[0] for w in caught))
    return SolveOutcome(name, status, messages)


class Coordinates:
    """A change of state coordinates ``e = T z`` (the LMIs are invariant under it).

    Parameters
    ----------
    T, T_inv : numpy.ndarray, shape (n, n)
        The matrix and its inverse.
    """

    def __init__(self, T: np.ndarray, T_inv: np.ndarray):
        self.T, self.T_inv = np.asarray(T, dtype=float), np.asarray(T_inv, dtype=float)

    @classmethod
    def whitening(cls, D: np.ndarray) -> Coordinates:
        """``z = L^T e`` with ``D = L L^T``: ``||e||_D = ||z||_2``, D becomes I."""
        L = np.linalg.cholesky(D)
        return cls(np.linalg.inv(L.T), L.T)

    @classmethod
    def scaling(cls, s: np.ndarray) -> Coordinates:
        """``e = diag(s) z``."""
        s = np.asarray(s, dtype=float)
        return cls(np.diag(s), np.diag(1.0 / s))

    def state(self, M):
        """``T^-1 M T`` (a state map)."""
        return self.T_inv @ np.asarray(M, dtype=float) @ self.T

    def left(self, B):
        """``T^-1 B`` (an input or noise matrix)."""
        return self.T_inv @ np.asarray(B, dtype=float)

    def right(self, C):
        """``C T`` (an output or gain matrix)."""
        return np.asarray(C, dtype=float) @ self.T

    def points(self, X):
        """Rows ``T^-1 x`` of the points ``X`` (rows)."""
        return np.asarray(X, dtype=float) @ self.T_inv.T

    def gain_back(self, Gz):
        """``G = G_z T^-1`` (a gain acting on z back to one acting on e)."""
        return np.asarray(Gz, dtype=float) @ self.T_inv


def _contraction_lmi(cp, lam, a2, b, M, shift, n):
    """``[[lam I, 0, M^T], [0, a2 - lam, b^T], [M, b, I]] - shift I >> 0`` (whitened)."""
    L = cp.bmat(
        [
            [lam * np.eye(n), np.zeros((n, 1)), M.T],
            [np.zeros((1, n)), cp.reshape(a2 - lam, (1, 1), order="C"),
             cp.reshape(b, (1, n), order="C")],
            [M, cp.reshape(b, (n, 1), order="C"), np.eye(n)],
        ]
    )
    return 0.5 * (L + L.T) - shift * np.eye(2 * n + 1) >> 0


class FixedDProblem:
    """Parametrised SDP of eq:LMI_delta for a fixed D, in whitened coordinates (D = I).

    Variables per pair p: ``lambda_p >= 0``, ``F_p`` and ``rho_p >= ||F_p||_2^2``; the
    objective is ``sum_p w_p rho_p``.  Parameters per pair: ``alpha_p^2``, the whitened,
    eps-normalised vertices ``b_pl`` and the weight ``w_p``; one margin ``tau``.

    Parameters
    ----------
    Az, Bwz : numpy.ndarray
        Closed-loop and noise matrix in whitened coordinates.
    n_vertices : int
        Vertices per pair (one of each pair ``+-beta``).
    n_pairs : int
    Bz : numpy.ndarray, optional
        Input matrix: when given, a gain ``K_z`` (shared by all pairs) is a variable too.
    gain_bound : numpy.ndarray, optional
        With ``Bz``: ``||(K_z)_k||_2 <= gain_bound_k`` per input (the input budget).
    zero_F : bool
        Fix ``F = 0`` and maximise the margin ``t <= 1`` of the contraction LMI instead.
    """

    def __init__(self, Az, Bwz, n_vertices: int, *, n_pairs: int = 1, Bz=None,
                 gain_bound=None, zero_F: bool = False):
        import cvxpy as cp

        n, nw = Az.shape[0], Bwz.shape[1]
        self.n, self.nw, self.zero_F, self.n_pairs = n, nw, zero_F, n_pairs
        self.tau = cp.Parameter(nonneg=True, name="tau")
        self.a2 = [cp.Parameter(nonneg=True, name=f"alpha2_{p}") for p in range(n_pairs)]
        self.w = [cp.Parameter(nonneg=True, name=f"w_{p}") for p in range(n_pairs)]
        self.b = [[cp.Parameter(n, name=f"b_{p}_{l}") for l in range(n_vertices)]
                  for p in range(n_pairs)]
        self.lam = [cp.Variable(nonneg=True, name=f"lambda_{p}") for p in range(n_pairs)]
        self.K = None
        cons = []
        base = Az
        if Bz is not None:
            self.K = cp.Variable((Bz.shape[1], n), name="K")
            base = Az + Bz @ self.K
            if gain_bound is not None:
                cons += [cp.norm(self.K[k, :], 2) <= float(gain_bound[k])
                         for k in range(Bz.shape[1])]
        if zero_F:
            self.F = self.rho = None
            self.t = cp.Variable(name="margin")
            cons.append(self.t <= 1.0)
            for p in range(n_pairs):
                cons += [_contraction_lmi(cp, self.lam[p], self.a2[p], b, cp.Constant(base)
                                          if Bz is None else base, self.t, n)
                         for b in self.b[p]]
            objective = cp.Maximize(self.t)
        else:
            self.F = [cp.Variable((nw, n), name=f"F_{p}") for p in range(n_pairs)]
            self.rho = [cp.Variable(nonneg=True, name=f"rho_{p}") for p in range(n_pairs)]
            total = 0
            for p in range(n_pairs):
                M = base + Bwz @ self.F[p]
                cons += [_contraction_lmi(cp, self.lam[p], self.a2[p], b, M, self.tau, n)
                         for b in self.b[p]]
                Lin = cp.bmat([[np.eye(n), self.F[p].T], [self.F[p], self.rho[p] * np.eye(nw)]])
                cons.append(0.5 * (Lin + Lin.T) >> 0)
                total = total + self.w[p] * self.rho[p]
            objective = cp.Minimize(total)
        self.problem = cp.Problem(objective, cons)

    def set_pair(self, p: int, alpha: float, b_vertices: np.ndarray, *, weight: float = 1.0):
        """Parameters of pair p: ``alpha``, whitened eps-normalised vertices, weight."""
        self.a2[p].value = float(alpha) ** 2
        self.w[p].value = float(weight)
        for param, b in zip(self.b[p], b_vertices):
            param.value = np.asarray(b, dtype=float)

    def candidate(self, p: int = 0) -> tuple[float, np.ndarray] | None:
        """``(lambda_p, F_p)`` in whitened coordinates, or None when the solver gave none."""
        lam = self.lam[p].value
        if lam is None:
            return None
        if self.F is None:  # zero_F
            return max(float(lam), 0.0), np.zeros((self.nw, self.n))
        F = self.F[p].value
        if F is None:
            return None
        return max(float(lam), 0.0), np.array(F, dtype=float)

    def optimal_rho(self, p: int = 0) -> float:
        if self.rho is None or self.rho[p].value is None:  # zero_F, or unsolved
            return math.inf
        return float(self.rho[p].value)  # pyright: ignore[reportArgumentType]  # cvxpy's value is untyped


@dataclass
class PairSolution:
    """A certified point of Lemma A.1 for one switch (original coordinates)."""

    lam: float
    F: np.ndarray
    r: float
    delta: float
    status: str
    solver: str
    notes: tuple[str, ...] = field(default=())


class PairSolver:
    """Solves and certifies switches ``eps_i -> eps_j`` for fixed D and closed loop ``Abar``.

    Parameters
    ----------
    Abar : numpy.ndarray, shape (n, n)
        ``A + B K`` as computed.
    Bw : numpy.ndarray, shape (n, nw)
    D : numpy.ndarray, shape (n, n)
    deviation : numpy.ndarray, shape (n,)
    solvers : tuple of str
    margin : float
        First margin ``tau`` of the contraction LMI (then ``10 tau``, ``100 tau``).
    abar_error : float
        Round-off bound of ``Abar`` (passed to the verification).
    """

    def __init__(self, Abar, Bw, D, deviation, solvers, margin: float, *,
                 abar_error: float = 0.0):
        self.Abar, self.Bw, self.D, self.deviation = Abar, Bw, D, deviation
        self.abar_error = float(abar_error)
        self.coords = Coordinates.whitening(D)
        self.Az = self.coords.state(Abar)
        self.Bwz = self.coords.left(Bw)
        self.vertices = deviation_vertices(deviation)
        self.contraction = ContractionData(Abar, Bw, D, self.vertices, abar_error=self.abar_error)
        self.half_z = self.coords.points(half_vertices(deviation))
        self.solvers = tuple(solvers)
        self.tau0 = float(margin)
        self.main = FixedDProblem(self.Az, self.Bwz, len(self.half_z))
        self._zero: FixedDProblem | None = None

    def verified(self, lam: float, F: np.ndarray, alpha: float, eps_i: float) -> bool:
        """The independent check of the contraction LMI at every vertex (original coordinates)."""
        return contraction_holds(self.contraction, F, lam, alpha, eps_i)

    def _attempt(self, prob: FixedDProblem, alpha: float, eps_i: float, taus):
        """Each solver and margin in turn.

        Returns ``(candidate or None, outcome, certified_infeasible, log)``; the candidate
        is in original coordinates and verified.
        """
        log: list[SolveOutcome] = []
        for name in self.solvers:
            for tau in taus:
                prob.tau.value = float(tau)
                prob.set_pair(0, alpha, self.half_z / eps_i)
                out = run_solver(prob.problem, name)
                log.append(out)
                if out.infeasible:
                    return None, out, True, log
                if out.candidate:
                    cand = prob.candidate()
                    if cand is not None:
                        lam, Fz = cand
                        F = self.coords.gain_back(Fz)
                        if self.verified(lam, F, alpha, eps_i):
                            return (lam, F), out, False, log
                    continue  # not verified: a larger margin
                break  # solver error or unbounded: next solver
        return None, (log[-1] if log else SolveOutcome("", "not run")), False, log

    def solve(self, eps_i: float, eps_j: float) -> PairSolution | None:
        """Certified solution, or None when the contraction LMI is infeasible.

        Parameters
        ----------
        eps_i, eps_j : float
            Precisions before and after the step.

        Raises
        ------
        SolverError
            When no solver returns a verified point nor an infeasibility certificate.
        """
        alpha = eps_j / eps_i
        taus = (self.tau0, 10 * self.tau0, 100 * self.tau0)
        cand, out, infeasible, log = self._attempt(self.main, alpha, eps_i, taus)
        if infeasible:
            return None
        if cand is None:
            raise SolverError(
                f"no solver certified the switch eps {eps_i:g} -> {eps_j:g}; statuses: "
                + "; ".join(_describe(o) for o in log)
            )
        if math.sqrt(max(self.main.optimal_rho(), 0.0)) <= ZERO_F_THRESHOLD:
            zero = self._try_zero_F(alpha, eps_i)
            if zero is not None:
                return zero
        lam, F = cand
        r = certified_radius(self.D, F, eps_i)
        if r is None:
            raise SolverError(
                f"could not certify the input bound of the switch eps {eps_i:g} -> {eps_j:g}"
            )
        return PairSolution(lam, F, r, delta_from_r(r), _status(out), out.solver, _notes(log, out))

    def _zero_problem(self) -> FixedDProblem:
        if self._zero is None:
            self._zero = FixedDProblem(self.Az, self.Bwz, len(self.half_z), zero_F=True)
        return self._zero

    def _try_zero_F(self, alpha: float, eps_i: float) -> PairSolution | None:
        """``F = 0`` (delta exactly 0) when the contraction of ``Abar`` alone has a margin."""
        prob = self._zero_problem()
        prob.set_pair(0, alpha, self.half_z / eps_i)
        for name in self.solvers:
            out = run_solver(prob.problem, name)
            if out.infeasible:
                return None
            if not out.candidate:
                continue
            cand = prob.candidate()
            if cand is None or prob.t.value is None or float(prob.t.value) <= 0:
                return None
            if not self.verified(cand[0], cand[1], alpha, eps_i):
                return None
            return PairSolution(cand[0], cand[1], 0.0, 0.0, f"{_status(out)} (F = 0)", name,
                                _notes([out], out))
        return None

    def feasible(self, eps_i: float, eps_j: float) -> bool:
        """Whether a certified point of the contraction LMI exists (solver errors count as no)."""
        try:
            return self.solve(eps_i, eps_j) is not None
        except SolverError:
            return False


def _status(out: SolveOutcome) -> str:
    return out.status if out.status == "optimal" else f"{out.status}, verified"


def _describe(out: SolveOutcome) -> str:
    text = str(out)
    if out.messages:
        text += " (" + "; ".join(out.messages) + ")"
    return text


def _notes(log: Sequence[SolveOutcome], accepted: SolveOutcome) -> tuple[str, ...]:
    """One line when the accepted point needed more than one clean solver call."""
    if len(log) == 1 and accepted.status == "optimal" and not accepted.messages:
        return ()
    tried = "; ".join(_describe(o) for o in log)
    return (f"solver calls: {tried}; the accepted point ({accepted.solver}) passed the "
            "independent eigenvalue check",)

"""The weighting matrix D of the relations (eq:LMI_D) and, optionally, the interface gain K,
by the change of variables ``P = D^-1``, ``G = F P``, ``Y = K P`` of eq:LMI_delta.

For fixed multipliers lambda the LMIs are linear in ``(P, G, Y)``; lambda is searched (a common
fraction of ``alpha^2``, then alternation with certified fixed-D solves).  Derivation and the
objective: ``docs/theory/similarity.md``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .._options import DEFAULT_LAM_GRID, DEFAULT_LMI_MARGIN, DEFAULT_WEIGHTING_ROUNDS
from ..errors import InfeasiblePrecisionError, SolverError
from ..model import LinearStochasticSystem
from ._checks import abar_of, check_deviation, check_eps, check_K, check_system
from ._formulas import half_vertices
from ._interface import feedback_input_bound
from ._settings import DEFAULT_LMI, LmiSettings, check_lmi
from ._solver import Coordinates, FixedDProblem, PairSolver, run_solver, solver_order
from ._table import Table, pair_weights, solve_pairs
from ._verify import dominate_output

__all__ = ["BUDGET_SLACK", "DEFAULT_LAM_GRID", "optimize_weighting"]

#: Golden-section steps refining the best fraction of the grid.
_GOLDEN_STEPS = 4
#: Relative reduction of the input budget passed to the solver (room for the rounded-up reach).
BUDGET_SLACK = 1e-6


def _initial_coordinates(deviation: np.ndarray, precisions: np.ndarray) -> Coordinates:
    """``e = diag(s) z`` with ``s = deviation / max eps`` (zero axes get the largest deviation),
    so that the deviation box is a cube in z and the normalised vertices are of order one."""
    s = np.asarray(deviation, dtype=float).copy()
    fill = float(np.max(s)) if np.any(s > 0) else float(np.max(precisions))
    s[s <= 0] = fill
    return Coordinates.scaling(s / float(np.max(precisions)))


class WeightingProblem:
    """SDP in ``(P_z, G_p, rho_p[, Y_z])`` for fixed lambdas, in coordinates ``e = T z``.

    Constraints: ``P_z >= margin I``; ``C_z P_z C_z^T <= I`` (eq:LMI_D); per pair p = (i, j)
    and vertex the congruence by ``diag(P, 1, P)`` of the eps-normalised contraction LMI and
    ``[[P, G^T], [G, rho I]] >= 0``; with a gain, ``[[P, Y_k^T], [Y_k, c_k^2 / eps_max^2]] >= 0``
    per input k (``|(K e)_k| <= c_k`` on the largest relation).  Objective
    ``sum_p w_p eps_i^2 rho_p``.

    Parameters
    ----------
    system : LinearStochasticSystem
    Abar : numpy.ndarray
        ``A + B K`` for a fixed K (``A`` when the gain is a variable).
    precisions : numpy.ndarray, shape (NR,)
    half : numpy.ndarray, shape (k, n)
        One vertex of each pair ``+-beta``.
    coords : Coordinates
    margin : float
    budget : numpy.ndarray, shape (m,), optional
        ``c_k``: makes ``Y = K P`` a variable.
    """

    def __init__(self, system, Abar, precisions, half, coords: Coordinates, margin: float, *,
                 budget=None):
        import cvxpy as cp

        n, nw, m = system.n, system.nw, system.m
        NR = precisions.shape[0]
        self.coords = coords
        self.pairs = [(i, j) for i in range(NR) for j in range(NR)]
        self.alpha2 = {(i, j): (float(precisions[j]) / float(precisions[i])) ** 2
                       for (i, j) in self.pairs}
        Az, Bwz, Cz = coords.state(Abar), coords.left(system.Bw), coords.right(system.C)
        bz = coords.points(half)
        self.P = cp.Variable((n, n), symmetric=True, name="P")
        self.G = {p: cp.Variable((nw, n), name=f"G{p}") for p in self.pairs}
        self.rho = {p: cp.Variable(nonneg=True, name=f"rho{p}") for p in self.pairs}
        self.lam = {p: cp.Parameter(nonneg=True, name=f"lam{p}") for p in self.pairs}
        cons = [self.P >> margin * np.eye(n),
                np.eye(Cz.shape[0]) - Cz @ self.P @ Cz.T >> 0]
        self.Y = None
        base = Az @ self.P
        if budget is not None:
            Bz = coords.left(system.B)
            self.Y = cp.Variable((m, n), name="Y")
            base = base + Bz @ self.Y
            eps_max = float(np.max(precisions))
            for k in range(m):
                c2 = (float(budget[k]) / eps_max) ** 2
                Yk = self.Y[k:k + 1, :]
                Lk = cp.bmat([[self.P, Yk.T], [Yk, np.array([[c2]])]])
                cons.append(0.5 * (Lk + Lk.T) >> 0)
        weights = pair_weights(NR)
        objective = 0
        for (i, j) in self.pairs:
            eps_i = float(precisions[i])
            MP = base + Bwz @ self.G[(i, j)]
            lam = self.lam[(i, j)]
            for beta in bz:
                b = (beta / eps_i).reshape(-1, 1)
                L = cp.bmat(
                    [
                        [lam * self.P, np.zeros((n, 1)), MP.T],
                        [np.zeros((1, n)),
                         cp.reshape(self.alpha2[(i, j)] - lam, (1, 1), order="C"), b.T],
                        [MP, b, self.P],
                    ]
                )
                cons.append(0.5 * (L + L.T) >> margin * np.eye(2 * n + 1))
            G = self.G[(i, j)]
            Lin = cp.bmat([[self.P, G.T], [G, self.rho[(i, j)] * np.eye(nw)]])
            cons.append(0.5 * (Lin + Lin.T) >> 0)
            objective = objective + weights[i, j] * eps_i**2 * self.rho[(i, j)]
        self.problem = cp.Problem(cp.Minimize(objective), cons)

    def solve(self, lams: dict, solvers) -> tuple[np.ndarray, np.ndarray | None, float] | None:
        """``(P, K or None, objective)`` in original coordinates, or None when unsolved."""
        for p in self.pairs:
            self.lam[p].value = float(min(max(lams[p], 0.0), self.alpha2[p]))
        for name in solvers:
            out = run_solver(self.problem, name)
            if out.candidate and self.P.value is not None:
                Pz = 0.5 * (self.P.value + self.P.value.T)
                if np.linalg.eigvalsh(Pz)[0] <= 0:
                    continue
                T = self.coords.T
                P = T @ Pz @ T.T
                K = None
                if self.Y is not None and self.Y.value is not None:
                    K = self.coords.gain_back(np.linalg.solve(Pz, self.Y.value.T).T)
                return 0.5 * (P + P.T), K, float(self.problem.value)  # pyright: ignore[reportArgumentType]  # cvxpy's value is untyped
            if out.infeasible:
                return None
        return None

    def fraction_search(self, lam_grid: Sequence[float], solvers):
        """Best common fraction ``t`` (``lambda_p = t alpha_p^2``): grid, then golden section."""
        cache: dict[float, tuple | None] = {}

        def value(t: float) -> float:
            if t not in cache:
                cache[t] = self.solve({p: t * self.alpha2[p] for p in self.pairs}, solvers)
            out = cache[t]
            return math.inf if out is None else out[2]

        grid = sorted(float(t) for t in lam_grid)
        vals = [value(t) for t in grid]
        k = int(np.argmin(vals))
        if not math.isfinite(vals[k]):
            return None
        lo = grid[k - 1] if k > 0 else 0.5 * grid[0]
        hi = grid[k + 1] if k + 1 < len(grid) else 0.5 * (1.0 + grid[-1])
        golden = 0.5 * (math.sqrt(5.0) - 1.0)
        a, b = hi - golden * (hi - lo), lo + golden * (hi - lo)
        for _ in range(_GOLDEN_STEPS):
            if value(a) <= value(b):
                hi, b = b, a
                a = hi - golden * (hi - lo)
            else:
                lo, a = a, b
                b = lo + golden * (hi - lo)
        best = min(cache, key=lambda t: value(t))
        return cache[best]


@dataclass
class Design:
    """A certified weighting (and gain): the table of its switches and its objective.

    ``start`` is the certified design of the starting point ``D0`` (:func:`design`), when it
    certified, so that callers need not solve its table again.
    """

    D: np.ndarray
    K: np.ndarray | None
    table: Table
    value: float
    start: Design | None = None


def gain_for_fixed_D(system, D, deviation, precisions, budget, solvers, margin):
    """The gain K minimising ``sum_ij w_ij r_ij^2`` for a fixed D (one SDP: for fixed D the
    LMIs are linear in ``(lambda_ij, K, F_ij, rho_ij)``), with ``|(K e)_k| <= budget_k`` on
    ``||e||_D <= max eps``.  None when unsolved."""
    coords = Coordinates.whitening(D)
    half_z = coords.points(half_vertices(deviation))
    NR = precisions.shape[0]
    eps_max = float(np.max(precisions))
    prob = FixedDProblem(coords.state(system.A), coords.left(system.Bw), len(half_z),
                         n_pairs=NR * NR, Bz=coords.left(system.B),
                         gain_bound=np.asarray(budget, dtype=float) / eps_max)
    weights = pair_weights(NR)
    for p, (i, j) in enumerate((i, j) for i in range(NR) for j in range(NR)):
        eps_i = float(precisions[i])
        prob.set_pair(p, precisions[j] / eps_i, half_z / eps_i, weight=weights[i, j] * eps_i**2)
    prob.tau.value = float(margin)
    gain = prob.K
    assert gain is not None  # Bz was given: the gain is a variable of the problem
    for name in solvers:
        out = run_solver(prob.problem, name)
        if out.candidate and gain.value is not None:
            K = coords.gain_back(gain.value)
            # an inaccurate solve may overshoot the budget slightly: scale the rows back
            reach = feedback_input_bound(K, D, eps_max)
            with np.errstate(divide="ignore", invalid="ignore"):
                scale = np.where(reach > budget, budget / reach, 1.0)
            return K * scale[:, None]
        if out.infeasible:
            return None
    return None


def certify(system, deviation, precisions, D, K, solvers, margin) -> Design | None:
    """Certified fixed-(D, K) table (infeasible switches get delta 1); None for an infeasible or
    unsolved stay."""
    Abar, abar_error = abar_of(system, K)
    pair = PairSolver(Abar, system.Bw, D, deviation, solvers, margin, abar_error=abar_error)
    try:
        table = solve_pairs(pair, precisions, scalar=False, infeasible_switch="one", nw=system.nw, n=system.n,
                            diagnose=False)
    except (InfeasiblePrecisionError, SolverError):
        return None
    return Design(D, K, table, table.weighted_r2())


def _lams(design_: Design, alpha2: dict) -> dict:
    lam = design_.table.lam
    return {p: (float(lam[p]) if np.isfinite(lam[p]) else 0.5 * alpha2[p]) for p in alpha2}


def design(data: DesignData, *, D0=None, lam_grid: Sequence[float] = DEFAULT_LAM_GRID,
           rounds: int = DEFAULT_WEIGHTING_ROUNDS) -> Design | None:
    """Optimise D (and K when ``data.budget`` is given) and certify the best point met.

    Round 1 searches the common lambda fraction; later rounds take the lambdas of the best
    certified table, in coordinates whitened by its D (so that ``P_z`` is near I).  With a
    budget, each D is followed by the exact fixed-D gain SDP.  Stops when the certified
    objective ``sum_ij w_ij r_ij^2`` no longer decreases by 0.1 %.  The result's ``start`` is
    the certified design of ``dominate_output(D0)`` (None when it did not certify).
    """
    system, precisions, K, budget, margin = data.system, data.precisions, data.K, data.budget, data.margin
    half = half_vertices(data.deviation)
    Abar = abar_of(system, K)[0] if budget is None else np.asarray(system.A)
    start, coords = _starting_point(data, D0)
    best = start
    for round_ in range(max(1, rounds)):
        prob = WeightingProblem(system, Abar, precisions, half, coords, margin, budget=budget)
        best, improved = _keep_better(best, _round_candidate(data, prob, round_, best, lam_grid))
        if best is None:
            return None
        if round_ > 0 and not improved:
            break
        coords = Coordinates.whitening(best.D)
    if best is not None and start is not None:
        best = dataclasses.replace(best, start=start)
    return best


@dataclass(frozen=True)
class DesignData:
    """The fixed data of one :func:`design` call.

    Attributes
    ----------
    system : LinearStochasticSystem
    deviation : numpy.ndarray, shape (n,)
    precisions : numpy.ndarray, shape (NR,)
    solvers : sequence of str
        cvxpy solver names, tried in turn.
    K : numpy.ndarray, shape (m, n), optional
        A fixed interface gain.
    budget : numpy.ndarray, shape (m,), optional
        The gain's reach per input axis: makes K a variable.
    margin : float
        Margin of the LMIs in the solver.
    """

    system: LinearStochasticSystem
    deviation: np.ndarray
    precisions: np.ndarray
    solvers: Sequence[str]
    K: np.ndarray | None = None
    budget: np.ndarray | None = None
    margin: float = DEFAULT_LMI_MARGIN

    def certified(self, D, K_hint) -> Design | None:
        """The certified design of ``D``: with the fixed K, or with a budget the exact fixed-D gain
        (``K_hint`` when that SDP is unsolved); None when nothing certifies."""
        K_c = self.K
        if self.budget is not None:
            K_c = gain_for_fixed_D(self.system, D, self.deviation, self.precisions, self.budget, self.solvers,
                                   self.margin)
            K_c = K_hint if K_c is None else K_c
            if K_c is None:
                return None
        return certify(self.system, self.deviation, self.precisions, D, K_c, self.solvers, self.margin)


def _starting_point(data: DesignData, D0) -> tuple[Design | None, Coordinates]:
    """The certified design of ``dominate_output(D0)`` and the coordinates of the first round
    (whitened by that D; without ``D0``: None and the deviation box scaled to a cube)."""
    if D0 is None:
        return None, _initial_coordinates(data.deviation, data.precisions)
    D0 = dominate_output(D0, data.system.C)
    return data.certified(D0, None), Coordinates.whitening(D0)


def _round_candidate(data: DesignData, prob: WeightingProblem, round_: int, best: Design | None,
                     lam_grid: Sequence[float]) -> Design | None:
    """The certified design of one round's SDP solution: the fraction search in round 0, the
    lambdas of the best certified table after it; None when unsolved or not certified."""
    if round_ == 0:
        out = prob.fraction_search(lam_grid, data.solvers)
    else:
        assert best is not None  # round 0 returned when it certified nothing
        out = prob.solve(_lams(best, prob.alpha2), data.solvers)
    if out is None:
        return None
    P, K_new, _ = out
    return data.certified(dominate_output(np.linalg.inv(P), data.system.C), K_new)


def _keep_better(best: Design | None, cand: Design | None) -> tuple[Design | None, bool]:
    """The better of the best design so far and a round's candidate, and whether the candidate
    lowered the objective by more than 0.1 %."""
    if cand is None:
        return best, False
    improved = best is None or cand.value < best.value * (1 - 1e-3)
    if best is None or cand.value < best.value:
        best = cand
    return best, improved


def optimize_weighting(system, deviation, eps, *, K=None, D0=None,
                       lam_grid: Sequence[float] = DEFAULT_LAM_GRID, rounds: int = DEFAULT_WEIGHTING_ROUNDS,
                       lmi: LmiSettings = DEFAULT_LMI) -> np.ndarray:
    """Optimise the weighting matrix D (eq:LMI_D) for the switches between the precisions ``eps``.

    Variables ``P = D^{-1}`` and ``G_ij = F_ij P`` make the LMIs linear for fixed lambdas;
    ``C^T C <= D`` is imposed as ``C P C^T <= I`` and re-established with a certified margin
    afterwards.  The lambdas are first a common fraction ``t alpha_ij^2`` (grid ``lam_grid``,
    refined by golden section), then alternate with certified fixed-D solves (``rounds`` in
    all).  Objective ``sum_ij w_ij r_ij^2`` (``w_ii = 1``, ``w_ij = 1e-2``).

    Parameters
    ----------
    system : LinearStochasticSystem
    deviation : array_like, shape (n,)
        Per-axis bound of the abstraction's deviation set.
    eps : float or array_like, shape (NR,)
        Precisions of the layers.
    K : array_like, shape (m, n), optional
        Interface gain of ``u = uh + K (x - xh)``.
    D0 : array_like, shape (n, n), optional
        Starting point (certified first; its whitening is the first coordinate system).
    lam_grid : sequence of float in (0, 1)
        Fractions of ``alpha^2`` tried for the multipliers in the first round.
    rounds : int
        Rounds of the alternation (at least one).
    lmi : LmiSettings
        The solvers tried in turn and the margin of the LMIs.  Its ``infeasible_switch`` is not
        used: the search gives an infeasible switch delta 1 (it applies where :func:`quantify`
        certifies the D).

    Returns
    -------
    numpy.ndarray, shape (n, n)
        D with ``C^T C <= D`` (certified); the LMIs are certified again by :func:`quantify`.

    Raises
    ------
    InvalidValueError
        ``lmi`` not an :class:`LmiSettings` or one of its solvers not installed.
    SolverError
        When no weighting certifies every precision (infeasible or unsolved for every lambda).
    """
    system = check_system(system)
    deviation = check_deviation(system, deviation)
    precisions, _ = check_eps(eps)
    K = check_K(system, K)
    lmi = check_lmi(lmi)
    solvers = solver_order(lmi.solver)
    best = design(DesignData(system, deviation, precisions, solvers, K=K, margin=lmi.margin),
                  D0=None if D0 is None else np.asarray(D0, dtype=float), lam_grid=lam_grid, rounds=rounds)
    if best is None:
        raise SolverError(
            "optimising D failed: no weighting D certified every precision "
            f"{np.array2string(precisions, precision=6)} (lambda fractions tried: "
            f"{tuple(lam_grid)})"
        )
    return best.D

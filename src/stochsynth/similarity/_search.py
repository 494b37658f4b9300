"""Bisections over the precision (Lemma A.1): the smallest feasible precision and the precision
for a target delta.  Every returned precision is the feasible end of its bracket (certified)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..errors import InfeasiblePrecisionError, InvalidValueError, SolverError
from ..model.geometry import weighted_norm
from ._checks import abar_of, check_D, check_deviation, check_K, check_system, default_D
from ._formulas import deviation_vertices
from ._settings import DEFAULT_LMI, LmiSettings, check_lmi
from ._solver import PairSolver, solver_order

__all__ = [
    "largest_deviation_norm",
    "precision_for_delta",
    "raise_infeasible",
    "smallest_feasible_precision",
]


def largest_deviation_norm(D: np.ndarray, deviation: np.ndarray) -> float:
    """``max_l ||beta_l||_D``: no precision below it is feasible (e = 0 in the contraction LMI).

    Only a lower bracket of the bisections (never returned as a feasible precision).
    """
    verts = deviation_vertices(deviation)
    return float(np.max(weighted_norm(verts, D)))


def bisect_smallest(feasible: Callable[[float], bool], lower: float, start: float,
                    *, rtol: float = 1e-5) -> float:
    """Smallest x >= lower with ``feasible(x)`` (assumed monotone); a feasible x or inf.

    Parameters
    ----------
    feasible : callable
        Certified predicate (True only for a certified point).
    lower : float
        Known infeasible (or necessary) lower bound.
    start : float
        First upper guess, doubled until feasible (60 times at most).
    rtol : float
        Relative width of the final bracket; its feasible upper end is returned.
    """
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


def single_layer_smallest(pair: PairSolver, D, deviation, start: float) -> float:
    lower = largest_deviation_norm(D, deviation)
    return bisect_smallest(lambda e: pair.feasible(e, e), lower, max(start, lower))


def raise_infeasible(pair: PairSolver, D, deviation, eps_i: float, eps_j: float, scalar: bool):
    """Raise :class:`InfeasiblePrecisionError` for an infeasible switch, naming what is feasible."""
    if eps_i == eps_j:
        smallest = single_layer_smallest(pair, D, deviation, eps_i)
        what = "the precision" if scalar else "the layer precision"
        msg = (
            f"{what} eps = {eps_i:g} is infeasible: the deviation set (+-"
            f"{np.array2string(np.asarray(deviation), precision=5)}) is too large for it, no "
            f"delta < 1 keeps ||x - xh||_D <= eps (the contraction LMI of Lemma A.1 has no "
            f"solution); the smallest feasible precision is {smallest:.6g}"
        )
    else:
        lower = largest_deviation_norm(D, deviation)
        smallest = bisect_smallest(lambda e: pair.feasible(eps_i, e), lower, max(eps_j, lower))
        msg = (
            f"the switch from precision {eps_i:g} to precision eps = {eps_j:g} is infeasible (the "
            f"contraction LMI of Lemma A.1 has no solution); the smallest precision reachable "
            f"from {eps_i:g} in one step is {smallest:.6g}"
        )
    if math.isinf(smallest):
        msg += " (none: the error dynamics cannot be made contractive)"
    raise InfeasiblePrecisionError(msg, eps=eps_j, smallest_feasible=smallest)


def _single_layer_problem(system, deviation, *, D, K, lmi):
    """Checked inputs and the pair solver of a single layer (shared by the inverse questions)."""
    system = check_system(system)
    deviation = check_deviation(system, deviation)
    K = check_K(system, K)
    lmi = check_lmi(lmi)
    D = check_D(system, D) if D is not None else default_D(system)
    if D is None:
        raise InvalidValueError("C^T C is singular: give D explicitly (e.g. quantify(...).D)")
    Abar, abar_error = abar_of(system, K)
    pair = PairSolver(Abar, system.Bw, D, deviation, solver_order(lmi.solver), lmi.margin,
                      abar_error=abar_error)
    return pair, D, deviation


def smallest_feasible_precision(system, deviation, *, D=None, K=None, lmi: LmiSettings = DEFAULT_LMI) -> float:
    """Smallest single-layer precision for which some delta < 1 exists (bisection, rtol 1e-5).

    Parameters
    ----------
    system : LinearStochasticSystem
    deviation : array_like, shape (n,)
        Per-axis bound of the abstraction's deviation set.
    D : array_like, shape (n, n), optional
        Weighting matrix (default ``C^T C``, which must then be positive definite).
    K : array_like, shape (m, n), optional
        Interface gain of ``u = uh + K (x - xh)``.
    lmi : LmiSettings
        The solvers tried in turn and the margin of the contraction LMI (a single layer has no
        switch: its ``infeasible_switch`` is not used).

    Returns
    -------
    float
        A certified feasible precision within a relative ``1e-5`` of the smallest one
        (bracketed below by ``max_l ||beta_l||_D``); ``inf`` when none is feasible.
    """
    pair, D, deviation = _single_layer_problem(system, deviation, D=D, K=K, lmi=lmi)
    return single_layer_smallest(pair, D, deviation, largest_deviation_norm(D, deviation))


def precision_for_delta(system, deviation, delta: float, *, D=None, K=None, rtol: float = 1e-4,
                        lmi: LmiSettings = DEFAULT_LMI) -> float:
    """Smallest single-layer precision eps whose certified delta is ``<= delta`` (bisection).

    Parameters
    ----------
    system : LinearStochasticSystem
    deviation : array_like, shape (n,)
    delta : float in [0, 1)
        Target delta of the self-switch (single layer).
    D : array_like, shape (n, n), optional
        Weighting matrix (default ``C^T C``).
    K : array_like, shape (m, n), optional
        Interface gain (its input reach is not checked here).
    rtol : float
        Relative width of the final bisection bracket: the returned eps is at most about
        ``(1 + rtol)`` times the smallest eps meeting the target.
    lmi : LmiSettings
        The solvers tried in turn and the margin of the contraction LMI (its
        ``infeasible_switch`` is not used).

    Returns
    -------
    float
        An eps whose certified delta is ``<= delta`` (the upper end of the bracket).  The
        bisection assumes delta decreases with eps (true when ``A + B K`` is a contraction in
        the D-norm); the returned eps always meets the target, it may not be the smallest
        one otherwise.

    Raises
    ------
    InvalidValueError
        When delta is outside [0, 1) or no eps (up to ``2**60`` times the start) meets it.
    """
    if not 0 <= float(delta) < 1:
        raise InvalidValueError(f"delta must lie in [0, 1), got {delta}")
    pair, D, deviation = _single_layer_problem(system, deviation, D=D, K=K, lmi=lmi)
    lower = largest_deviation_norm(D, deviation)

    def meets(e: float) -> bool:
        try:
            sol = pair.solve(e, e)
        except SolverError:
            return False
        return sol is not None and sol.delta <= delta

    found = bisect_smallest(meets, lower, max(lower, 1e-6), rtol=rtol)
    if math.isinf(found):
        raise InvalidValueError(f"no precision achieves delta <= {delta} (searched up to 2**60)")
    return found

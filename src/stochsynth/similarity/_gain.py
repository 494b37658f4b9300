"""``interface_gain``: a gain K of the interface ``u = uh + K (x - xh)`` that (approximately)
minimises delta of Lemma A.1 within an input budget, by an SDP (K as a variable) or a search
over LQR weights.  Derivation: ``docs/theory/similarity.md``."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from ..errors import InfeasiblePrecisionError, InvalidValueError, SolverError
from ..model import LinearStochasticSystem
from ._checks import check_D, check_deviation, check_eps, check_K, check_system, default_D
from ._interface import feedback_input_bound
from ._quantify import quantify, reusable, similarity_result
from ._result import SimilarityResult
from ._search import bisect_smallest, largest_deviation_norm
from ._settings import DEFAULT_GAIN_SEARCH, DEFAULT_LMI, GainSearch, LmiSettings, check_gain_search, check_lmi
from ._solver import solver_order
from ._table import pair_weights
from ._weighting import BUDGET_SLACK, DesignData, certify, design, gain_for_fixed_D

__all__ = ["interface_gain"]


def _weighted_delta(res: SimilarityResult) -> float:
    d = np.asarray(res.delta_matrix)
    return float(np.sum(pair_weights(d.shape[0]) * d))


def _lqr_gain(A, B, Q, R) -> np.ndarray | None:
    """``K = -(R + B^T X B)^{-1} B^T X A`` with X the stabilising DARE solution, or None."""
    try:
        X = solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError):
        return None
    K = -np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    return K if np.all(np.isfinite(K)) else None


def interface_gain(system, deviation, eps, *, search: GainSearch = DEFAULT_GAIN_SEARCH, D=None,
                   input_share: float = 0.5, optimize_D: bool = False,
                   lmi: LmiSettings = DEFAULT_LMI) -> tuple[np.ndarray, SimilarityResult]:
    """A gain K of ``u = uh + K (x - xh)`` that (approximately) minimises delta for ``eps``.

    The feedback may use at most ``input_share`` of every input axis's half width on the
    largest relation ``||x - xh||_D <= max(eps)``.  The objective is ``sum_ij w_ij r_ij^2``
    (``w_ii = 1``, ``w_ij = 1e-2``; for one precision: delta itself).  The returned K is
    certified by :func:`quantify`; K = 0 is a candidate too, so the result is never worse
    than no feedback in ``sum_ij w_ij delta_ij``.

    Parameters
    ----------
    system : LinearStochasticSystem
    deviation : array_like, shape (n,)
        Per-axis bound of the abstraction's deviation set.
    eps : float or array_like, shape (NR,)
        Precision(s) of the layer(s).
    search : GainSearch
        How K is searched: ``GainSearch(method="lmi")`` (the default), K a variable of the SDP,
        the exact optimum for a fixed D; ``GainSearch(method="lqr", lqr_weights=...)``, the best
        of the LQR gains for ``Q = D``, ``R = rho I``, ``rho`` in ``lqr_weights``, within the
        budget.
    D : array_like, shape (n, n), optional
        Weighting matrix; default ``C^T C`` when positive definite, else optimised.
    input_share : float in (0, 1)
        Largest fraction of each input half width the feedback may use.
    optimize_D : bool
        Optimise D jointly with K (``search.method = "lmi"``) or per K (``"lqr"``); a given D or
        ``C^T C`` is then the starting point and is kept when better.
    lmi : LmiSettings
        How the LMIs are solved (solvers, margin, infeasible switches), as in :func:`quantify`.

    Returns
    -------
    K : numpy.ndarray, shape (m, n)
    similarity : SimilarityResult
        The certified quantification with this K (``similarity.K``), its ``abstract_inputs``
        the box left to ``uh`` (:func:`interface_input_box`).

    Raises
    ------
    InvalidValueError
        A share outside (0, 1), ``search`` not a :class:`GainSearch`, ``lmi`` not an
        :class:`LmiSettings` or one of its solvers not installed.
    InfeasiblePrecisionError
        When no gain within the budget makes a precision feasible; ``smallest_feasible`` is
        the smallest single-layer precision certified with the budget (fixed D).
    SolverError
        When the solvers certify nothing.
    """
    system = check_system(system)
    deviation = check_deviation(system, deviation)
    precisions, scalar = check_eps(eps)
    search, lmi = check_gain_search(search), check_lmi(lmi)
    share = _check_share(input_share)
    solvers = solver_order(lmi.solver)
    D_fixed = check_D(system, D) if D is not None else default_D(system)
    limit = share * 0.5 * np.asarray(system.inputs.width)  # the feedback's reach per input axis
    request = _GainRequest(
        system=system, deviation=deviation, precisions=precisions, scalar=scalar, D_fixed=D_fixed,
        free_D=optimize_D or D_fixed is None, fixed_source="given" if D is not None else "C^T C", limit=limit,
        budget=limit * (1.0 - BUDGET_SLACK),  # what the solver gets (room for the rounded-up reach)
        solvers=solvers, lmi=dataclasses.replace(lmi, solver=solvers),
    )
    found = _lmi_candidates(request) if search.method == "lmi" else _lqr_candidates(request, search.lqr_weights)
    found += _zero_gain_candidate(request)
    if not found:
        _raise_no_gain(system, deviation, precisions, D_fixed, request.budget, solvers, lmi.margin, share)
    res, source = min(found, key=lambda item: _weighted_delta(item[0]))
    if source:
        res = dataclasses.replace(res, D_source=source)
    return np.array(res.K, dtype=float), res


def _check_share(input_share) -> float:
    """The input share as a float; InvalidValueError for a share outside (0, 1)."""
    share = float(input_share)
    if not 0.0 < share < 1.0:
        raise InvalidValueError(f"input_share must lie in (0, 1), got {input_share!r}")
    return share


#: A certified candidate of :func:`interface_gain` and the ``D_source`` it is reported with
#: (empty: the one :func:`quantify` gave).
_Found = tuple[SimilarityResult, str]


@dataclass(frozen=True)
class _GainRequest:
    """The checked arguments of one :func:`interface_gain` call: what every candidate gain is
    certified with (``lmi``: the call's settings, its solvers resolved to ``solvers``), and the
    feedback's limit per input axis (``budget``: the solver's)."""

    system: LinearStochasticSystem
    deviation: np.ndarray
    precisions: np.ndarray
    scalar: bool
    D_fixed: np.ndarray | None
    free_D: bool
    fixed_source: str
    limit: np.ndarray
    budget: np.ndarray
    solvers: tuple[str, ...]
    lmi: LmiSettings

    @property
    def eps_max(self) -> float:
        """The largest precision: the relation on which the feedback's reach is measured."""
        return float(np.max(self.precisions))

    @property
    def quantify_D(self) -> np.ndarray | None:
        """The D a candidate gain of the LQR search or K = 0 is quantified with (None: optimised)."""
        return None if self.free_D else self.D_fixed

    @property
    def quantify_source(self) -> str:
        """The ``D_source`` reported for such a candidate (empty: the one quantify gave)."""
        return "" if self.free_D else self.fixed_source

    def evaluate(self, K, D_use, table=None) -> SimilarityResult | None:
        """Certified result for (K, D_use), or None when infeasible, unsolved or over budget;
        ``table``: the one :func:`design` certified for (K, D_use), used when quantify would
        give the same."""
        try:
            if table is not None and (table := reusable(table, self.lmi.infeasible_switch)) is not None:
                res = similarity_result(self, check_K(self.system, K), check_D(self.system, D_use), table, "given")
            else:
                res = quantify(self.system, self.deviation,
                               float(self.precisions[0]) if self.scalar else self.precisions,
                               D=D_use, K=K, optimize_D=self.free_D and D_use is None, lmi=self.lmi)
        except (InfeasiblePrecisionError, SolverError, InvalidValueError):
            return None
        if np.any(feedback_input_bound(K, res.D, self.eps_max) > self.limit):
            return None
        return res


def _lmi_candidates(request: _GainRequest) -> list[_Found]:
    """The gain of the SDP (``method="lmi"``): with D optimised jointly (:func:`design` with the
    budget, from the fixed D), or the exact optimum for the fixed D."""
    if request.free_D:
        data = DesignData(request.system, request.deviation, request.precisions, request.solvers, budget=request.budget,
                          margin=request.lmi.margin)
        best = design(data, D0=request.D_fixed)
        if best is None or best.K is None or (res := request.evaluate(best.K, best.D, best.table)) is None:
            return []
        return [(res, "optimised")]
    K = gain_for_fixed_D(request.system, request.D_fixed, request.deviation, request.precisions, request.budget,
                         request.solvers, request.lmi.margin)
    if K is None or (res := request.evaluate(K, request.D_fixed)) is None:
        return []
    return [(res, request.fixed_source)]


def _lqr_candidates(request: _GainRequest, weights: Sequence[float]) -> list[_Found]:
    """The LQR gains for ``Q = D`` (I when D is optimised) and ``R = rho I``, ``rho`` in
    ``weights`` (``method="lqr"``); with a fixed D only those within the budget are quantified."""
    system = request.system
    Q = request.D_fixed if request.D_fixed is not None else np.eye(system.n)
    found: list[_Found] = []
    for rho in weights:
        K = _lqr_gain(np.asarray(system.A), np.asarray(system.B), Q, rho * np.eye(system.m))
        if K is None or (not request.free_D and np.any(feedback_input_bound(K, Q, request.eps_max) > request.budget)):
            continue
        if (res := request.evaluate(K, request.quantify_D)) is not None:
            found.append((res, request.quantify_source))
    return found


def _zero_gain_candidate(request: _GainRequest) -> list[_Found]:
    """K = 0 (no feedback), so that the result is never worse than no feedback."""
    res = request.evaluate(np.zeros((request.system.m, request.system.n)), request.quantify_D)
    return [] if res is None else [(res, request.quantify_source)]


def _raise_no_gain(system, deviation, precisions, D, budget, solvers, margin, share):
    eps_min = float(np.min(precisions))
    if D is None:
        raise SolverError(
            f"no gain K within input_share {share:g} (and no optimised D) certified the "
            f"precisions {np.array2string(precisions)}; try a larger eps or input_share"
        )

    def feasible(e: float) -> bool:
        e_arr = np.array([e])
        K = gain_for_fixed_D(system, D, deviation, e_arr, budget, solvers, margin)
        return K is not None and certify(system, deviation, e_arr, D, K, solvers, margin) is not None

    lower = largest_deviation_norm(D, deviation)
    smallest = bisect_smallest(feasible, lower, max(eps_min, lower), rtol=1e-3)
    raise InfeasiblePrecisionError(
        f"no gain K using at most {share:g} of the input half widths makes eps = {eps_min:g} "
        f"feasible (Lemma A.1 with u = uh + K (x - xh)); the smallest precision certified with "
        f"such a gain is {smallest:.4g}",
        eps=eps_min, smallest_feasible=smallest,
    )

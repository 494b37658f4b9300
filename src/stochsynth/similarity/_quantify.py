"""``quantify``: certified deviation bounds ``(eps, delta_ij)`` of a grid abstraction by
Lemma A.1 (eq:LMI_delta, eq:LMI_D), for one precision or a set of layers."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .._options import InfeasibleSwitch
from ..errors import InfeasiblePrecisionError, InvalidValueError, SolverError
from ..model import LinearStochasticSystem
from ._checks import abar_of, check_D, check_deviation, check_eps, check_K, check_system, default_D
from ._interface import abstract_inputs
from ._result import SimilarityResult
from ._search import bisect_smallest, largest_deviation_norm
from ._settings import DEFAULT_LMI, LmiSettings, check_lmi
from ._solver import PairSolver, solver_order
from ._table import Table, solve_pairs
from ._weighting import DEFAULT_LAM_GRID, DesignData, design

__all__ = ["quantify"]


def quantify(system, deviation, eps, *, D=None, K=None, input_share: float | None = None,
             optimize_D: bool = False, lmi: LmiSettings = DEFAULT_LMI) -> SimilarityResult:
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
        result as no K.  :func:`interface_gain` computes one.
    input_share : float in [0, 1], optional
        Fraction of every input axis's half width reserved for the feedback ``K (x - xh)``
        (see :func:`interface_input_box`).  Default: exactly the feedback's reach per axis on
        ``||x - xh||_D <= max(eps)`` (nothing without K).
    optimize_D : bool
        Optimise D (see :func:`optimize_weighting`); a given D is then the starting point.
        The optimised D is kept only when its weighted delta ``sum_ij w_ij delta_ij``
        (``w_ii = 1``, ``w_ij = 1e-2``) is smaller than that of the default/given D.
    lmi : LmiSettings
        How the LMIs are solved: the solvers tried in turn (default MOSEK when installed,
        CLARABEL, SCS), the margin of the contraction LMI, and whether an infeasible switch
        i -> j (i != j) raises (the default) or gets delta 1 (sound: such a switch is never
        useful).  An infeasible precision (i = i) always raises.

    Returns
    -------
    SimilarityResult
        Solver messages (captured, never printed) are in ``result.notes``.

    Raises
    ------
    ShapeError
        deviation, eps, D or K of the wrong shape (the message names it).
    InvalidValueError
        D not symmetric positive definite, ``C^T C <= D`` violated, the feedback does not fit
        in the input box or the share, negative deviation or non-positive eps, ``lmi`` not an
        :class:`LmiSettings` or one of its solvers not installed.
    InfeasiblePrecisionError
        A precision no delta < 1 achieves; ``smallest_feasible`` holds the smallest feasible one.
    SolverError
        No solver returned a certified point nor an infeasibility certificate (statuses listed).
    """
    system = check_system(system)
    deviation = check_deviation(system, deviation)
    precisions, scalar = check_eps(eps)
    K = check_K(system, K)
    lmi = check_lmi(lmi)
    _check_share(input_share)
    request = _Request.of(system, deviation, precisions, scalar, K, solver_order(lmi.solver), lmi.margin,
                          lmi.infeasible_switch)
    candidates, notes = _weighting_candidates(request, D, optimize_D)
    table, D_final, source = _best_candidate(request, candidates)
    return similarity_result(request, K, D_final, table, source, notes=notes, input_share=input_share)


#: A weighting D tried by :func:`quantify`: the matrix, its source and a table already
#: certified for it (None when it is still to be solved).
_Candidate = tuple[np.ndarray, str, Table | None]


@dataclass(frozen=True)
class _Request:
    """The checked arguments of one :func:`quantify` call and the closed loop ``A + B K``."""

    system: LinearStochasticSystem
    deviation: np.ndarray
    precisions: np.ndarray
    scalar: bool
    K: np.ndarray | None
    solvers: tuple[str, ...]
    margin: float
    infeasible_switch: InfeasibleSwitch
    Abar: np.ndarray
    abar_error: float

    @classmethod
    def of(cls, system, deviation, precisions, scalar, K, solvers, margin, infeasible_switch) -> _Request:
        """The request with ``A + B K`` and its round-off bound (:func:`abar_of`)."""
        Abar, abar_error = abar_of(system, K)
        return cls(system, deviation, precisions, scalar, K, solvers, margin, infeasible_switch, Abar, abar_error)


def _check_share(input_share) -> None:
    """Raise InvalidValueError for a share outside [0, 1]."""
    if input_share is not None and not 0.0 <= float(input_share) <= 1.0:
        raise InvalidValueError(f"input_share must lie in [0, 1], got {input_share!r}")


def _weighting_candidates(request: _Request, D, optimize_D: bool) -> tuple[list[_Candidate], list[str]]:
    """The weightings to try, in order: the given D or ``C^T C`` (when positive definite), then
    the optimised one when asked for or when there is no other; and the notes for the result."""
    candidates: list[_Candidate] = []
    if D is not None:
        candidates.append((check_D(request.system, D), "given", None))
    elif (D_default := default_D(request.system)) is not None:
        candidates.append((D_default, "C^T C", None))
    if optimize_D or not candidates:
        return _with_optimised_weighting(request, candidates)
    return candidates, []


def _with_optimised_weighting(request: _Request, candidates: list[_Candidate]) -> tuple[list[_Candidate], list[str]]:
    """``candidates`` (at most the starting D) with the optimised D added after it.

    :func:`design` starts from the first candidate and certifies it: that table is kept for it
    (:func:`reusable`).  Raises through :func:`_raise_no_weighting` when nothing is left to try.
    """
    system, switch = request.system, request.infeasible_switch
    notes: list[str] = []
    D0 = candidates[0][0] if candidates else None
    found = design(DesignData(system, request.deviation, request.precisions, request.solvers, K=request.K,
                              margin=request.margin), D0=D0)
    start = None if found is None else found.start
    if D0 is not None and start is not None and np.array_equal(start.D, D0):
        candidates[0] = (D0, candidates[0][1], reusable(start.table, switch))
    if found is not None and (D0 is None or not np.array_equal(found.D, D0)):
        candidates.append((check_D(system, found.D), "optimised", reusable(found.table, switch)))
    elif found is None and not candidates:
        _raise_no_weighting(system, request.deviation, request.precisions, request.K, request.solvers,
                            request.margin, request.scalar)
    elif found is None:
        notes.append("optimising D found no certified weighting; the default D is used")
    return candidates, notes


def _best_candidate(request: _Request, candidates: list[_Candidate]) -> tuple[Table, np.ndarray, str]:
    """The table, D and source of the candidate with the smallest weighted delta.

    A given or default D that fails is skipped when another candidate follows; any other failure
    ends the search with the table already found, or raises when there is none.
    """
    best = None
    for D_c, source, table in candidates:
        if table is None:
            pair = PairSolver(request.Abar, request.system.Bw, D_c, request.deviation, request.solvers, request.margin,
                              abar_error=request.abar_error)
            skip = source != "optimised" and len(candidates) > 1
            try:
                # the diagnosis (a bisection of SDP solves) only for an error the user sees
                table = _solve_table(request, pair, diagnose=not skip and best is None)
            except (InfeasiblePrecisionError, SolverError):
                if skip:
                    continue
                if best is not None:
                    break
                raise
        if best is None or table.weighted_delta() < best[0].weighted_delta():
            best = (table, D_c, source)
    assert best is not None  # every candidate gave a table, or the last one raised
    return best


def _solve_table(request: _Request, pair: PairSolver, *, diagnose: bool) -> Table:
    """Every switch solved and certified for the weighting of ``pair`` (:func:`solve_pairs`)."""
    return solve_pairs(pair, request.precisions, scalar=request.scalar, infeasible_switch=request.infeasible_switch,
                       nw=request.system.nw, n=request.system.n, diagnose=diagnose)


def reusable(table: Table, infeasible_switch: str) -> Table | None:
    """A table certified with ``infeasible_switch="one"`` (:func:`._weighting.certify`), when it
    is the one :func:`solve_pairs` gives with ``infeasible_switch`` (same pair solver): always
    for ``"one"``; for ``"raise"`` only when no switch was infeasible."""
    if infeasible_switch == "one" or bool(np.all(np.isfinite(table.r))):
        return table
    return None


class Checked(Protocol):
    """The checked arguments of a :func:`quantify` or :func:`~stochsynth.similarity.interface_gain`
    call that a :class:`SimilarityResult` records.

    Attributes
    ----------
    system : LinearStochasticSystem
    deviation : numpy.ndarray, shape (n,)
    precisions : numpy.ndarray, shape (NR,)
    scalar : bool
        One precision given as a number.
    """

    @property
    def system(self) -> LinearStochasticSystem: ...

    @property
    def deviation(self) -> np.ndarray: ...

    @property
    def precisions(self) -> np.ndarray: ...

    @property
    def scalar(self) -> bool: ...


def similarity_result(checked: Checked, K, D, table: Table, source: str, *, notes: Sequence[str] = (),
                      input_share: float | None = None) -> SimilarityResult:
    """The :class:`SimilarityResult` of a certified table for ``(D, K)`` and the checked arguments.

    Raises
    ------
    InvalidValueError
        The feedback does not fit in the input box or the share (:func:`abstract_inputs`).
    """
    system, deviation, precisions = checked.system, checked.deviation, checked.precisions
    share, box = abstract_inputs(system.inputs, K, D, float(np.max(precisions)), input_share)
    alpha = precisions[None, :] / precisions[:, None]
    return SimilarityResult(
        precisions=precisions, delta_matrix=table.delta, alpha=alpha, D=D, F=table.F,
        r=table.r, lam=table.lam, status=tuple(tuple(s) for s in table.status),
        solver=tuple(tuple(s) for s in table.solver), deviation=deviation, K=K,
        input_share=share, abstract_inputs=box, D_source=source, scalar=checked.scalar,
        notes=tuple(list(notes) + table.notes), system=system,
    )


def _raise_no_weighting(system, deviation, precisions, K, solvers, margin, scalar):
    """No weighting D certified the precisions (C^T C singular, D optimised): say what is.

    The smallest single-layer precision for which the optimisation certifies some D is found
    by bisection (its upper end is certified) and reported.
    """
    answers: dict[float, bool] = {}

    def feasible(e: float) -> bool:  # each precision designed once (the checks below repeat them)
        if e not in answers:
            answers[e] = design(DesignData(system, deviation, np.array([e]), solvers, K=K, margin=margin),
                                rounds=1, lam_grid=DEFAULT_LAM_GRID) is not None
        return answers[e]

    eps_min = float(np.min(precisions))
    # any D >= C^T C has ||beta||_D >= ||C beta||_2: a necessary lower bound
    lower = largest_deviation_norm(system.C.T @ system.C, deviation)
    if len(precisions) > 1 and all(feasible(float(e)) for e in precisions):
        raise SolverError(
            f"no single weighting D certified all precisions {np.array2string(precisions)} "
            "together, although each one alone is feasible; give D, or fewer layers"
        )
    smallest = bisect_smallest(feasible, lower, max(eps_min, lower), rtol=1e-3)
    what = "the precision" if scalar else "a layer precision"
    failing = eps_min if len(precisions) == 1 else next(
        (float(e) for e in precisions if not feasible(float(e))), eps_min)
    msg = (f"{what} eps = {failing:g} is infeasible for every weighting D tried (C^T C is "
           f"singular, so D was optimised): no delta < 1 was certified; the smallest precision "
           f"certified with an optimised D is {smallest:.4g}")
    if math.isinf(smallest):
        msg += " (none: the error dynamics cannot be made contractive)"
    raise InfeasiblePrecisionError(msg, eps=failing, smallest_feasible=smallest)

"""``[grid] relation = "auto"``: when the paper's (eps, delta) relation is computed, instead of the
delta = 0 relation (refused) or beside it (weak), and with which precisions; the record of the
selection among the candidates (:class:`Kept`) and what it cost (:func:`split_timings`).

Theory and measurements: ``docs/theory/reach_relation.md``, section 9.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple, TypeVar

import numpy as np

from ..errors import CaseFileError, InfeasiblePrecisionError, InvalidValueError, SolverError
from ..model import LinearStochasticSystem
from ..similarity import lmi_precisions

if TYPE_CHECKING:
    from ..abstraction import GridAbstraction, RobustAbstraction
    from ..model import Box
    from ..similarity import PrecisionChoice, ReachRelation, SimilarityResult
    from ..synthesis import SynthesisResult
    from ._config import Case, GridConfig

__all__: list[str] = []  # the run's stages only

_T = TypeVar("_T")

#: A delta = 0 relation whose label margins take at least this share of the narrowest region's width
#: on an output axis (``GainChoice.margin_share``; at 1 that region has no robust interior at the
#: relation's widest step) gets the paper's relation computed beside it.  Measured (section 9,
#: ``benchmarks/results/fallback.md``): at shares of 0.66 to 36 the paper's relation certified more
#: in 6 of 9 cases; at 0.2 and 0.25 less (0.038 against 0.234, 0.575 against 0.687); the shipped
#: cases lie at 0.007 to 0.209.
WEAK_MARGIN_SHARE = 0.5


def _precisions(case: Case, g: GridConfig) -> PrecisionChoice:
    """:func:`lmi_precisions` on the kernel's deviation with the case's gain (``"auto"``: chosen per
    quantification); raises the similarity's errors."""
    assert isinstance(case.system, LinearStochasticSystem)  # the reader keeps a nonlinear system out
    return lmi_precisions(case.system, g.kernel_deviation(), K=g.given_gain())


def fallback_choice(case: Case, g: GridConfig, *, refused: str) -> PrecisionChoice:
    """The paper's relation where the delta = 0 relation is refused (``refused``: why).

    Raises
    ------
    CaseFileError
        One line naming both reasons, when the paper's relation is not certified either, or when the
        case asks for a point start (delta = 0 only).
    """
    where = f"{case.path or case.name}: [grid] relation = 'auto'"
    if g.start == "point":
        raise CaseFileError(f"{where}: the delta = 0 relation is refused ({refused}), and start = 'point' needs it "
                            "(the paper's (eps, delta) relation has no point start)")
    try:
        return _precisions(case, g)
    except (InfeasiblePrecisionError, SolverError, InvalidValueError) as exc:
        raise CaseFileError(f"{where}: the delta = 0 relation is refused ({refused}), and the paper's (eps, delta) "
                            f"relation too ({exc})") from exc


def beside_choice(case: Case, g: GridConfig, reach: ReachRelation) -> tuple[PrecisionChoice | None, str] | None:
    """The paper's relation beside a weak delta = 0 relation, and why; ``None`` where it is not tried.

    Tried under ``"auto"`` with a gain the tool chose, a cell start and an x0 (the bound the
    candidates are compared by), when the relation's ``margin_share`` is at least
    :data:`WEAK_MARGIN_SHARE`; a paper's relation that is not certified leaves the delta = 0 one alone
    (``(None, why)``: the report says it was tried).
    """
    choice = reach.gain_choice
    if g.relation != "auto" or choice is None or g.start == "point" or case.x0 is None:
        return None
    share = choice.margin_share
    if share < WEAK_MARGIN_SHARE:
        return None
    weak = f"delta = 0's label margins take {share:.3g} times the narrowest region's width, so the paper's relation"
    try:
        precisions = _precisions(case, g)
    except (InfeasiblePrecisionError, SolverError, InvalidValueError) as exc:
        return None, f"{weak} was tried beside it, not certified ({exc}); delta = 0 kept"
    return precisions, f"{weak} was computed beside it; the larger bound at x0 kept"


class Kept(NamedTuple):
    """The best candidate of ``_run._select_relation`` so far."""

    score: tuple[bool, float]  # (certified, bound at x0)
    relation: ReachRelation | SimilarityResult
    abstraction: GridAbstraction | RobustAbstraction
    result: SynthesisResult
    box: tuple | None  # its box_key
    seconds: tuple[float, float]  # building its abstraction (whichever candidate built it), its synthesis


def box_key(box: Box | None) -> tuple | None:
    """A box as a dictionary key (``None``: the system's input box)."""
    return None if box is None else (tuple(np.asarray(box.lower).tolist()), tuple(np.asarray(box.upper).tolist()))


def timed(call: Callable[..., _T], *args) -> tuple[_T, float]:
    """``call(*args)`` and its wall-clock seconds."""
    start = time.perf_counter()
    value = call(*args)
    return value, time.perf_counter() - start


def split_timings(timings: dict[str, float], kept: tuple[float, float] | None, log: Callable[[str], None]) -> None:
    """Split a relation selection's time (``kept``: the kept candidate's abstraction and synthesis
    seconds; ``None``: no selection ran, nothing changes).

    ``abstraction`` and ``synthesis`` become the kept candidate's own, and ``relation_selection``
    the rest of the two stages: the abstractions and syntheses of the candidates not kept (what
    ``"auto"`` cost beyond its choice).  Their sum stays that of the two stages as measured, so
    the stages still add up to at most ``total``.
    """
    if kept is None:
        return
    spent = timings["abstraction"] + timings["synthesis"]
    timings["abstraction"], timings["synthesis"] = kept
    timings["relation_selection"] = max(spent - sum(kept), 0.0)
    log(f"relation selection: {timings['relation_selection']:.2f} s of the abstraction and synthesis on the "
        f"candidates not kept (the kept one's: {kept[0]:.2f} s and {kept[1]:.2f} s)")

"""``lmi_precisions``: the precisions of the (eps, delta) layers of Lemma A.1, chosen by the tool.

The fallback of ``[grid] relation = "auto"`` where the delta = 0 relation is refused.  The
smallest certified precision ``eps_0`` (above the largest output norm of the deviation box, below
which no precision is feasible), then a ladder of ``rungs`` precisions from ``eps_0`` to
``span eps_0`` in equal ratios.  The rungs are quantified together (one gain for every layer, as a
case naming them as its ``eps`` is; while that is not certified the largest rung is dropped) and
one by one (each with its own gain, as a case naming that one precision is).  Each quantification
is the one ``relation = "lmi"`` makes: :func:`interface_gain` for ``K = "auto"`` (at most half of
every input range on the largest relation), else :func:`quantify` with the given gain.
Theory and measurements: ``docs/theory/reach_relation.md``, section 9.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._validation import as_int, as_real
from ..errors import InfeasiblePrecisionError, InvalidValueError, SolverError
from ..model import LinearStochasticSystem
from ._checks import check_deviation, check_K, check_system, output_widths
from ._gain import interface_gain
from ._quantify import quantify
from ._result import SimilarityResult
from ._search import bisect_smallest, largest_deviation_norm
from ._settings import DEFAULT_LMI, LmiSettings, check_lmi

__all__ = ["DEFAULT_PRECISION_RUNGS", "DEFAULT_PRECISION_SPAN", "PrecisionChoice", "lmi_precisions"]

#: Rungs of the ladder (``docs/theory/reach_relation.md``, section 9: measured).
DEFAULT_PRECISION_RUNGS = 5
#: The ladder's largest precision over its smallest: the shared gain weakens as ``1 / span``.
DEFAULT_PRECISION_SPAN = 2.0
#: Relative width of the bisection for ``eps_0`` (its certified upper end is taken).
_SMALLEST_RTOL = 1e-2


@dataclass(frozen=True, eq=False)
class PrecisionChoice:
    """The outcome of :func:`lmi_precisions`: the ladder, quantified together and one rung at a time.

    Attributes
    ----------
    precisions : tuple of float
        The layers quantified together, ascending (``joint.precisions``).
    joint : SimilarityResult
        Their relation: one gain, ``delta_ij`` for every switch.
    singles : tuple of SimilarityResult
        Each certified rung alone, with its own gain (a rung not certified alone is left out).
    smallest : float
        ``eps_0``: the smallest precision certified (within the relative width of a bisection: 1e-2, or
        the quantification's own when its refusal below names it), the first rung.
    span : float
        The ladder's largest precision over ``eps_0`` (before rungs above ``ceiling`` are dropped).
    ceiling : float
        No rung above it is tried (an output error this large leaves no label certain).
    gain_chosen : bool
        ``K = "auto"``: every quantification chose its own gain (else all use the given one).
    """

    precisions: tuple[float, ...]
    joint: SimilarityResult
    singles: tuple[SimilarityResult, ...]
    smallest: float
    span: float
    ceiling: float
    gain_chosen: bool = True

    def candidates(self) -> tuple[SimilarityResult, ...]:
        """The relations to try: the layers together, then every rung alone (the first rung alone is
        left out when it is the only layer)."""
        if len(self.precisions) == 1:
            return (self.joint, *self.singles[1:])
        return (self.joint, *self.singles)

    def explain(self) -> str:
        """One line: the ladder, and each quantification's delta."""
        together = ", ".join(f"{d:.4g}" for d in np.diag(self.joint.delta_matrix))
        alone = ", ".join(f"{float(s.precisions[0]):.4g} -> {float(s.delta_matrix[0, 0]):.4g}" for s in self.singles)
        chosen = ", ".join(f"{e:.4g}" for e in self.precisions)
        each = "each its own gain" if self.gain_chosen else "the case's gain"
        return (f"the ladder eps = [{chosen}] from eps_0 = {self.smallest:.4g} (the smallest precision certified) to "
                f"{self.span:g} eps_0; together (one gain) delta_ii = [{together}]; alone ({each}) {alone}")


class _Layers:
    """Quantifications with the case's gain (single layers cached by precision); the last refusal kept."""

    def __init__(self, system: LinearStochasticSystem, deviation: np.ndarray, K, lmi: LmiSettings):
        self.system, self.deviation, self.K, self.lmi = system, deviation, K, lmi
        self.cache: dict[float, SimilarityResult | None] = {}
        self.refusal: tuple[float, Exception] | None = None

    def quantified(self, eps: list[float]) -> SimilarityResult:
        """The certified relation of the layers ``eps`` (one vector, as a case's ``[grid] eps``); raises."""
        precisions = np.asarray(eps, dtype=float)
        if isinstance(self.K, str):
            return interface_gain(self.system, self.deviation, precisions, lmi=self.lmi)[1]
        return quantify(self.system, self.deviation, precisions, K=self.K, lmi=self.lmi)

    def single(self, eps: float) -> SimilarityResult | None:
        """The single layer of precision ``eps``, or ``None`` when it is not certified."""
        if eps not in self.cache:
            try:
                self.cache[eps] = self.quantified([eps])
            except (InfeasiblePrecisionError, SolverError, InvalidValueError) as exc:
                self.cache[eps], self.refusal = None, (float(eps), exc)
        return self.cache[eps]

    def hint(self) -> float:
        """The smallest feasible precision the last refusal names (its own search), ``nan`` when none."""
        exc = None if self.refusal is None else self.refusal[1]
        return float(exc.smallest_feasible) if isinstance(exc, InfeasiblePrecisionError) else math.nan

    def none_certified(self, ceiling: float, name: str) -> InfeasiblePrecisionError:
        """The error of a search that certified no precision up to ``ceiling`` (``name``: what it is),
        with the last refusal."""
        words = "with a gain chosen within half of every input range" if isinstance(self.K, str) else "with the given K"
        where = " " if math.isinf(self.hint()) else f" up to {ceiling:.4g} ({name}) "
        last = "" if self.refusal is None else f": at eps = {self.refusal[0]:.4g}, {self.refusal[1]}"
        return InfeasiblePrecisionError(f"no precision{where}is certified by Lemma A.1 {words}{last}", eps=ceiling,
                                        smallest_feasible=math.inf)


def _output_lower_bound(system: LinearStochasticSystem, deviation: np.ndarray) -> float:
    """``max ||C beta||`` over the deviation box (:func:`largest_deviation_norm` with ``D = C^T C``):
    ``||beta||_D`` is at least this for every D with ``C^T C <= D``, and no precision below
    ``max ||beta||_D`` is feasible (a bisection bracket only)."""
    C = np.asarray(system.C, dtype=float)
    return largest_deviation_norm(C.T @ C, deviation)


def _output_diameter(system: LinearStochasticSystem) -> float:
    """``|| |C| width(X) ||`` (:func:`output_widths`): at least the largest output distance of two
    states of X."""
    return float(np.linalg.norm(output_widths(system)))


def _smallest(layers: _Layers, lower: float, ceiling: float, name: str) -> float:
    """``eps_0``, the smallest precision certified up to ``ceiling``: ``lower`` itself, else the smallest
    feasible one the refusal at ``lower`` names (the quantification's own bisection), else the certified
    end of a bisection.  A refusal naming none (``inf``) ends the search."""
    if lower > ceiling:
        raise layers.none_certified(ceiling, name)
    if layers.single(lower) is not None:
        return lower
    hint = layers.hint()
    if math.isinf(hint) or hint > ceiling:
        raise layers.none_certified(ceiling, name)
    if hint > lower and layers.single(hint) is not None:
        return hint

    def certified(e: float) -> bool:
        return e <= ceiling and layers.single(e) is not None

    found = bisect_smallest(certified, lower, max(lower, 1e-9 * ceiling), rtol=_SMALLEST_RTOL)
    if math.isinf(found):
        raise layers.none_certified(ceiling, name)
    return found


def _joint(layers: _Layers, rungs: list[float]) -> tuple[list[float], SimilarityResult]:
    """The rungs quantified together, the largest dropped while that is not certified (the first
    rung alone is certified: it is ``eps_0``)."""
    while len(rungs) > 1:
        try:
            return rungs, layers.quantified(rungs)
        except (InfeasiblePrecisionError, SolverError, InvalidValueError):
            rungs = rungs[:-1]
    single = layers.single(rungs[0])
    assert single is not None  # eps_0 is the certified end of its search
    return rungs, single


def _check_ladder(rungs, span, ceiling) -> tuple[int, float, float | None]:
    n = as_int("rungs", rungs, minimum=1, expected="an integer >= 1")
    s = as_real("span", span, expected="a finite number >= 1")
    if not (math.isfinite(s) and s >= 1):
        raise InvalidValueError(f"span must be a finite number >= 1, got {span!r}")
    if ceiling is None:
        return n, s, None
    c = as_real("ceiling", ceiling, expected="a finite number > 0")
    if not (math.isfinite(c) and c > 0):
        raise InvalidValueError(f"ceiling must be a finite number > 0, got {ceiling!r}")
    return n, s, c


def lmi_precisions(system, deviation, *, K, rungs: int = DEFAULT_PRECISION_RUNGS,
                   span: float = DEFAULT_PRECISION_SPAN, ceiling: float | None = None,
                   lmi: LmiSettings = DEFAULT_LMI) -> PrecisionChoice:
    """Precisions for the (eps, delta) layers of Lemma A.1, chosen by the tool, and their relations.

    Parameters
    ----------
    system : LinearStochasticSystem
    deviation : array_like, shape (n,)
        Per-axis bound of the abstraction's deviation set (``GridAbstraction.deviation``).
    K : "auto", array_like of shape (m, n), or None
        The interface gain (no default: the caller says which): ``"auto"`` chooses one per
        quantification by :func:`interface_gain` (at most half of every input range on the largest
        relation, as ``[grid] K = "auto"``); a matrix or ``None`` is used as given (:func:`quantify`).
    rungs : int >= 1
        Precisions of the ladder ``eps_0 span^(k / (rungs - 1))``, ``k = 0 .. rungs - 1``.
    span : float >= 1
        The ladder's largest precision over its smallest.
    ceiling : float, optional
        The largest precision tried (default: the output diameter of the state box, beyond which
        no label is certain).
    lmi : LmiSettings
        How the LMIs are solved, as in :func:`quantify`.

    Returns
    -------
    PrecisionChoice
        The ladder's relation (``joint``) and each rung's alone (``singles``), all certified.

    Raises
    ------
    InfeasiblePrecisionError
        When no precision up to ``ceiling`` is certified (the message gives the last refusal).
    InvalidValueError
        ``K`` a string other than ``"auto"``, ``rungs`` below 1, ``span`` below 1, a ``ceiling``
        that is not a finite number > 0, or an invalid system or deviation.

    Examples
    --------
    >>> import numpy as np
    >>> from stochsynth import LinearStochasticSystem
    >>> s = LinearStochasticSystem(A=[[1.1]], B=[[0.1]], Bw=[[0.3]], C=[[1.0]],
    ...                            states=([-5.0], [5.0]), inputs=([-1.0], [1.0]))
    >>> choice = lmi_precisions(s, [0.1], K="auto", rungs=3)  # eps_0 just above the deviation 0.1
    >>> [round(e / choice.smallest, 3) for e in choice.precisions], len(choice.singles)
    ([1.0, 1.414, 2.0], 3)
    """
    system = check_system(system)
    deviation = check_deviation(system, deviation)
    lmi = check_lmi(lmi)
    if isinstance(K, str) and K != "auto":
        raise InvalidValueError(f"K must be 'auto', a matrix or None, got {K!r}")
    K = K if isinstance(K, str) else check_K(system, K)
    rungs, span, ceiling = _check_ladder(rungs, span, ceiling)
    top = _output_diameter(system) if ceiling is None else ceiling
    layers = _Layers(system, deviation, K, lmi)
    name = "the output diameter of X" if ceiling is None else "the ceiling"
    eps0 = _smallest(layers, _output_lower_bound(system, deviation), top, name)
    n = rungs
    ladder = [eps0] + [e for k in range(1, n) if (e := eps0 * span ** (k / (n - 1))) <= top]
    kept, joint = _joint(layers, ladder)
    singles = tuple(s for e in ladder if (s := layers.single(e)) is not None)
    return PrecisionChoice(tuple(float(e) for e in kept), joint, singles, float(eps0), span, top,
                           gain_chosen=isinstance(K, str))

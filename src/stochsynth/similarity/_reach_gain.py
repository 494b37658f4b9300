"""``reach_gain``: the interface gain of a delta = 0 (reach) relation, chosen by the tool.

Candidates: no feedback, deadbeat (``A + B K = 0``, or its least-squares gain), LQR over a sweep
of input weights, pole placement over a sweep of radii.  Each is scored by what it costs the
bound: the label margins relative to the regions (``2 r_k / L_k``, the share of the narrowest
region lost on output axis ``k``) plus the feedback's share of the input range
(``reach_j / halfwidth_j``); the smallest score wins.  Theory: ``docs/theory/reach_relation.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import null_space, solve_discrete_are

from ..errors import InputMarginError, InvalidValueError
from ..model import LinearStochasticSystem
from ._checks import output_widths
from ._reach import ReachRelation, reach_relation

__all__ = ["DEFAULT_LQR_INPUT_WEIGHTS", "DEFAULT_POLE_RADII", "GainCandidate", "GainChoice", "reach_gain"]

#: Input weights ``R = r I`` of the LQR candidates (state weight ``Q = I``).
DEFAULT_LQR_INPUT_WEIGHTS = tuple(float(x) for x in np.logspace(-4, 4, 17))
#: Spectral radii of the pole-placement candidates (distinct real poles ``radius (1 - 0.1 i)``).
DEFAULT_POLE_RADII = (0.1, 0.3, 0.5, 0.7, 0.9)


@dataclass(frozen=True, eq=False)
class GainCandidate:
    """One gain the search tried.

    Attributes
    ----------
    name : str
        ``"none"``, ``"deadbeat"``, ``"least squares"``, ``"lqr r=..."`` or ``"poles ..."``.
    K : ndarray, shape (m, n), or None
    score : float
        ``max_k 2 r_k / L_k + max_j reach_j / halfwidth_j`` (``inf`` when refused).
    label_margins : ndarray, shape (p,), or None
        The largest output margin over the steps the relation covers.
    input_reach : ndarray, shape (m,), or None
        ``max |K e|`` over the error set.
    refused : str or None
        Why the gain cannot be used (unstable error dynamics, no input left).
    """

    name: str
    K: np.ndarray | None
    score: float
    label_margins: np.ndarray | None
    input_reach: np.ndarray | None
    refused: str | None = None


@dataclass(frozen=True, eq=False)
class GainChoice:
    """The outcome of :func:`reach_gain`: the chosen candidate and every one tried.

    Attributes
    ----------
    chosen : GainCandidate
    candidates : tuple of GainCandidate
    input_share_left : ndarray, shape (m,)
        Share of each input axis's half width left to the abstract inputs ``uhat``.
    region_scale : ndarray, shape (p,)
        ``L_k``: the narrowest region's width on each output axis (the margins' yardstick).
    """

    chosen: GainCandidate
    candidates: tuple[GainCandidate, ...]
    input_share_left: np.ndarray
    region_scale: np.ndarray

    @property
    def margin_share(self) -> float:
        """``max_k 2 r_k / L_k`` of the chosen gain: the largest share of the narrowest region's width on
        an output axis that the label margins take (at 1 or more that region has no robust interior at
        the relation's widest step)."""
        return _margin_share(np.asarray(self.chosen.label_margins, dtype=float), self.region_scale)

    def explain(self) -> str:
        """One line: the gain chosen, its margins and the input reserve, and how many were tried."""
        c = self.chosen
        usable = sum(1 for k in self.candidates if k.refused is None)
        margins = np.array2string(np.asarray(c.label_margins), precision=4)
        left = np.array2string(self.input_share_left, precision=3)
        return (f"{c.name} (score {c.score:.4g}): label margins {margins}, input share left to uhat {left}; "
                f"best of {usable} usable gains ({len(self.candidates)} tried)")


def _region_scale(system: LinearStochasticSystem, regions) -> np.ndarray:
    """Per output axis, the narrowest finite width of a region (else the output range of X,
    :func:`output_widths`)."""
    p = system.p
    widths = np.full(p, np.inf)
    for region in () if regions is None else regions:
        lower, upper = (np.asarray(v, dtype=float) for v in region.bounding_box())
        w = upper - lower
        ok = np.isfinite(w) & (w > 0)
        widths[ok] = np.minimum(widths[ok], w[ok])
    widths = np.where(np.isfinite(widths), widths, output_widths(system))
    return np.where(widths > 0, widths, 1.0)


def _lqr(A, B, r: float) -> np.ndarray | None:
    n, m = B.shape
    try:
        X = solve_discrete_are(A, B, np.eye(n), r * np.eye(m))
    except (np.linalg.LinAlgError, ValueError):
        return None
    K = -np.linalg.solve(r * np.eye(m) + B.T @ X @ B, B.T @ X @ A)
    return K if np.all(np.isfinite(K)) else None


def _poles(A, B, radius: float) -> np.ndarray | None:
    n = A.shape[0]
    return place_real_poles(A, B, radius * (1.0 - 0.1 * np.arange(n)))


def place_real_poles(A, B, poles) -> np.ndarray | None:
    """A gain ``K`` with ``eig(A + B K) = poles`` (distinct real poles), or ``None``.

    Parametric eigenstructure assignment: for each pole a vector ``(v_i, h_i)`` of the null space
    of ``[lambda_i I - A, -B]``; then ``v_i`` is an eigenvector of ``A + B K`` for
    ``K = H V^-1``, since ``K v_i = h_i``.  Of a few choices of the null vectors the one with the
    best-conditioned ``V`` is kept, and the eigenvalues of ``A + B K`` are checked.  A candidate
    only: the reach relation checks the gain it is given.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    poles : array_like, shape (n,)
        Distinct real poles.
    """
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    poles = np.asarray(poles, dtype=float)
    n, m = B.shape
    if poles.shape != (n,) or np.unique(poles).size != n:
        return None
    spaces = [null_space(np.hstack([lam * np.eye(n) - A, -B])) for lam in poles]  # (n + m, >= m) each
    best, best_cond = None, np.inf
    for choice in range(m + 1):  # the null space's own basis vectors in turn, then their sum
        pairs = np.column_stack([_null_vector(N, i, choice) for i, N in enumerate(spaces)])
        V, H = pairs[:n], pairs[n:]
        cond = np.linalg.cond(V)
        if np.isfinite(cond) and cond < best_cond:
            try:
                best, best_cond = H @ np.linalg.inv(V), cond
            except np.linalg.LinAlgError:  # V singular in floating point: a pole (A, B) cannot move
                continue
    if best is None or not np.all(np.isfinite(best)):
        return None
    placed = np.sort(np.linalg.eigvals(A + B @ best).real)
    tol = 1e-6 * max(1.0, float(np.max(np.abs(poles))))
    return best if np.allclose(placed, np.sort(poles), rtol=0.0, atol=tol) else None


def _null_vector(N: np.ndarray, pole: int, choice: int) -> np.ndarray:
    """A null vector for the ``pole``-th pole: basis vector ``(pole + choice) mod k`` for
    ``choice < k`` (so the poles take different directions), else the sum of the basis."""
    k = N.shape[1]
    if k == 0:
        return np.zeros(N.shape[0])
    return N[:, (pole + choice) % k] if choice < k else N.sum(axis=1)


def _candidate_gains(A, B, lqr_weights, pole_radii) -> list[tuple[str, np.ndarray | None]]:
    out: list[tuple[str, np.ndarray | None]] = [("none", None)]
    K = -np.linalg.pinv(B) @ A
    exact = np.allclose(A + B @ K, 0.0, atol=1e-12 * max(1.0, float(np.abs(A).max(initial=0.0))))
    out.append(("deadbeat" if exact else "least squares", K))
    for r in lqr_weights:
        K = _lqr(A, B, float(r))
        if K is not None:
            out.append((f"lqr r={float(r):.3g}", K))
    for radius in pole_radii:
        K = _poles(A, B, float(radius))
        if K is not None:
            out.append((f"poles {float(radius):g}", K))
    return out


def _try(system, deviation, initial, steps, name, K, scale, halfwidth) -> tuple[GainCandidate, ReachRelation | None]:
    try:
        rel = reach_relation(system, deviation, initial, steps=steps, K=K)
    except (InputMarginError, InvalidValueError) as exc:
        return GainCandidate(name, K, np.inf, None, None, refused=str(exc)), None
    margins = rel.label_margin(None) if rel.unbounded else np.max(rel.output_bounds, axis=0)
    reach = np.asarray(rel.input_reach, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        used = np.where(halfwidth > 0, reach / halfwidth, np.where(reach > 0, np.inf, 0.0))
    score = _margin_share(margins, scale) + float(np.max(used, initial=0.0))
    return GainCandidate(name, K, score, np.asarray(margins), reach), rel


def _margin_share(margins: np.ndarray, scale: np.ndarray) -> float:
    """``max_k 2 r_k / L_k``: the largest share of the narrowest region's width the margins take."""
    return float(np.max(2.0 * margins / scale, initial=0.0))


def reach_gain(system: LinearStochasticSystem, deviation, initial, *, steps: int | None, regions=None,
               lqr_weights: Sequence[float] = DEFAULT_LQR_INPUT_WEIGHTS,
               pole_radii: Sequence[float] = DEFAULT_POLE_RADII) -> ReachRelation:
    """The reach relation whose interface gain costs the bound least, among a set of candidates.

    Parameters
    ----------
    system : LinearStochasticSystem
    deviation, initial : array_like, shape (n,)
        As in :func:`reach_relation`.
    steps : int or None
        As in :func:`reach_relation` (``None``: unbounded, an invariant error set).
    regions : RegionSet, optional
        The specification's regions: the margins are scored against their widths (default: the
        output range of the state box).
    lqr_weights : sequence of float
        Input weights ``r`` of the LQR candidates (``Q = I``, ``R = r I``).
    pole_radii : sequence of float
        Radii of the pole-placement candidates.

    Returns
    -------
    ReachRelation
        With :attr:`ReachRelation.gain_choice` recording every candidate.

    Raises
    ------
    InvalidValueError
        When no candidate is usable (every one unstable for an unbounded relation, or leaving
        no input); the message gives each candidate's reason.

    Examples
    --------
    >>> import numpy as np
    >>> from stochsynth import LinearStochasticSystem
    >>> s = LinearStochasticSystem(A=[[0.9]], B=[[0.5]], Bw=[[0.5]], C=[[1.0]],
    ...                            states=([-5.0], [5.0]), inputs=([-1.0], [1.0]))
    >>> rel = reach_gain(s, [0.05], [0.05], steps=None)
    >>> rel.gain_choice.chosen.name, round(float(rel.K[0, 0]), 6)
    ('deadbeat', -1.8)
    """
    if not isinstance(system, LinearStochasticSystem):
        raise InvalidValueError(f"system must be a LinearStochasticSystem, got {type(system).__name__}")
    A, B = np.asarray(system.A, dtype=float), np.asarray(system.B, dtype=float)
    scale = _region_scale(system, regions)
    halfwidth = 0.5 * (np.asarray(system.inputs.upper, dtype=float) - np.asarray(system.inputs.lower, dtype=float))
    tried, best, best_rel = [], None, None
    for name, K in _candidate_gains(A, B, lqr_weights, pole_radii):
        cand, rel = _try(system, deviation, initial, steps, name, K, scale, halfwidth)
        tried.append(cand)
        if rel is not None and (best is None or cand.score < best.score):
            best, best_rel = cand, rel
    if best is None or best_rel is None:
        reasons = "; ".join(f"{c.name}: {c.refused}" for c in tried[:4])
        raise InvalidValueError(f"no interface gain gives a usable reach relation ({len(tried)} tried): {reasons}")
    reach = np.asarray(best_rel.input_reach, dtype=float)
    left = np.where(halfwidth > 0, 1.0 - reach / np.where(halfwidth > 0, halfwidth, 1.0), 0.0)
    choice = GainChoice(best, tuple(tried), left, scale)
    return best_rel.with_gain_choice(choice)

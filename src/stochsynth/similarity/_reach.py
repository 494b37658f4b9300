"""The reach relation: delta = 0 and a tracking-error set that grows step by step.

With the abstract noise equal to the real one (no shift), ``e = x - xhat`` moves as
``e+ = (A + B K) e + s`` with ``|s_i| <= deviation_i`` (the kernel's snap errors), so from
``|e_0| <= initial`` the error lies in the zonotope
``E_t = M^t B(initial) + sum_{k<t} M^k B(deviation)``, ``M = A + B K``.  Labels at step ``t`` use
its bounding box in output space; no probability is lost.  For unbounded specifications every
``E_t`` lies in the minimal robust positively invariant set ``F = sum_{k>=0} M^k B(deviation)``
(when ``initial <= deviation``), bounded as in Rakovic et al. 2005 (IEEE TAC 50(3)): with
``M^s W`` inside ``alpha W``, ``h_F(v) <= (1 - alpha)^-1 sum_{k<s} h_{M^k W}(v)``.
Theory: ``docs/theory/reach_relation.md``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .._validation import as_int, as_matrix, as_vector, readonly_array
from ..errors import InvalidValueError
from ..model import Box, LinearStochasticSystem
from ._interface import box_left_to_uhat
from ._verify import UNIT_ROUNDOFF

if TYPE_CHECKING:
    from ._reach_gain import GainChoice

__all__ = ["InvariantBounds", "ReachRelation", "invariant_bounds", "reach_relation"]


@dataclass(frozen=True, eq=False)
class ReachRelation:
    """Per-step bounds of the tracking error ``x - xhat`` under the delta = 0 coupling.

    Built by :func:`reach_relation`; every bound is rounded up.

    Attributes
    ----------
    system : LinearStochasticSystem
    K : ndarray, shape (m, n) or None
        Interface gain of ``u = uhat + K (x - xhat)``.
    deviation : ndarray, shape (n,)
        Per-axis bound of the abstraction's snap error per step (at least the kernel's own).
    initial : ndarray, shape (n,)
        Half-widths of the initial error box (at least the grid's half cell).
    steps : int
        Number of steps with their own bounds (at least the problem's horizon, unless the
        relation is :attr:`unbounded`).
    state_bounds : ndarray, shape (steps + 1, n)
        ``max |e_t,i|`` over ``E_t``.
    output_bounds : ndarray, shape (steps + 1, p)
        ``max |(C e_t)_k|`` over ``E_t``: the label margins of step ``t``.
    input_reach : ndarray, shape (m,)
        ``max_t max |(K e_t)_k|`` over every step the relation covers (zeros without K).
    abstract_inputs : Box
        The input box left to ``uhat`` so that ``uhat + K e`` stays in U.
    invariant : InvariantBounds or None
        Bounds that hold at every step (unbounded relations), or ``None``.
    gain_choice : GainChoice or None
        How the tool chose :attr:`K` (:func:`stochsynth.similarity.reach_gain`), or ``None``.
    """

    system: LinearStochasticSystem
    K: np.ndarray | None
    deviation: np.ndarray
    initial: np.ndarray
    steps: int
    state_bounds: np.ndarray
    output_bounds: np.ndarray
    input_reach: np.ndarray
    abstract_inputs: Box
    invariant: InvariantBounds | None = None
    gain_choice: GainChoice | None = None

    def with_gain_choice(self, choice: GainChoice) -> ReachRelation:
        """This relation with the record of how its gain was chosen.

        Parameters
        ----------
        choice : GainChoice
        """
        return dataclasses.replace(self, gain_choice=choice)

    @property
    def unbounded(self) -> bool:
        """Whether the bounds hold at every step (an invariant error set), not only up to :attr:`steps`."""
        return self.invariant is not None

    def covers(self, horizon: int | None) -> bool:
        """Whether the bounds hold for a problem of ``horizon`` steps (``None``: unbounded).

        Parameters
        ----------
        horizon : int or None
        """
        return self.unbounded or (horizon is not None and horizon <= self.steps)

    def _at(self, per_step: np.ndarray, invariant: np.ndarray | None, t: int | None) -> np.ndarray:
        if t is None:  # every step (unbounded), else the last step (decisions past a horizon)
            return per_step[-1] if invariant is None else invariant
        t = as_int("t", t, minimum=0)
        if t <= self.steps:
            return per_step[t] if invariant is None else np.minimum(per_step[t], invariant)
        if invariant is None:
            raise InvalidValueError(f"the reach relation covers steps 0..{self.steps}, got step {t}")
        return invariant

    def label_margin(self, t: int | None) -> np.ndarray:
        """Half-widths of the output error box at step ``t``.

        Parameters
        ----------
        t : int or None
            ``0 <= t <= steps``, or any step of an :attr:`unbounded` relation; ``None``: a bound
            for every step (unbounded), else the last step's.
        """
        return self._at(self.output_bounds, None if self.invariant is None else self.invariant.output, t)

    def state_bound(self, t: int | None) -> np.ndarray:
        """Per-axis bound of ``|x - xhat|`` at step ``t`` (as :meth:`label_margin`).

        Parameters
        ----------
        t : int or None
        """
        return self._at(self.state_bounds, None if self.invariant is None else self.invariant.state, t)

    def __repr__(self) -> str:
        if self.invariant is not None:
            return (f"ReachRelation(unbounded, output margin at every step = "
                    f"{np.array2string(self.invariant.output, precision=4)})")
        last = np.array2string(self.output_bounds[-1], precision=4)
        return f"ReachRelation(steps={self.steps}, output margin at step {self.steps} = {last})"


@dataclass(frozen=True, eq=False)
class InvariantBounds:
    """Bounds of the tracking error at every step: supports of an invariant set ``F`` (rounded up).

    ``F = sum_{k >= 0} M^k W`` (the minimal robust positively invariant set of
    ``e+ = M e + s``, ``s`` in the box ``W``); each support is bounded as
    ``(1 - alpha_s)^-1 sum_{k<s} h_{M^k W}(v)`` with ``M^s W`` inside ``alpha_s W``, the best ``s``
    per direction (Rakovic et al. 2005).

    Attributes
    ----------
    state : ndarray, shape (n,)
        ``max |e_i|`` over ``F``.
    output : ndarray, shape (p,)
        ``max |(C e)_k|`` over ``F``: the label margins of every step.
    input : ndarray, shape (m,)
        ``max |(K e)_k|`` over ``F`` (zeros without K).
    box : ndarray, shape (n,)
        The half-widths of ``W`` (the deviation, or the initial box where that is larger).
    terms : int
        Largest ``s`` tried.
    alpha : float
        The smallest ``alpha_s`` found (``M^s W`` inside ``alpha_s W``).
    spectral_radius : float
        Of ``M`` (reported only).
    """

    state: np.ndarray
    output: np.ndarray
    input: np.ndarray
    box: np.ndarray
    terms: int
    alpha: float
    spectral_radius: float


def _support_bounds(V: np.ndarray, powers: np.ndarray, initial: np.ndarray, deviation: np.ndarray,
                    absolute: np.ndarray, perturbed: np.ndarray) -> np.ndarray:
    """``h_t(v) = |v M^t| initial + sum_{k<t} |v M^k| deviation`` for every row ``v`` of ``V``.

    ``powers`` are the computed powers of the computed ``M``; ``absolute`` those of ``|M|``;
    ``perturbed`` those of ``|M| + E``, ``E`` a bound on the rounding of ``M`` itself (the true
    ``|M^k|`` is at most ``|M|^k + ((|M| + E)^k - |M|^k)``, which is added).  The products and
    sums are rounded up by ``2 (n (t + 1) + 2) u`` times the same sum on ``|V| (|M| + E)^k``.
    A support that is 0 in exact arithmetic (a zero row, an axis without error) stays 0.
    """
    n_steps = powers.shape[0]
    n = V.shape[1]
    r = V.shape[0]
    absV = np.abs(V)
    rows = np.abs(np.einsum("rn,knm->krm", V, powers))  # |v M^k|, shape (steps+1, r, n)
    upper = np.einsum("rn,knm->krm", absV, perturbed)  # |v| (|M| + E)^k >= |v M^k| entrywise
    slack = upper - np.einsum("rn,knm->krm", absV, absolute)  # the rounding of M itself, >= 0

    def applied(terms: np.ndarray) -> np.ndarray:  # terms @ initial + sum_{k<t} terms_k @ deviation
        on_dev = np.concatenate([np.zeros((1, r)), np.cumsum(terms @ deviation, axis=0)[:-1]])
        return terms @ initial + on_dev

    exact, scale, extra = applied(rows), applied(upper), applied(np.maximum(slack, 0.0))
    t = np.arange(n_steps, dtype=float)[:, None]
    bound = exact + extra + 2.0 * (n * (t + 1.0) + 2.0) * UNIT_ROUNDOFF * scale
    return np.where(scale == 0.0, 0.0, np.nextafter(bound, np.inf))


def _closed_loop_matrix(system: LinearStochasticSystem, gain: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """``M = A + B K`` as computed and a bound ``E`` on its rounding (0 without a gain)."""
    A, B = np.asarray(system.A, float), np.asarray(system.B, float)
    if gain is None:
        return A, np.zeros_like(A)
    M = A + B @ gain
    E = np.nextafter(2.0 * (B.shape[1] + 2) * UNIT_ROUNDOFF * (np.abs(A) + np.abs(B) @ np.abs(gain)), np.inf)
    return M, E


def _matrix_powers(M: np.ndarray, steps: int) -> np.ndarray:
    out = np.empty((steps + 1,) + M.shape)
    out[0] = np.eye(M.shape[0])
    for k in range(1, steps + 1):
        out[k] = M @ out[k - 1]
    return out


#: Most terms ``s`` of the invariant bound's partial sum.
INVARIANT_MAX_TERMS = 5000
#: The partial sums stop once ``M^s W`` lies inside ``alpha W`` with ``alpha`` below this.
INVARIANT_ALPHA = 1e-9


def _contraction_powers(M: np.ndarray, E: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``M^k``, ``|M|^k`` and ``(|M| + E)^k`` for ``k = 0 .. s``, ``s`` the first power with
    ``M^s W`` inside ``INVARIANT_ALPHA W`` (estimated; the certified alphas are computed
    afterwards), at most :data:`INVARIANT_MAX_TERMS`."""
    n = M.shape[0]
    powers, absolute, perturbed = [np.eye(n)], [np.eye(n)], [np.eye(n)]
    A, P = np.abs(M), np.abs(M) + E
    positive = box > 0
    for _ in range(INVARIANT_MAX_TERMS):
        powers.append(M @ powers[-1])
        absolute.append(A @ absolute[-1])
        perturbed.append(P @ perturbed[-1])
        image = np.abs(powers[-1]) @ box
        if np.all(image[~positive] == 0) and np.all(image[positive] <= INVARIANT_ALPHA * box[positive]):
            break
        if not np.all(np.isfinite(perturbed[-1])):
            break
    return np.stack(powers), np.stack(absolute), np.stack(perturbed)


def invariant_bounds(M: np.ndarray, box: np.ndarray, rows: tuple[np.ndarray, ...],
                     error: np.ndarray | None = None) -> tuple[tuple[np.ndarray, ...], float, int]:
    """Per row ``v`` of each matrix in ``rows``: an upper bound of ``sum_{k>=0} |v M^k| box``.

    That is the support of ``F = sum_k M^k B(box)`` in the direction ``v``.  For every ``s`` with
    ``M^s W`` inside ``alpha_s W`` (``alpha_s < 1``, certified), ``h_F(v) <= S_s(v) / (1 - alpha_s)``
    with ``S_s(v) = sum_{k<s} |v M^k| box``; the smallest of these per row, every number rounded
    up; ``error`` bounds the rounding of ``M`` itself.  Returns ``(bounds per matrix, smallest
    alpha, terms)``.

    Raises
    ------
    InvalidValueError
        When no power of ``M`` up to :data:`INVARIANT_MAX_TERMS` contracts the box (``M`` is not
        Schur stable, or too slowly).
    """
    n = M.shape[0]
    powers, absolute, perturbed = _contraction_powers(M, np.zeros_like(M) if error is None else error, box)
    terms = powers.shape[0] - 1
    # certified |M^s| box per axis: the support of M^s W in the unit directions
    image = _support_bounds(np.eye(n), powers, box, np.zeros(n), absolute, perturbed)  # (terms + 1, n)
    positive = box > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(positive, image / np.where(positive, box, 1.0), np.where(image > 0, np.inf, 0.0))
    alpha = np.nextafter(ratio.max(axis=1), np.inf)  # (terms + 1,); alpha_0 = 1 (M^0 W = W)
    usable = alpha < 1.0
    if not np.any(usable):
        radius = float(np.max(np.abs(np.linalg.eigvals(M)), initial=0.0))
        why = ("it is not Schur stable" if radius >= 1.0 else
               f"no power up to {terms} maps the deviation box into a multiple below 1 of itself")
        raise InvalidValueError(f"the error dynamics A + B K (spectral radius {radius:.6g}) have no invariant "
                                f"error bound: {why}")
    factor = np.where(usable, np.nextafter(1.0 / np.nextafter(1.0 - alpha, 0.0), np.inf), np.inf)
    out = []
    for V in rows:
        partial = _support_bounds(np.asarray(V, dtype=float), powers, np.zeros(n), box, absolute, perturbed)  # S_s
        product = partial * np.where(usable, factor, 0.0)[:, None]
        candidates = np.where(usable[:, None], np.where(product == 0.0, 0.0, np.nextafter(product, np.inf)), np.inf)
        out.append(candidates.min(axis=0))
    return tuple(out), float(alpha[usable].min()), int(terms)


def _invariant(system, gain: np.ndarray | None, M: np.ndarray, E: np.ndarray, dev: np.ndarray,
               init: np.ndarray) -> InvariantBounds:
    box = np.maximum(dev, init)  # B(initial) inside W, so every E_t lies in sum_k M^k W
    rows = (np.eye(system.n), np.asarray(system.C, dtype=float), np.zeros((system.m, system.n)) if gain is None else gain)
    (state, output, reach), alpha, terms = invariant_bounds(M, box, rows, E)
    if gain is None:
        reach = np.zeros(system.m)
    radius = float(np.max(np.abs(np.linalg.eigvals(M)), initial=0.0))
    return InvariantBounds(readonly_array(state), readonly_array(output), readonly_array(reach), readonly_array(box),
                           terms, alpha, radius)


def reach_relation(system: LinearStochasticSystem, deviation, initial, *, steps: int | None,
                   K=None) -> ReachRelation:
    """The reach relation of a grid abstraction with per-step snap errors ``deviation``.

    Parameters
    ----------
    system : LinearStochasticSystem
    deviation : array_like, shape (n,)
        Per-axis bound of the snap error of one abstract step (``abstraction.deviation``).
    initial : array_like, shape (n,)
        Half-widths of the initial error (the grid's half cell ``abstraction.grid.h / 2``).
    steps : int or None
        Steps to cover (the horizon of the problem); ``None``: every step (unbounded
        specifications), by an invariant error set (:class:`InvariantBounds`).
    K : array_like, shape (m, n), optional
        Interface gain; its reach over every ``E_t`` is taken off the input box.

    Returns
    -------
    ReachRelation

    Raises
    ------
    InvalidValueError
        A negative or non-finite deviation or initial box, a negative ``steps``, or (unbounded)
        error dynamics ``A + B K`` without an invariant bound (not Schur stable).
    InputMarginError
        A K whose reach leaves no input margin (the message gives the reach and the half-widths).
    ShapeError
        A vector or K of the wrong shape.

    Examples
    --------
    >>> import numpy as np
    >>> from stochsynth import LinearStochasticSystem
    >>> sys1 = LinearStochasticSystem(A=[[0.5]], B=[[1.0]], Bw=[[0.1]], C=[[1.0]],
    ...                               states=([-1.0], [1.0]), inputs=([-1.0], [1.0]))
    >>> rel = reach_relation(sys1, [0.1], [0.05], steps=2)
    >>> np.round(rel.output_bounds[:, 0], 6).tolist()
    [0.05, 0.125, 0.1625]
    >>> round(float(reach_relation(sys1, [0.1], [0.05], steps=None).label_margin(None)[0]), 6)  # 0.1 / (1 - 0.5)
    0.2
    """
    if not isinstance(system, LinearStochasticSystem):
        raise InvalidValueError(f"system must be a LinearStochasticSystem, got {type(system).__name__}")
    n = system.n
    dev = as_vector("deviation", deviation, n)
    init = as_vector("initial", initial, n)
    for name, v in (("deviation", dev), ("initial", init)):
        if not np.all(np.isfinite(v)) or np.any(v < 0):
            raise InvalidValueError(f"{name} must be finite and >= 0 per axis, got {v.tolist()}")
    unbounded = steps is None
    steps = 0 if unbounded else as_int("steps", steps, minimum=0, expected="a number of steps (an integer >= 0) or None")
    gain = None if K is None else as_matrix("K", K, (system.m, n))
    M, E = _closed_loop_matrix(system, gain)
    invariant = _invariant(system, gain, M, E, dev, init) if unbounded else None
    powers = _matrix_powers(M, steps)
    absolute = _matrix_powers(np.abs(M), steps)
    perturbed = _matrix_powers(np.abs(M) + E, steps)
    state = _support_bounds(np.eye(n), powers, init, dev, absolute, perturbed)
    output = _support_bounds(np.asarray(system.C, float), powers, init, dev, absolute, perturbed)
    if gain is None:
        reach = np.zeros(system.m)
    else:
        reach = _support_bounds(gain, powers, init, dev, absolute, perturbed).max(axis=0)
        if invariant is not None:
            reach = np.maximum(reach, invariant.input)
    box = _input_box(system.inputs, reach)
    return ReachRelation(system, None if gain is None else readonly_array(gain), readonly_array(dev),
                         readonly_array(init), steps, readonly_array(state), readonly_array(output),
                         readonly_array(reach), box, invariant)


def _input_box(inputs: Box, reach: np.ndarray) -> Box:
    if not np.any(reach > 0):
        return inputs
    return box_left_to_uhat(inputs, reach, reach, "the reach relation's error sets")

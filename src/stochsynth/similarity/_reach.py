"""The reach relation: delta = 0 and a tracking-error set that grows step by step.

With the abstract noise equal to the real one (no shift), ``e = x - xhat`` moves as
``e+ = (A + B K) e + s`` with ``|s_i| <= deviation_i`` (the kernel's snap errors), so from
``|e_0| <= initial`` the error lies in the zonotope
``E_t = M^t B(initial) + sum_{k<t} M^k B(deviation)``, ``M = A + B K``.  Labels at step ``t`` use
its bounding box in output space; no probability is lost.  Theory: ``docs/theory/reach_relation.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import as_int, as_matrix, as_vector, readonly_array
from ..errors import InvalidValueError
from ..model._system import Box, LinearStochasticSystem
from ._interface import box_left_to_uhat
from ._verify import UNIT_ROUNDOFF

__all__ = ["ReachRelation", "reach_relation"]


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
        Number of steps the bounds cover (at least the problem's horizon).
    state_bounds : ndarray, shape (steps + 1, n)
        ``max |e_t,i|`` over ``E_t``.
    output_bounds : ndarray, shape (steps + 1, p)
        ``max |(C e_t)_k|`` over ``E_t``: the label margins of step ``t``.
    input_reach : ndarray, shape (m,)
        ``max_t max |(K e_t)_k|`` (zeros without K).
    abstract_inputs : Box
        The input box left to ``uhat`` so that ``uhat + K e`` stays in U.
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

    def label_margin(self, t: int) -> np.ndarray:
        """Half-widths of the output error box at step ``t`` (``0 <= t <= steps``).

        Parameters
        ----------
        t : int
        """
        t = as_int("t", t, minimum=0)
        if t > self.steps:
            raise InvalidValueError(f"the reach relation covers steps 0..{self.steps}, got step {t}")
        return self.output_bounds[t]

    def __repr__(self) -> str:
        last = np.array2string(self.output_bounds[-1], precision=4)
        return f"ReachRelation(steps={self.steps}, output margin at step {self.steps} = {last})"


def _support_bounds(V: np.ndarray, powers: np.ndarray, initial: np.ndarray, deviation: np.ndarray,
                    absolute: np.ndarray) -> np.ndarray:
    """``h_t(v) = |v M^t| initial + sum_{k<t} |v M^k| deviation`` for every row ``v`` of ``V``.

    Rounded up by ``2 (n (t + 1) + 2) u`` times the same sum on the entrywise absolute values
    (``|V| |M|^k``), which bounds the round-off of the products and sums.
    """
    n_steps = powers.shape[0]
    n = V.shape[1]
    rows = np.abs(np.einsum("rn,knm->krm", V, powers))  # |v M^k|, shape (steps+1, r, n)
    upper = np.einsum("rn,knm->krm", np.abs(V), absolute)  # |v| |M|^k >= |v M^k| entrywise
    on_dev = np.concatenate([np.zeros((1, V.shape[0])), np.cumsum(rows @ deviation, axis=0)[:-1]])
    on_dev_abs = np.concatenate([np.zeros((1, V.shape[0])), np.cumsum(upper @ deviation, axis=0)[:-1]])
    exact = rows @ initial + on_dev
    scale = upper @ initial + on_dev_abs
    t = np.arange(n_steps, dtype=float)[:, None]
    bound = exact + 2.0 * (n * (t + 1.0) + 2.0) * UNIT_ROUNDOFF * scale
    return np.nextafter(bound, np.inf)


def _matrix_powers(M: np.ndarray, steps: int) -> np.ndarray:
    out = np.empty((steps + 1,) + M.shape)
    out[0] = np.eye(M.shape[0])
    for k in range(1, steps + 1):
        out[k] = M @ out[k - 1]
    return out


def reach_relation(system: LinearStochasticSystem, deviation, initial, *, steps: int, K=None) -> ReachRelation:
    """The reach relation of a grid abstraction with per-step snap errors ``deviation``.

    Parameters
    ----------
    system : LinearStochasticSystem
    deviation : array_like, shape (n,)
        Per-axis bound of the snap error of one abstract step (``abstraction.deviation``).
    initial : array_like, shape (n,)
        Half-widths of the initial error (the grid's half cell ``abstraction.grid.h / 2``).
    steps : int
        Steps to cover (the horizon of the problem).
    K : array_like, shape (m, n), optional
        Interface gain; its reach over every ``E_t`` is taken off the input box.

    Returns
    -------
    ReachRelation

    Raises
    ------
    InvalidValueError
        A negative or non-finite deviation or initial box, or a negative ``steps``.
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
    """
    if not isinstance(system, LinearStochasticSystem):
        raise InvalidValueError(f"system must be a LinearStochasticSystem, got {type(system).__name__}")
    n = system.n
    dev = as_vector("deviation", deviation, n)
    init = as_vector("initial", initial, n)
    for name, v in (("deviation", dev), ("initial", init)):
        if not np.all(np.isfinite(v)) or np.any(v < 0):
            raise InvalidValueError(f"{name} must be finite and >= 0 per axis, got {v.tolist()}")
    steps = as_int("steps", steps, minimum=0)
    A, B = np.asarray(system.A, float), np.asarray(system.B, float)
    gain = None if K is None else as_matrix("K", K, (system.m, n))
    M = A if gain is None else A + B @ gain
    powers = _matrix_powers(M, steps)
    absolute = _matrix_powers(np.abs(M), steps)
    state = _support_bounds(np.eye(n), powers, init, dev, absolute)
    output = _support_bounds(np.asarray(system.C, float), powers, init, dev, absolute)
    if gain is None:
        reach = np.zeros(system.m)
    else:
        reach = _support_bounds(gain, powers, init, dev, absolute).max(axis=0)
    box = _input_box(system.inputs, reach)
    return ReachRelation(system, None if gain is None else readonly_array(gain), readonly_array(dev),
                         readonly_array(init), steps, readonly_array(state), readonly_array(output),
                         readonly_array(reach), box)


def _input_box(inputs: Box, reach: np.ndarray) -> Box:
    if not np.any(reach > 0):
        return inputs
    return box_left_to_uhat(inputs, reach, reach, "the reach relation's error sets")

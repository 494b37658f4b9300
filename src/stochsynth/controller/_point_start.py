"""The closed loop of a point start: the exact first input, then the sub-problem's controller."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InvalidValueError, ShapeError
from ..synthesis import PointStart
from ._controller import RefinedController
from ._grid_mode import RELATION_TOLERANCE
from ._online import OnlineStepping
from ._state import LoopState

if TYPE_CHECKING:
    from ..synthesis import Certification, PointStart

__all__ = ["PointStartController", "PointStartState"]


@dataclass(eq=False)
class PointStartState:
    """Memory of :class:`PointStartController`: its own until ``x1``, then the inner controller's.

    Attributes
    ----------
    bound : ndarray of float
        The point-start bound per run.
    first_q : int
        ``q0'``, the DFA state of every run at ``t = 0``.
    first_input : ndarray, shape (runs, m)
        The input of each run at ``t = 0`` (that of its own start).
    inner : LoopState or None
        The sub-problem controller's memory, from ``t = 1`` on.
    """

    bound: np.ndarray
    first_q: int
    first_input: np.ndarray
    inner: LoopState | None = None

    @property
    def q(self) -> np.ndarray:
        """DFA state per run (``q0'`` at ``t = 0``, then the inner controller's)."""
        return np.full(self.runs, self.first_q, np.int64) if self.inner is None else self.inner.q

    @property
    def violations(self) -> np.ndarray:
        """Steps per run at which the inner relation was lost (none at the exact first step)."""
        return np.zeros(self.runs, np.int64) if self.inner is None else self.inner.violations

    @property
    def first_violation(self) -> np.ndarray:
        """Time index of the first loss per run, -1 if none."""
        if self.inner is None:
            return np.full(self.runs, -1, np.int64)
        inner = self.inner.first_violation
        return np.where(inner >= 0, inner + 1, -1)  # the inner clock starts at t = 1

    @property
    def runs(self) -> int:
        """Number of runs."""
        return int(self.bound.shape[0])


class PointStartController(OnlineStepping):
    """Apply a :class:`~stochsynth.synthesis.PointStart`'s input at ``t = 0``, then from ``x1``
    the sub-problem's :class:`RefinedController` (its time ``t - 1``).

    The inner controller starts at ``x1`` in the cell containing it, with the DFA state
    ``tau(q0', L(C x1))``; the DFA indices are those of the whole problem's DFA (the
    sub-problem's is the same automaton re-rooted).

    Parameters
    ----------
    start : PointStart
        The result of a point start (:func:`stochsynth.synthesis.point_start`).
    relation_tolerance : float
        Passed to the inner :class:`RefinedController` (reporting only).

    Notes
    -----
    The protocol of :func:`stochsynth.simulate`: ``state = c.start(x0)``; per step
    ``u = c.control(state, idx, t, x)``, then ``c.observe(state, idx, t, x, u, x_next, rng=rng)``.
    A run may start at any ``x0`` whose first label leads to the sub-problem's initial DFA state;
    its first input and bound are those of :meth:`PointStart.at` for that ``x0``.
    """

    def __init__(self, start: PointStart, *, relation_tolerance: float = RELATION_TOLERANCE):

        if not isinstance(start, PointStart):
            raise InvalidValueError(f"start must be a PointStart (stochsynth.synthesis.point_start), "
                                    f"got {type(start).__name__}")
        self.point = start
        self.inner = RefinedController(start.sub_result, relation_tolerance=relation_tolerance)
        self.system = start.sub_result.problem.system
        self.dfa = start.sub_result.dfa
        inputs = self.system.inputs
        self._idle_input = 0.5 * (np.asarray(inputs.lower, float) + np.asarray(inputs.upper, float))

    @property
    def certification(self) -> Certification:
        """Whether the bound of :meth:`start` is certified (the sub-problem's certification)."""
        return self.point.certification

    def _bound(self, x: np.ndarray) -> float:
        return self.point.probability(x)

    def _single_run(self, x0: np.ndarray, rng: np.random.Generator) -> _PointStartRun:
        return _PointStartRun(self, x0, rng)

    def start(self, x0, *, rng: np.random.Generator | None = None) -> PointStartState:
        """Memory for runs starting at ``x0`` (shape ``(runs, n)`` or ``(n,)``).

        Parameters
        ----------
        x0 : array_like
            Starts whose first label leads to the sub-problem's initial DFA state.
        rng : numpy.random.Generator, optional
            Unused; accepted for the simulation protocol.

        Raises
        ------
        ShapeError, InvalidValueError
            Rows of the wrong length, or a start whose first label leads to another DFA state.
        """
        x = np.atleast_2d(np.asarray(x0, dtype=float))
        n = self.system.n
        if x.ndim != 2 or x.shape[1] != n:
            raise ShapeError(f"x0 must have shape (runs, {n}) or ({n},), got shape {x.shape}")
        runs = x.shape[0]
        bound = np.empty(runs)
        first_input = np.empty((runs, self.system.m))
        unique, inverse = np.unique(x, axis=0, return_inverse=True)
        for k, point in enumerate(unique):
            start = self.point.at(point)
            mine = np.asarray(inverse).reshape(-1) == k
            bound[mine] = start.bound
            first_input[mine] = self._idle_input if start.u is None else start.u
        return PointStartState(bound=bound, first_q=int(self.point.q), first_input=first_input)

    def control(self, state: PointStartState, idx, t: int, x) -> np.ndarray:
        """Inputs ``(len(idx), m)``: the point start's at ``t = 0``, the inner controller's after.

        Parameters
        ----------
        state : PointStartState
        idx : array_like of int
        t : int
        x : ndarray, shape (len(idx), n)
        """
        idx = np.asarray(idx, dtype=np.int64)
        if t == 0:
            return state.first_input[idx].copy()
        if state.inner is None:
            raise InvalidValueError("the point-start controller must observe the first step before t = 1")
        return self.inner.control(state.inner, idx, t - 1, x)

    def observe(self, state: PointStartState, idx, t: int, x, u, x_next, *, rng: np.random.Generator) -> None:
        """After the first step, start the inner controller at ``x1``; later, pass the step on.

        Parameters
        ----------
        state : PointStartState
        idx : array_like of int
        t : int
        x, u, x_next : ndarray
        rng : numpy.random.Generator
        """
        idx = np.asarray(idx, dtype=np.int64)
        x_next = np.asarray(x_next, dtype=float)
        if t == 0:
            if idx.size == 0:
                return
            first = np.repeat(x_next[:1], state.runs, axis=0)  # runs not stepped (decided) get a placeholder
            first[idx] = x_next
            state.inner = self.inner.start(first)
            return
        if state.inner is None:
            raise InvalidValueError("the point-start controller must observe the first step before t = 1")
        self.inner.observe(state.inner, idx, t - 1, x, u, x_next, rng=rng)

    def diagnostics(self, state: PointStartState) -> dict:
        """The inner controller's counters, plus ``point_start_inputs`` (the distinct first inputs).

        Parameters
        ----------
        state : PointStartState
        """
        out = {} if state.inner is None else self.inner.diagnostics(state.inner)
        out["point_start_inputs"] = np.unique(state.first_input, axis=0)
        return out


class _PointStartRun:
    """One online run of a point start: its first input, then the inner controller's own run from ``x1``."""

    def __init__(self, controller: PointStartController, x0: np.ndarray, rng: np.random.Generator):
        self._controller = controller
        self._rng = rng
        self._first = controller.start(x0[None, :])
        self._inner = None

    @property
    def q(self) -> int:
        """The DFA state after the last measured state."""
        return self._first.first_q if self._inner is None else self._inner.q

    def control(self, t: int, x: np.ndarray) -> np.ndarray:
        """The input ``(1, m)`` at time ``t`` in the state ``x`` ``(1, n)``."""
        if t == 0:
            return self._first.first_input.copy()
        assert self._inner is not None  # observed at t = 0
        return self._inner.control(t - 1, x)

    def observe(self, t: int, x: np.ndarray, u: np.ndarray, x_next: np.ndarray) -> None:
        """Start the inner run at ``x1`` after the first step; later, pass the step on."""
        if t == 0:
            self._inner = self._controller.inner._single_run(x_next[0], self._rng)
            return
        assert self._inner is not None  # observed at t = 0
        self._inner.observe(t - 1, x, u, x_next)

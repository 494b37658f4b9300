"""Policies on the product of the layers with the DFA: stationary or time-varying.

A :class:`Decisions` holds what the controller does in every abstract state at one time: the
grid input and next layer (eq:Tmu-epsdel), the grid -> waypoint switch (eq:V_switch2), the edge
followed from a waypoint (eq:Bel_PRM) and the waypoint -> grid switch (eq:V_switch1).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from ..errors import InvalidValueError

__all__ = ["Decisions", "Policy", "StationaryPolicy", "TimeVaryingPolicy"]


@dataclass(frozen=True, eq=False)
class Decisions:
    """Decisions of every abstract state at one time (``None`` for a layer kind that is absent).

    Attributes
    ----------
    grid_input : ndarray of int, shape (NR, n_states, N) or None
        Index into the abstraction's input points.
    grid_layer : ndarray of int, shape (NR, n_states, N) or None
        Layer ``j`` of the switching action ``s_ij``.
    grid_to_waypoint : ndarray of int, shape (NR, n_states, N) or None
        Waypoint to switch to before acting (-1: stay in the grid).
    waypoint_edge : ndarray of int, shape (n_states, W) or None
        Edge followed from the waypoint (-1: none, the value is 0).
    waypoint_to_grid : ndarray of int, shape (n_states, W) or None
        Grid layer to switch to at the waypoint (-1: follow ``waypoint_edge``).
    """

    grid_input: np.ndarray | None = None
    grid_layer: np.ndarray | None = None
    grid_to_waypoint: np.ndarray | None = None
    waypoint_edge: np.ndarray | None = None
    waypoint_to_grid: np.ndarray | None = None

    def __post_init__(self):
        for f in fields(self):
            a = getattr(self, f.name)
            if a is not None:
                a = np.asarray(a)
                if a.flags.writeable:
                    a = a.copy()
                    a.setflags(write=False)
                object.__setattr__(self, f.name, a)

    @classmethod
    def _adopt(cls, **arrays: np.ndarray | None) -> Decisions:
        """Decisions made of arrays built for them alone: frozen in place instead of copied."""
        for a in arrays.values():
            if a is not None:
                a.setflags(write=False)
        return cls(**arrays)

    def _map(self, fn) -> Decisions:
        return Decisions(**{f.name: (None if getattr(self, f.name) is None else fn(getattr(self, f.name)))
                            for f in fields(self)})


@dataclass(frozen=True, eq=False)
class StationaryPolicy:
    """The same decisions at every time (unbounded horizon).

    Attributes
    ----------
    decisions : Decisions
    """

    decisions: Decisions

    @property
    def horizon(self) -> None:
        """``None``: no horizon."""
        return None

    def at(self, t: int) -> Decisions:
        """The decisions at time ``t`` (the same for every ``t``).

        Parameters
        ----------
        t : int
            Time step.
        """
        return self.decisions


@dataclass(frozen=True, eq=False)
class TimeVaryingPolicy:
    """Decisions per time step ``t = 0 .. horizon - 1`` (``horizon - t`` steps to go).

    Attributes
    ----------
    by_step : Decisions
        Arrays with a leading time axis of length ``horizon``.
    horizon : int
    after : Decisions
        Used from ``t = horizon`` on (the one-step-to-go decisions; nothing is certified then).
    """

    by_step: Decisions
    horizon: int
    after: Decisions

    def at(self, t: int) -> Decisions:
        """The decisions at time ``t``; from the horizon on, :attr:`after`.

        Parameters
        ----------
        t : int
            Time step, ``>= 0``.
        """
        if t < 0:
            raise InvalidValueError(f"time t must be >= 0, got {t}")
        if t >= self.horizon:
            return self.after
        k = int(t)
        return self.by_step._map(lambda a: a[k])


Policy = StationaryPolicy | TimeVaryingPolicy

"""Memory of the refined controller: shared per-run arrays and one small dataclass per mode."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from ..synthesis import Start

__all__ = [
    "ControlMode",
    "GridMemory",
    "GridStats",
    "LoopState",
    "SwitchStats",
    "WaypointMemory",
    "WaypointStats",
]

GRID_MODE, WAYPOINT_MODE = 0, 1


@dataclass(eq=False)
class GridMemory:
    """Grid mode, per run: abstract cell and layer, the input and next layer chosen this step."""

    cell: np.ndarray
    layer: np.ndarray
    u_index: np.ndarray
    next_layer: np.ndarray

    @classmethod
    def empty(cls, runs: int) -> GridMemory:
        z = np.zeros(runs, np.int64)
        return cls(z.copy(), z.copy(), z.copy(), z.copy())


@dataclass(eq=False)
class GridStats:
    """Grid mode counters per switch ``(i, j)`` over steps that start from a related pair."""

    transitions: np.ndarray
    relation_losses: np.ndarray
    coupled: np.ndarray
    sink_exits: np.ndarray
    losses_while_coupled: int = 0
    max_shift_ratio: float = 0.0
    inputs_outside_U: int = 0

    @classmethod
    def empty(cls, nr: int) -> GridStats:
        z = np.zeros((nr, nr), np.int64)
        return cls(z.copy(), z.copy(), z.copy(), z.copy())


@dataclass(eq=False)
class WaypointMemory:
    """Waypoint mode, per run: current waypoint, edge followed (-1: none), steps done on it."""

    node: np.ndarray
    edge: np.ndarray
    step: np.ndarray

    @classmethod
    def empty(cls, runs: int) -> WaypointMemory:
        return cls(np.zeros(runs, np.int64), np.full(runs, -1, np.int64), np.zeros(runs, np.int64))


@dataclass(eq=False)
class WaypointStats:
    """Waypoint mode counters: tube steps from inside the tube, and exits."""

    tube_steps: int = 0
    tube_exits: int = 0


@dataclass(eq=False)
class SwitchStats:
    """Heterogeneous switching counters."""

    switches_to_waypoint: int = 0
    switches_to_grid: int = 0
    switch_relation_failures: int = 0


@dataclass(eq=False)
class LoopState:
    """Memory of the refined controller, one entry per run (arrays of length ``runs``).

    Attributes
    ----------
    q : ndarray of int64
        DFA state (after reading the label of the current true output).
    mode : ndarray of int8
        0: grid mode, 1: waypoint mode.
    bound : ndarray of float
        Lower bound at the initial state of the run (eq:R).
    guaranteed : ndarray of bool
        The relation (or tube) held at every step so far.
    related : ndarray of bool
        The current pair is in the relation of the current layer (or in the current tube).
    violations : ndarray of int64
        Steps at which the relation was lost.
    first_violation : ndarray of int64
        Time index ``t + 1`` of the first loss, -1 if none.
    switched : ndarray of bool
        A switch between layer kinds happened since the last step.
    grid, waypoint : GridMemory or WaypointMemory or None
    grid_stats, waypoint_stats, switch_stats : counters or None
    """

    q: np.ndarray
    mode: np.ndarray
    bound: np.ndarray
    guaranteed: np.ndarray
    related: np.ndarray
    violations: np.ndarray
    first_violation: np.ndarray
    switched: np.ndarray
    grid: GridMemory | None = None
    waypoint: WaypointMemory | None = None
    grid_stats: GridStats | None = None
    waypoint_stats: WaypointStats | None = None
    switch_stats: SwitchStats | None = field(default=None)

    @classmethod
    def empty(cls, runs: int) -> LoopState:
        """Memory of ``runs`` runs before any mode allocates its part.

        Parameters
        ----------
        runs : int
            Number of runs.
        """
        return cls(
            q=np.zeros(runs, np.int64), mode=np.zeros(runs, np.int8), bound=np.zeros(runs),
            guaranteed=np.ones(runs, bool), related=np.zeros(runs, bool),
            violations=np.zeros(runs, np.int64), first_violation=np.full(runs, -1, np.int64),
            switched=np.zeros(runs, bool),
        )

    @property
    def runs(self) -> int:
        """Number of runs."""
        return int(self.q.shape[0])

    def record_loss(self, runs: np.ndarray, t: int) -> None:
        """Mark ``runs`` as having left their relation at step ``t``.

        Parameters
        ----------
        runs : ndarray of int
            Indices of the runs.
        t : int
            Time of the step ``t -> t + 1`` at which the relation (or tube) was lost.
        """
        self.violations[runs] += 1
        self.first_violation[runs] = np.where(self.first_violation[runs] < 0, t + 1, self.first_violation[runs])
        self.guaranteed[runs] = False


class ControlMode(Protocol):
    """A mode of the refined controller; every method is vectorised over the runs ``idx``.

    A protocol (:class:`GridMode` and :class:`WaypointMode` implement it); it is not
    instantiated itself.

    Parameters
    ----------
    *args, **kwargs
        None: the implementations define their own constructors.

    Attributes
    ----------
    name : str
        ``"grid"`` or ``"waypoint"``.
    """

    name: str

    def allocate(self, state: LoopState) -> None:
        """Create this mode's memory and counters on ``state``.

        Parameters
        ----------
        state : LoopState
        """
        ...

    def begin(self, state: LoopState, idx: np.ndarray, x: np.ndarray, t: int, *, start: Start | None) -> None:
        """Put the runs ``idx`` (at states ``x``) into this mode at time ``t``.

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int
            The runs.
        x : ndarray, shape (len(idx), n)
            Their states.
        t : int
            Time step.
        start : Start or None
            Where :meth:`SynthesisResult.start` put them (``None``: choose from ``x``).
        """
        ...

    def control(self, state: LoopState, idx: np.ndarray, t: int, x: np.ndarray) -> np.ndarray:
        """Inputs ``(len(idx), m)`` at time ``t``.

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int
            The runs in this mode.
        t : int
            Time step.
        x : ndarray, shape (len(idx), n)
            Their states.
        """
        ...

    def advance(self, state: LoopState, idx: np.ndarray, t: int, x: np.ndarray, u: np.ndarray,
                x_next: np.ndarray, q_next: np.ndarray, *, rng: np.random.Generator) -> None:
        """Update the memory after the step ``x -> x_next`` (``q_next`` already read).

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int
            The runs in this mode.
        t : int
            Time of the step.
        x, u, x_next : ndarray
            States, inputs and successor states of the runs.
        q_next : ndarray of int
            DFA states after reading the label of ``C x_next``.
        rng : numpy.random.Generator
            Draws of the coupling kernel.
        """
        ...

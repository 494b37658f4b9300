"""Switches between the grid mode and the waypoint mode (Def. 6.1, eq:V_switch1, eq:V_switch2).

Before the inputs of a step are computed, runs switch as the policy at that time says:
waypoint -> grid for runs standing at a waypoint (start, or arrival), then grid -> waypoint for
the runs that did not switch since their last step; so a run switches at most once between two
steps, and every switch is followed by a real step of the target mode, as in the values.
"""

from __future__ import annotations

import numpy as np

from ._grid_mode import GridMode
from ._state import GRID_MODE, WAYPOINT_MODE, LoopState, SwitchStats
from ._waypoint_mode import WaypointMode

__all__ = ["HeterogeneousSwitching"]


class HeterogeneousSwitching:
    """The switching rule of a heterogeneous policy.

    Parameters
    ----------
    policy : StationaryPolicy or TimeVaryingPolicy
        With ``grid_to_waypoint`` and ``waypoint_to_grid`` decisions.
    grid_mode : GridMode
    waypoint_mode : WaypointMode
    """

    def __init__(self, policy, grid_mode: GridMode, waypoint_mode: WaypointMode):
        self.policy = policy
        self.grid_mode, self.waypoint_mode = grid_mode, waypoint_mode

    def allocate(self, state: LoopState) -> None:
        """Create the switching counters on ``state``.

        Parameters
        ----------
        state : LoopState
        """
        state.switch_stats = SwitchStats()

    def before_control(self, state: LoopState, idx: np.ndarray, t: int, x: np.ndarray) -> None:
        """Switch the runs ``idx`` at states ``x`` (time ``t``) whose policy asks for it.

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int
            The runs.
        t : int
            Time step (selects the decisions of a time-varying policy).
        x : ndarray, shape (len(idx), n)
            Their states.
        """
        decisions = self.policy.at(t)
        assert decisions.waypoint_to_grid is not None and decisions.grid_to_waypoint is not None  # heterogeneous
        self._waypoint_to_grid(state, idx, t, x, decisions.waypoint_to_grid)
        self._grid_to_waypoint(state, idx, t, x, decisions.grid_to_waypoint)

    def after_step(self, state: LoopState, idx: np.ndarray) -> None:
        """Allow the runs ``idx`` to switch again (a real step was made).

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int
            The runs.
        """
        state.switched[idx] = False

    @staticmethod
    def _stats(state: LoopState) -> SwitchStats:
        assert state.switch_stats is not None  # set by allocate() before any run begins
        return state.switch_stats

    def _waypoint_to_grid(self, state, idx, t, x, table) -> None:
        mem, _ = self.waypoint_mode.memory(state)
        ready = (state.mode[idx] == WAYPOINT_MODE) & ~state.switched[idx] & (mem.step[idx] == 0)
        layer = np.full(idx.shape, -1, dtype=np.int64)
        if ready.any():  # read only the runs at a waypoint (a roadmap may have none: the table is empty)
            at = idx[ready]
            layer[ready] = np.asarray(table[state.q[at], mem.node[at]], dtype=np.int64)
        go = layer >= 0
        if not go.any():
            return
        runs, xs = idx[go], x[go]
        holds = self.grid_mode.enter(state, runs, xs, layer[go])
        self._count_failures(state, runs, holds)
        state.mode[runs] = GRID_MODE
        state.switched[runs] = True
        self._stats(state).switches_to_grid += int(runs.size)

    def _grid_to_waypoint(self, state, idx, t, x, table) -> None:
        mem, _ = self.grid_mode.memory(state)
        ready = (state.mode[idx] == GRID_MODE) & ~state.switched[idx]
        w = np.where(ready, np.asarray(table[mem.layer[idx], state.q[idx], mem.cell[idx]], dtype=np.int64), -1)
        go = w >= 0
        if not go.any():
            return
        runs, xs = idx[go], x[go]
        holds = self.waypoint_mode.enter(state, runs, xs, w[go], t)
        self._count_failures(state, runs, holds)
        state.mode[runs] = WAYPOINT_MODE
        state.switched[runs] = True
        self._stats(state).switches_to_waypoint += int(runs.size)

    @staticmethod
    def _count_failures(state: LoopState, runs: np.ndarray, holds: np.ndarray) -> None:
        """A related run whose switch target does not contain it is counted (not re-anchored)."""
        failed = state.related[runs] & ~holds
        HeterogeneousSwitching._stats(state).switch_relation_failures += int(np.count_nonzero(failed))
        state.related[runs] &= holds

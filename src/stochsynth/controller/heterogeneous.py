"""Switching between the grid and waypoint modes of a heterogeneous controller (section 6).

A :class:`~stochsynth.synthesis.HeterogeneousResult` stores, besides the grid policy and the
waypoints' best edges, two switching tables:

* ``grid_to_waypoint[i, q, xhat] = w >= 0``: before acting at the grid state ``(xhat, q, i)``,
  switch to waypoint ``w`` and follow ``best_edge[q, w]`` (Def. 6.1.1: ``R_i(xhat)`` lies in
  ``E(x_w)``, so a related ``x`` lies in the tube's start);
* ``waypoint_to_grid[q, w] = i >= 0``: at waypoint ``w`` (on arrival, or at the start), switch
  to grid layer ``i`` with ``xhat = Pi(x)`` (Def. 6.1.2: ``E(x_w)`` lies in the gridded box and
  ``||x - Pi(x)||_D <= eps_i`` for every ``x`` there).

Switches take no time and do not move the DFA.  The values of ``synthesize_heterogeneous``
assume that every switch is followed by a real step of the target layer, so a run switches at
most once between two steps: a run that has just switched into the grid takes the grid step
even where ``grid_to_waypoint`` would send it back (and vice versa).

A switch of a related run whose new pair is not related (impossible by construction, up to the
nominal paths' end-point tolerance) is reported as a loss (``switch_relation_failures``).
"""

from __future__ import annotations

import numpy as np

from ..errors import InvalidValueError

__all__ = ["HeterogeneousSwitching", "GRID_MODE", "WAYPOINT_MODE"]

#: Mode indices of a heterogeneous controller (``LoopState.mode``).
GRID_MODE, WAYPOINT_MODE = 0, 1


class HeterogeneousSwitching:
    """Start rule (eq:R_hetero) and switches between a :class:`GridMode` and a :class:`WaypointMode`.

    Parameters
    ----------
    result : HeterogeneousResult
    grid_mode : GridMode
        Built on ``result.grid`` (certified values).
    waypoint_mode : WaypointMode
        Built on ``result.certified_waypoint`` (same best edges as ``result.waypoint``).
    """

    def __init__(self, result, grid_mode, waypoint_mode):
        n_states, n_w = np.asarray(result.waypoint_to_grid).shape
        if result.roadmap.n_waypoints != n_w or np.asarray(result.grid_to_waypoint).shape[1] != n_states:
            raise InvalidValueError("the heterogeneous result's switching tables do not match its roadmap and DFA")
        self.result = result
        self.grid_mode, self.waypoint_mode = grid_mode, waypoint_mode
        self.grid_to_waypoint = np.asarray(result.grid_to_waypoint, dtype=np.int64)
        self.waypoint_to_grid = np.asarray(result.waypoint_to_grid, dtype=np.int64)

    # -- protocol of RefinedController ------------------------------------------------------

    def allocate(self, runs: int) -> dict:
        return {"switched": np.zeros(runs, bool)}

    def allocate_stats(self) -> dict:
        return {"switches_to_waypoint": 0, "switches_to_grid": 0, "switch_relation_failures": 0}

    def start(self, state, idx: np.ndarray, x0: np.ndarray, dfa_state: int | None) -> None:
        """eq:R_hetero: the grid start (best related cell and layer) or the best containing waypoint.

        Both modes are initialised; each run keeps the one with the larger certified bound (on
        ties the grid, unless only the waypoint layer covers ``x0``).  No switch is made here: the
        first ``before_control`` may switch once.
        """
        self.waypoint_mode.start(state, idx, x0, dfa_state)
        saved = (state.bound[idx].copy(), state.guaranteed[idx].copy(), state.related[idx].copy())
        self.grid_mode.start(state, idx, x0, dfa_state)
        bound_w, covered_w = saved[0], saved[2]
        use_wp = (bound_w > state.bound[idx]) | ((bound_w == state.bound[idx]) & covered_w & ~state.related[idx])
        runs = idx[use_wp]
        state.bound[runs], state.guaranteed[runs], state.related[runs] = (a[use_wp] for a in saved)
        state.mode[idx] = np.where(use_wp, WAYPOINT_MODE, GRID_MODE)
        state.data["switched"][idx] = False

    def before_control(self, state, idx: np.ndarray, t: int, x: np.ndarray) -> None:
        """Switch the runs ``idx`` (at states ``x``, time ``t``) whose policy asks for it.

        Waypoint -> grid first, then grid -> waypoint for the runs that did not switch since
        their last step: a run switches at most once between two steps.
        """
        self._waypoint_to_grid(state, idx, t, x)
        self._grid_to_waypoint(state, idx, t, x)

    def after_step(self, state, idx: np.ndarray) -> None:
        state.data["switched"][idx] = False

    # -- switches -------------------------------------------------------------------------------

    def _waypoint_to_grid(self, state, idx, t, x) -> None:
        data = state.data
        at_waypoint = (state.mode[idx] == WAYPOINT_MODE) & ~data["switched"][idx] & (data["wp_step"][idx] == 0)
        layer = np.where(at_waypoint, self.waypoint_to_grid[state.q[idx], data["wp_node"][idx]], -1)
        go = layer >= 0
        if not go.any():
            return
        runs, xs, layer = idx[go], x[go], layer[go]
        grid = self.grid_mode
        cells = np.asarray(grid.grid.project(xs), dtype=np.int64)
        in_grid = cells < grid.grid.n_cells
        cells = np.where(in_grid, cells, grid._nearest_cells(xs))
        holds = in_grid & grid._in_relation(xs - grid.centres[cells], layer)
        self._report(state, runs, state.related[runs] & ~holds, t)
        state.related[runs] &= holds
        data["cell"][runs] = cells
        data["layer"][runs] = layer
        state.mode[runs] = GRID_MODE
        data["switched"][runs] = True
        state.stats["switches_to_grid"] += int(runs.size)

    def _grid_to_waypoint(self, state, idx, t, x) -> None:
        data = state.data
        in_grid = (state.mode[idx] == GRID_MODE) & ~data["switched"][idx]
        cell, layer = data["cell"][idx], data["layer"][idx]
        w = np.where(in_grid, self.grid_to_waypoint[layer, state.q[idx], cell], -1)
        go = w >= 0
        if not go.any():
            return
        runs, xs, w = idx[go], x[go], w[go]
        wp = self.waypoint_mode
        holds = wp._in_ellipsoid(xs, wp.points[w])
        self._report(state, runs, state.related[runs] & ~holds, t)
        state.related[runs] &= holds
        data["wp_node"][runs] = w
        data["wp_edge"][runs] = wp._choose_edges(w, state.q[runs])
        data["wp_step"][runs] = 0
        state.mode[runs] = WAYPOINT_MODE
        data["switched"][runs] = True
        state.stats["switches_to_waypoint"] += int(runs.size)

    @staticmethod
    def _report(state, runs: np.ndarray, failed: np.ndarray, t: int) -> None:
        """A related run whose switch target does not contain it: counted and reported as a loss
        at the current state (index ``t``)."""
        if failed.any():
            state.stats["switch_relation_failures"] += int(np.count_nonzero(failed))
            state.record_loss(runs, failed, t - 1)

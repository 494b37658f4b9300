"""The Bellman operator of a whole problem: grid layers, waypoints and the switches between them.

After one grid step and one edge (eq:V_switch1, eq:V_switch2)::

    V_w(x_w, q)  = max( E_w(x_w, q), max_i min_{xhat in A_i(x_w)} G_i(xhat, q) )
    V_i(xhat, q) = max( G_i(xhat, q), max_{w : R_i(xhat) in E(x_w)} E_w(x_w, q) )

``G`` is a grid step, ``E_w`` an edge.  Every switch is followed by a real step of the target
layer, so switches take no time and never chain.  The same operator with the decisions fixed
(:class:`FixedPolicyOperator`) evaluates a stored stationary policy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .._validation import readonly_array
from ._grid_backup import GridBackup
from ._policy import Decisions
from ._switch_sets import FixedSwitches, SwitchSets
from ._waypoint_backup import WaypointBackup

if TYPE_CHECKING:
    from ._problem import SynthesisProblem

__all__ = ["FixedPolicyOperator", "ProductOperator", "Values"]


@dataclass(frozen=True, eq=False)
class Values:
    """Values of every abstract state (``None`` for an absent layer kind).

    Attributes
    ----------
    grid : ndarray, shape (NR, n_states, N) or None
        ``V(xhat, q, i)``; 1 on accepting DFA states, 0 on traps.
    waypoint : ndarray, shape (n_states, W) or None
        ``V(x_w, q)``, a bound uniform over the ellipsoid ``E(x_w)``; 1 on accepting, 0 on traps.
    """

    grid: np.ndarray | None = None
    waypoint: np.ndarray | None = None

    def copy(self) -> Values:
        """A copy with its own arrays."""
        return Values(None if self.grid is None else self.grid.copy(),
                      None if self.waypoint is None else self.waypoint.copy())

    def frozen(self) -> Values:
        """A copy whose arrays are read-only."""
        return Values(None if self.grid is None else readonly_array(self.grid),
                      None if self.waypoint is None else readonly_array(self.waypoint))


class ProductOperator:
    """Optimal sweep of a :class:`SynthesisProblem` (grid, waypoints or both).

    Parameters
    ----------
    problem : SynthesisProblem
    fixed_layer : ndarray of int, shape (NR, n_live, N), optional
        Surrogate switching (Alg. 2).
    """

    def __init__(self, problem: SynthesisProblem, *, fixed_layer: np.ndarray | None = None):
        self.problem = problem
        dfa = problem.dfa
        self.live = dfa.live_indices
        self.grid = None if problem.grid is None else GridBackup(problem.grid, dfa, problem.regions,
                                                                 fixed_layer=fixed_layer)
        self.waypoint = None if problem.roadmap is None else WaypointBackup(problem.roadmap, dfa,
                                                                           problem.waypoint_operator)
        self.switches: SwitchSets | None = None
        if problem.grid is not None and problem.roadmap is not None:
            self.switches = SwitchSets.build(problem.grid, problem.roadmap)
        by_step = problem.states_by_step
        # per step t: the positions in `live` of the states computed (None: all of them)
        self.rows_by_step = None if by_step is None else [np.flatnonzero(row[self.live]) for row in by_step]

    @property
    def lag(self) -> int:
        """Steps of the longest transition (``n_s`` with waypoints, else 1)."""
        return 1 if self.waypoint is None else max(1, self.waypoint.steps)

    def initial(self) -> Values:
        """``V_0``: 1 on accepting states, 0 elsewhere."""
        return Values(None if self.grid is None else self.grid.initial(),
                      None if self.waypoint is None else self.waypoint.initial())

    def sweep(self, latest: Values, waypoint_lag, steps_to_go: int | None, *,
              record: bool = False) -> tuple[np.ndarray | None, np.ndarray | None, Decisions | None]:
        """One sweep: live grid values ``(NR, n_live, N)``, waypoint values ``(n_states, W)``, decisions.

        ``waypoint_lag`` are the waypoint values ``n_s`` steps back (the latest when unbounded).
        """
        live = self.live
        g_new = u = layer = None
        if self.grid is not None:
            assert latest.grid is not None  # the values have a grid part when the problem has grid layers
            horizon = self.problem.horizon
            t_next = None if steps_to_go is None or horizon is None else horizon - steps_to_go + 1
            rows = None if self.rows_by_step is None or t_next is None else self.rows_by_step[t_next - 1]
            g_new, u, layer = self.grid.sweep(latest.grid, record=record, t=t_next, rows=rows)
        w_new = edge = None
        if self.waypoint is not None:
            w_new, edge = self.waypoint.sweep(waypoint_lag, steps_to_go, record=record)
        g_to_w = w_to_g = None
        if self.switches is not None:
            assert g_new is not None and w_new is not None  # switches exist with grid layers and waypoints only
            w_next = w_new
            w_live = w_next[live]
            w_new = w_next.copy()
            from_grid, via_layer = self._waypoint_to_grid(self.switches, g_new)
            w_new[live] = np.maximum(w_live, from_grid)
            if record:
                w_to_g = np.where(from_grid > w_live, via_layer, -1)
                g_to_w = np.full(g_new.shape, -1, dtype=np.int64)
            # g_new is the grid sweep's own array: each layer's row is raised in place, after its
            # switches were read off the values before the switch
            for i in range(g_new.shape[0]):
                if g_to_w is not None:
                    via, arg = self.switches.best_waypoint(w_live, i)
                    g_to_w[i] = np.where(via > g_new[i], arg, -1)
                else:
                    via = self.switches.best_waypoint(w_live, i, return_arg=False)
                np.maximum(g_new[i], via, out=g_new[i])
        decisions = self._decisions(u, layer, g_to_w, edge, w_to_g) if record else None
        return g_new, w_new, decisions

    def _waypoint_to_grid(self, switches: SwitchSets, g_step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        assert self.waypoint is not None  # switches exist with waypoints only
        n_live, n_w = self.live.size, self.waypoint.n_waypoints
        best = np.full((n_live, n_w), -1.0)
        layer = np.full((n_live, n_w), -1, dtype=np.int64)
        for i in range(g_step.shape[0]):
            via = switches.worst_related_cell(g_step[i], i)
            better = via > best
            best = np.where(better, via, best)
            layer = np.where(better, i, layer)
        return best, layer

    def greedy(self, values: Values) -> Decisions:
        """The greedy decisions of ``values`` (one recording sweep; the defaults when nothing is live).

        Parameters
        ----------
        values : Values
        """
        if not self.live.size:
            return self.default_decisions()
        decisions = self.sweep(values, values.waypoint, None, record=True)[2]
        assert decisions is not None  # a recording sweep returns its decisions
        return decisions

    def default_decisions(self) -> Decisions:
        """Decisions where nothing is live: input 0, stay in the layer, no switch, no edge."""
        n_live, dfa = self.live.size, self.problem.dfa
        assert n_live == 0
        u = layer = g_to_w = None
        if self.grid is not None:
            u = np.zeros((self.grid.n_layers, 0, self.grid.n_cells), dtype=np.int64)
            layer = np.zeros_like(u)
            g_to_w = np.full(u.shape, -1, dtype=np.int64)
        edge = None if self.waypoint is None else np.full((dfa.n_states, self.waypoint.n_waypoints), -1)
        w_to_g = None if self.waypoint is None else np.zeros((0, self.waypoint.n_waypoints), dtype=np.int64)
        return self._decisions(u, layer, g_to_w, edge, w_to_g)

    def _decisions(self, u, layer, g_to_w, edge, w_to_g) -> Decisions:
        """Full-size decision arrays from the live-state decisions of a sweep."""
        dfa, live = self.problem.dfa, self.live
        out = {}
        if self.grid is not None:
            nr, n_cells = self.grid.n_layers, self.grid.n_cells
            shape = (nr, dfa.n_states, n_cells)
            gi = np.zeros(shape, dtype=self.grid.input_dtype)
            gl = np.broadcast_to(np.arange(nr, dtype=self.grid.layer_dtype)[:, None, None], shape).copy()
            gi[:, live, :] = u
            gl[:, live, :] = layer
            out.update(grid_input=gi, grid_layer=gl)
            if self.switches is not None:
                gw = np.full(shape, -1, dtype=np.int32)
                gw[:, live, :] = g_to_w
                out["grid_to_waypoint"] = gw
        if self.waypoint is not None:
            assert edge is not None  # a waypoint sweep records its edges
            out["waypoint_edge"] = edge.astype(np.int32)
            if self.switches is not None:
                wg = np.full((dfa.n_states, self.waypoint.n_waypoints), -1, dtype=np.int16)
                wg[live] = w_to_g
                out["waypoint_to_grid"] = wg
        return Decisions._adopt(**out)

    def fixed(self, decisions: Decisions) -> FixedPolicyOperator:
        """The operator of the stationary policy ``decisions``."""
        return FixedPolicyOperator(self, decisions)


class FixedPolicyOperator:
    """The operator of a fixed stationary policy; monotone, so iterates from 0 are lower bounds."""

    def __init__(self, base: ProductOperator, decisions: Decisions):
        self.base = base
        self.decisions = decisions
        live = base.live
        self.grid_step = None
        if base.grid is not None:
            assert decisions.grid_input is not None and decisions.grid_layer is not None  # recorded with the grid
            self.grid_step = base.grid.fixed(decisions.grid_input, decisions.grid_layer)
        self.g_to_w = None if decisions.grid_to_waypoint is None else np.asarray(decisions.grid_to_waypoint)[:, live, :]
        self.w_to_g = None if decisions.waypoint_to_grid is None else np.asarray(decisions.waypoint_to_grid)[live]
        self.edge = None if decisions.waypoint_edge is None else np.asarray(decisions.waypoint_edge, dtype=np.int64)
        self.switches = None
        if base.switches is not None:
            assert self.g_to_w is not None and self.w_to_g is not None  # recorded with the switches
            self.switches = FixedSwitches.of(base.switches, self.g_to_w, self.w_to_g)

    lag = 1
    live = property(lambda self: self.base.live)

    def initial(self) -> Values:
        """``V_0``."""
        return self.base.initial()

    def sweep(self, latest: Values, waypoint_lag, steps_to_go, *,
              record: bool = False) -> tuple[np.ndarray | None, np.ndarray | None, None]:
        """One sweep of the policy's operator (no decisions)."""
        base, live = self.base, self.base.live
        g_new = w_new = None
        if self.grid_step is not None:
            assert latest.grid is not None  # the values have a grid part when the problem has grid layers
            g_new = self.grid_step(latest.grid)
        if base.waypoint is not None:
            assert latest.waypoint is not None and self.edge is not None  # as for the grid part
            w_new = base.waypoint.fixed(latest.waypoint, self.edge)
        if self.switches is not None:
            assert g_new is not None and w_new is not None  # switches exist with grid layers and waypoints only
            g_new, w_live = self.switches.apply(g_new, w_new[live])
            w_new = w_new.copy()
            w_new[live] = w_live
        return g_new, w_new, None

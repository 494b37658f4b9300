"""One edge of the waypoint layer (eq:Bel_PRM), optimal or with fixed edges, on a step clock.

An edge ``x_w -> x_w'`` takes ``n_s`` steps and reads the fixed letters of its tubes, so from a
DFA state ``q`` its outcome is fixed: acceptance after ``k <= n_s`` letters (value
``p_step**k``), a trap (0), or the DFA in ``q'`` at ``x_w'`` (value ``p_e V(x_w', q')``, or
``L(V - (1 - p_e))`` for eq:Bel_PRM).  With ``t`` steps to go an edge contributes only what it
achieves within ``t`` steps: acceptance at letter ``k <= t``, or ``n_s <= t`` and the value
with ``t - n_s`` steps to go at its target.  Derivation: ``docs/theory/synthesis.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, overload

import numpy as np

from ._grid_backup import ROUNDING_SLACK

__all__ = ["Groups", "WaypointBackup"]


@dataclass(frozen=True, eq=False)
class Groups:
    """Positions ``0..K-1`` grouped by sorted keys: the reductions of one group at a time.

    Attributes
    ----------
    keys : ndarray of int, shape (K,)
        Sorted group key of each position.
    starts : ndarray of int
        First position of each group.
    heads : ndarray of int
        The key of each group (``keys[starts]``).
    n_groups : int
        Length of the outputs (keys lie in ``0..n_groups-1``).
    """

    keys: np.ndarray
    starts: np.ndarray
    heads: np.ndarray
    n_groups: int

    @classmethod
    def of(cls, keys, n_groups: int) -> Groups:
        """Groups of the sorted ``keys``.

        Parameters
        ----------
        keys : array_like of int, sorted
        n_groups : int
        """
        keys = np.asarray(keys, dtype=np.int64)
        starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]]) if keys.size else np.zeros(0, np.int64)
        return cls(keys, starts, keys[starts], int(n_groups))

    @overload
    def max(self, values: np.ndarray, *, fill: float, items: np.ndarray | None = ...,
            return_arg: Literal[False] = ...) -> np.ndarray: ...

    @overload
    def max(self, values: np.ndarray, *, fill: float, items: np.ndarray | None = ...,
            return_arg: Literal[True]) -> tuple[np.ndarray, np.ndarray]: ...

    def max(self, values: np.ndarray, *, fill: float, items: np.ndarray | None = None, return_arg: bool = False):
        """``out[:, g] = max`` of ``values[:, k]`` over group ``g`` (``fill`` if empty) [and the
        ``items[k]`` (default ``k``) of the first maximiser, -1 if none].

        Parameters
        ----------
        values : ndarray, shape (R, K)
        fill : float
            Value of an empty group.
        items : ndarray of int, shape (K,), optional
            What the argument reports for position ``k`` (default ``k``).
        return_arg : bool
            Also return the first maximiser of each group.
        """
        out = np.full((values.shape[0], self.n_groups), fill, dtype=float)
        if not return_arg:
            if self.keys.size:
                out[:, self.heads] = np.maximum.reduceat(values, self.starts, axis=1)
            return out
        arg = np.full(out.shape, -1, dtype=np.int64)
        if self.keys.size:
            gmax = np.maximum.reduceat(values, self.starts, axis=1)
            out[:, self.heads] = gmax
            counts = np.diff(np.r_[self.starts, self.keys.size])
            k = np.arange(self.keys.size)
            hit = values == np.repeat(gmax, counts, axis=1)
            first = np.minimum.reduceat(np.where(hit, k, self.keys.size), self.starts, axis=1)
            arg[:, self.heads] = first if items is None else np.asarray(items)[first]
        return out, arg

    def min(self, values: np.ndarray, *, fill: float) -> np.ndarray:
        """``out[:, g] = min`` of ``values[:, k]`` over group ``g`` (``fill`` if empty)."""
        out = np.full((values.shape[0], self.n_groups), fill, dtype=float)
        if self.keys.size:
            out[:, self.heads] = np.minimum.reduceat(values, self.starts, axis=1)
        return out


class WaypointBackup:
    """What a sweep of the waypoint layer needs and keeps between sweeps.

    Parameters
    ----------
    roadmap : WaypointRoadmap
    dfa : DFA
    operator : {"multiplicative", "subtractive"}
    """

    def __init__(self, roadmap, dfa, operator: str):
        self.roadmap = roadmap
        self.dfa = dfa
        self.operator = operator
        self.live = dfa.live_indices
        edges = roadmap.edges
        self.source = np.asarray(edges.source, dtype=np.int64)
        self.target = np.asarray(edges.target, dtype=np.int64)
        self.n_waypoints = int(roadmap.n_waypoints)
        self.steps = int(roadmap.steps)
        n_e = self.source.size
        self.p_step = np.broadcast_to(np.asarray(1.0 - np.asarray(roadmap.delta_w, dtype=float)), (n_e,)).astype(float)
        self.p_edge = self.p_step ** self.steps
        self.by_source = Groups.of(self.source, self.n_waypoints)
        self._outcomes()

    def _outcomes(self) -> None:
        """Per (q, edge): final DFA state, still running, letters read when accepted (0: not)."""
        dfa = self.dfa
        table = np.asarray(dfa.table)
        accepting = np.asarray(dfa.accepting_mask, bool)
        trap = np.asarray(dfa.trap_mask, bool)
        n_q, n_e = table.shape[0], self.source.size
        letters = np.asarray(self.roadmap.edges.letters, dtype=np.int64).reshape(n_e, self.steps)
        q = np.broadcast_to(np.arange(n_q)[:, None], (n_q, n_e)).copy()
        running = np.ones((n_q, n_e), dtype=bool)
        accept_at = np.zeros((n_q, n_e), dtype=np.int64)
        for k in range(self.steps):
            nxt = table[q, letters[None, :, k]]
            q = np.where(running, nxt, q)
            now = running & accepting[q]
            accept_at[now] = k + 1
            running &= ~(accepting[q] | trap[q])
        self.final_state, self.running, self.accept_at = q, running, accept_at
        with np.errstate(invalid="ignore"):
            self.accept_value = np.where(accept_at > 0, self.p_step[None, :] ** accept_at, 0.0)

    def initial(self) -> np.ndarray:
        """``V_0``: 1 on accepting states, 0 elsewhere, shape ``(n_states, W)``."""
        values = np.zeros((self.dfa.n_states, self.n_waypoints))
        values[np.asarray(self.dfa.accepting_mask), :] = 1.0
        return values

    def edge_values(self, V_lag: np.ndarray, steps_to_go: int | None) -> np.ndarray:
        """Value of each edge from each DFA state ``(n_states, E)``.

        ``V_lag`` holds the waypoint values with ``steps_to_go - n_s`` steps to go (the latest
        values when unbounded).
        """
        continued = V_lag[self.final_state, self.target[None, :]]
        if self.operator == "multiplicative":
            continued = self.p_edge[None, :] * continued
        else:
            continued = np.clip(continued - (1.0 - self.p_edge[None, :]), 0.0, 1.0)
        accept = self.accept_value
        if steps_to_go is not None:
            if self.steps > steps_to_go:
                continued = np.zeros_like(continued)
            accept = np.where(self.accept_at <= steps_to_go, accept, 0.0)
        # lowered by the rounding of the products and powers: below the exact values (then >= 0)
        return np.where(self.running, continued, accept) - ROUNDING_SLACK

    def _finish(self, V: np.ndarray) -> np.ndarray:
        V = np.maximum(V, 0.0)
        V[np.asarray(self.dfa.accepting_mask)] = 1.0
        V[np.asarray(self.dfa.trap_mask)] = 0.0
        return V

    def sweep(self, V_lag: np.ndarray, steps_to_go: int | None, *, record: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """New waypoint values ``(n_states, W)`` [and the edge chosen per (q, w), -1 where 0]."""
        vals = self.edge_values(V_lag, steps_to_go)
        if not record:
            return self._finish(self.by_source.max(vals, fill=0.0)), None
        V, edge = self.by_source.max(vals, fill=0.0, return_arg=True)
        V = self._finish(V)
        edge = np.where(V > 0, edge, -1)
        return V, edge

    def fixed(self, V_lag: np.ndarray, edge: np.ndarray) -> np.ndarray:
        """Values of following ``edge[q, w]`` once (0 where ``edge = -1``)."""
        if self.source.size == 0:
            return self._finish(np.zeros((self.dfa.n_states, self.n_waypoints)))
        vals = self.edge_values(V_lag, None)
        picked = np.take_along_axis(vals, np.maximum(edge, 0), axis=1)
        return self._finish(np.where(edge >= 0, picked, 0.0))

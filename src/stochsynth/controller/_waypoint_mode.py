"""Waypoint mode of the refined controller: track nominal paths, ``u = v_k + K (x - z_k)`` (sec. 3.2).

At a waypoint the run follows the edge of the policy at the current time for ``n_s`` steps, then
chooses again at the target.  Leaving a tube is reported like a lost relation.  Where the policy
has no edge (value 0) the first edge leaving the waypoint is followed if there is one, else
``u = K (x - x_w)`` clipped to ``U``; nothing is claimed there.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..errors import InvalidValueError
from ..model.geometry import weighted_norm_sq
from ._state import LoopState, WaypointMemory, WaypointStats

if TYPE_CHECKING:
    from ..synthesis import Start, SynthesisResult

__all__ = ["WaypointMode"]


class WaypointMode:
    """Tracking of a roadmap's nominal paths for a :class:`~stochsynth.synthesis.SynthesisResult`.

    Parameters
    ----------
    result : SynthesisResult
        With a roadmap.
    relation_tolerance : float
        Relative slack of the tube test when counting exits.
    """

    name = "waypoint"

    def __init__(self, result: SynthesisResult, *, relation_tolerance: float):
        roadmap = result.problem.roadmap
        if roadmap is None:
            raise InvalidValueError("WaypointMode needs a synthesis result with a roadmap")
        self.system = result.problem.system
        self.policy = result.policy
        self.roadmap = roadmap
        edges = roadmap.edges
        self.v = np.asarray(edges.inputs, dtype=float)  # (E, steps, m)
        self.z = np.asarray(edges.states, dtype=float)  # (E, steps + 1, n)
        self.source = np.asarray(edges.source, dtype=np.int64)
        self.target = np.asarray(edges.target, dtype=np.int64)
        self.steps = int(roadmap.steps)
        self.K = np.asarray(roadmap.K, dtype=float)
        self.Dw = np.asarray(roadmap.Dw, dtype=float)
        self.eps_w = float(roadmap.eps_w)
        self.radii = np.asarray(roadmap.tube_radii, dtype=float)
        self.points = np.asarray(roadmap.points, dtype=float)
        self.tol = float(relation_tolerance)
        first = np.full(self.points.shape[0], -1, np.int64)
        if self.source.size:
            order = np.argsort(self.source, kind="stable")[::-1]
            first[self.source[order]] = order  # the smallest edge index wins (written last)
        self.first_edge = first

    @staticmethod
    def memory(state: LoopState) -> tuple[WaypointMemory, WaypointStats]:
        """This mode's memory and counters on ``state`` (created by :meth:`allocate`).

        Parameters
        ----------
        state : LoopState
        """
        assert state.waypoint is not None and state.waypoint_stats is not None  # set by allocate() first
        return state.waypoint, state.waypoint_stats

    def in_ellipsoid(self, x: np.ndarray, centre: np.ndarray, radius=None) -> np.ndarray:
        """``||x - centre||_Dw <= radius`` (default eps_w) per run (with the reporting slack).

        Parameters
        ----------
        x, centre : ndarray, shape (k, n)
        radius : float or ndarray of shape (k,), optional
            Default ``eps_w``.
        """
        d = x - centre
        r = self.eps_w if radius is None else radius
        return weighted_norm_sq(d, self.Dw) <= np.square(r) * (1.0 + self.tol)

    def choose_edges(self, node: np.ndarray, q: np.ndarray, t: int) -> np.ndarray:
        """Edge of the policy at time ``t`` from ``(q, node)`` (the first edge where it has none).

        Parameters
        ----------
        node : ndarray of int, shape (k,)
            Waypoints.
        q : ndarray of int, shape (k,)
            DFA states.
        t : int
            Time step (selects the decisions of a time-varying policy).

        Returns
        -------
        ndarray of int64, shape (k,)
            Edge indices; -1 where no edge leaves the waypoint.
        """
        table = self.policy.at(t).waypoint_edge
        assert table is not None  # the policy of a roadmap decides its edges
        edge = np.asarray(table[q, node], dtype=np.int64)
        return np.where(edge >= 0, edge, self.first_edge[node])

    def enter(self, state: LoopState, idx: np.ndarray, x: np.ndarray, node: np.ndarray, t: int) -> np.ndarray:
        """Put runs at ``x`` on waypoint ``node`` at time ``t``; whether ``x`` lies in its ellipsoid.

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int, shape (k,)
            The runs.
        x : ndarray, shape (k, n)
            Their states.
        node : ndarray of int, shape (k,)
            The waypoint each run is put on.
        t : int
            Time step (the edge is chosen by the policy at ``t``).
        """
        mem, _ = self.memory(state)
        mem.node[idx] = node
        mem.edge[idx] = self.choose_edges(node, state.q[idx], t)
        mem.step[idx] = 0
        return self.in_ellipsoid(x, self.points[node])

    # -- protocol -------------------------------------------------------------------------------

    def allocate(self, state: LoopState) -> None:
        """Create the waypoint memory and counters on ``state`` (:meth:`ControlMode.allocate`).

        Parameters
        ----------
        state : LoopState
        """
        state.waypoint = WaypointMemory.empty(state.runs)
        state.waypoint_stats = WaypointStats()

    def begin(self, state: LoopState, idx: np.ndarray, x: np.ndarray, t: int, *, start: Start | None) -> None:
        """Put runs on the start's waypoint, else on the nearest one (Dw-norm) to ``x``.

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int
            The runs.
        x : ndarray, shape (len(idx), n)
            Their states.
        t : int
            Time step (the edge is chosen by the policy at ``t``).
        start : Start or None
            A start in waypoint mode (``start.mode == "waypoint"``) is used as it is.
        """
        if start is not None and start.mode == "waypoint":
            node = np.full(idx.size, start.waypoint, np.int64)
            state.related[idx] = True
        else:
            node = (np.argmin(weighted_norm_sq(x[:, None, :] - self.points[None, :, :], self.Dw), axis=1)
                    if self.points.size else np.zeros(idx.size, np.int64))
            state.related[idx] = self.in_ellipsoid(x, self.points[node]) if self.points.size else False
        if self.points.size:
            self.enter(state, idx, x, node, t)

    def control(self, state: LoopState, idx: np.ndarray, t: int, x: np.ndarray) -> np.ndarray:
        """``u = v_k + K (x - z_k)`` on the current edge, else ``K (x - x_w)`` clipped to ``U``.

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int
            The runs in waypoint mode.
        t : int
            Time step.
        x : ndarray, shape (len(idx), n)
            Their states.

        Returns
        -------
        ndarray, shape (len(idx), m)
        """
        mem, _ = self.memory(state)
        edge, k, node = mem.edge[idx], mem.step[idx], mem.node[idx]
        has = edge >= 0
        safe = np.where(has, edge, 0)
        if self.v.shape[0]:
            u = self.v[safe, k] + (x - self.z[safe, k]) @ self.K.T
        else:
            u = np.zeros((idx.size, self.system.m))
        if not self.points.size:
            return np.clip(u, self.system.inputs.lower, self.system.inputs.upper)
        hold = np.clip((x - self.points[node]) @ self.K.T, self.system.inputs.lower, self.system.inputs.upper)
        return np.where(has[:, None], u, hold)

    def advance(self, state: LoopState, idx: np.ndarray, t: int, x: np.ndarray, u: np.ndarray,
                x_next: np.ndarray, q_next: np.ndarray, *, rng: np.random.Generator) -> None:
        """One step along the edge: count tube exits; at the target, choose the next edge.

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int
            The runs in waypoint mode.
        t : int
            Time of the step (the next edge is chosen by the policy at ``t + 1``).
        x, u, x_next : ndarray
            States, inputs and successor states of the runs.
        q_next : ndarray of int
            DFA states after reading the label of ``C x_next``.
        rng : numpy.random.Generator
            Unused (tracking is deterministic); part of :class:`ControlMode`.
        """
        mem, stats = self.memory(state)
        edge, k = mem.edge[idx], mem.step[idx] + 1
        has = edge >= 0
        safe = np.where(has, edge, 0)
        step = np.minimum(k, self.steps)
        in_tube = (has & self.in_ellipsoid(x_next, self.z[safe, step], self.radii[step])
                   if self.z.shape[0] else np.zeros(idx.size, bool))
        counted = state.related[idx] & has
        stats.tube_steps += int(np.count_nonzero(counted))
        stats.tube_exits += int(np.count_nonzero(counted & ~in_tube))
        lost = state.related[idx] & ~in_tube
        if lost.any():
            state.record_loss(idx[lost], t)
        state.related[idx] = state.related[idx] & in_tube
        arrived = has & (k >= self.steps)
        node = np.where(arrived, self.target[safe], mem.node[idx])
        mem.node[idx] = node
        new_edge = np.where(arrived, self.choose_edges(node, q_next, t + 1), edge)
        mem.edge[idx] = new_edge
        mem.step[idx] = np.where(arrived | ~has, 0, k)

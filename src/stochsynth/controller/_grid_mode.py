"""Grid mode of the refined controller (section 5.4, Theorem 5.6).

Per step: read ``uhat`` and the switch ``s_ij`` at ``(i, q, xhat)``, apply ``u = uhat`` or
``u = uhat + K (x - xhat)``, recover the real noise ``w`` from the observed step, draw the
abstract noise from the coupling kernel with shift ``g = F_ij (x - xhat)``, move ``xhat`` with
the abstraction's own kernel and set the layer to ``j``.  A lost relation is reported and the
run re-anchored to ``Pi(x+)``; nothing is claimed for it (the bound counted it as failure).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..errors import InvalidValueError
from ..model.geometry import weighted_norm_sq
from ._coupling import noise_recovery_matrix, recover_noise, sample_coupled_noise
from ._state import GridMemory, GridStats, LoopState

if TYPE_CHECKING:
    from ..synthesis import Start, SynthesisResult

__all__ = ["GridMode", "RELATION_TOLERANCE"]

#: Relative slack on ``||x+ - xhat+||_D <= eps_j`` for *reporting* losses (rounding only).
RELATION_TOLERANCE = 1e-9


def _snap_function(abstraction):
    """The abstraction's own treatment of the mean ``A xhat + B uhat + c`` before the noise
    (identity for ``exact``, the lattice snap for ``tensor``), so the two cannot drift apart."""
    if getattr(abstraction, "dynamics", None) is not None:
        raise InvalidValueError(
            "the abstraction was built with custom dynamics f(x, u); the refined controller "
            "implements the linear model A x + B u + c only"
        )
    return abstraction.snap_mean


class GridMode:
    """Refinement of the grid layers of a :class:`~stochsynth.synthesis.SynthesisResult`.

    Parameters
    ----------
    result : SynthesisResult
        With grid layers; their similarity result supplies the coupling gains ``F_ij``
        (``F = 0`` without one) and the radii ``r_ij`` (reported only).
    relation_tolerance : float
        Relative slack of the relation test when counting losses.
    """

    name = "grid"

    def __init__(self, result: SynthesisResult, *, relation_tolerance: float = RELATION_TOLERANCE):
        layers = result.problem.grid
        if layers is None or result.values.grid is None:
            raise InvalidValueError("GridMode needs a synthesis result with grid layers")
        abstraction = layers.abstraction
        system = result.problem.system
        self.result = result
        self.policy = result.policy
        self.values = result.values.grid
        self.system = system
        self.grid = abstraction.grid
        self.nr = layers.n_layers
        sim = layers.similarity
        self.F = (np.zeros((self.nr, self.nr, system.nw, system.n)) if sim is None
                  else np.asarray(sim.F, dtype=float).reshape(self.nr, self.nr, system.nw, system.n))
        self.r = None if sim is None else np.asarray(sim.r, dtype=float).reshape(self.nr, self.nr)
        self.K = layers.K
        self.unshifted = not np.any(self.F)
        self.input_points = np.asarray(abstraction.inputs.points, dtype=float)
        self.left_inverse = noise_recovery_matrix(system.Bw)
        self.robust = bool(layers.robust)  # a nonlinear system's robust abstraction: xhat is x's own cell
        self.snap = None if self.robust else _snap_function(abstraction)
        self.half_cell = 0.5 * np.asarray(self.grid.h, dtype=float)
        self.eps = np.asarray(layers.eps, dtype=float)
        self.D = np.asarray(layers.D, dtype=float)
        self.reach = layers.reach
        self.tol = float(relation_tolerance)
        self._reach_bounds: dict[int | None, np.ndarray] = {}

    @staticmethod
    def memory(state: LoopState) -> tuple[GridMemory, GridStats]:
        """This mode's memory and counters on ``state`` (created by :meth:`allocate`).

        Parameters
        ----------
        state : LoopState
        """
        assert state.grid is not None and state.grid_stats is not None  # set by allocate() before any run begins
        return state.grid, state.grid_stats

    # -- geometry -------------------------------------------------------------------------------

    def _d_norm_sq(self, diff: np.ndarray) -> np.ndarray:
        return weighted_norm_sq(diff, self.D)

    def in_relation(self, diff: np.ndarray, layer: np.ndarray, t: int | None = None) -> np.ndarray:
        """``||diff||_D <= eps_layer`` per run (with the reporting slack).

        With a reach relation: ``|diff|`` within the per-axis bounds of its error set at step
        ``t`` (a necessary condition of ``diff in E_t``; the last step's past its horizon).

        Parameters
        ----------
        diff : ndarray, shape (k, n)
            ``x - xhat`` per run.
        layer : ndarray of int, shape (k,)
            Grid layer per run.
        t : int, optional
            Step (used by a reach relation only; default 0).
        """
        if self.robust:
            return np.logical_and.reduce(np.abs(diff) <= self.half_cell * (1.0 + self.tol), axis=-1)
        if self.reach is not None:
            step = 0 if t is None else int(t)
            key = step if step <= self.reach.steps else None  # past its steps: the invariant set's, else the last
            bounds = self._reach_bounds.get(key)
            if bounds is None:
                bounds = self._reach_bounds[key] = self.reach.state_bound(key) * (1.0 + self.tol)
            return np.logical_and.reduce(np.abs(diff) <= bounds, axis=-1)
        eps = self.eps[layer]
        return self._d_norm_sq(diff) <= eps * eps * (1.0 + self.tol)

    def anchor(self, state: LoopState, idx: np.ndarray, x: np.ndarray, q: np.ndarray, t: int | None = None) -> None:
        """Re-anchor runs ``idx``: ``xhat = Pi(x)`` and the best layer whose relation holds.

        The cell is the nearest one for states outside the grid; without a layer whose relation
        holds the run gets the widest layer and is marked unrelated.

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int, shape (k,)
            The runs.
        x : ndarray, shape (k, n)
            Their states.
        q : ndarray of int, shape (k,)
            Their DFA states (the layer is chosen by the value at ``q``).
        t : int, optional
            Step (a reach relation's bounds depend on it).
        """
        cells, layer, related, _ = self.anchor_choice(x, q, t)
        mem, _ = self.memory(state)
        mem.cell[idx] = cells
        mem.layer[idx] = layer
        state.related[idx] = related

    def anchor_choice(self, x: np.ndarray, q: np.ndarray,
                      t: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The re-anchoring of :meth:`anchor`: ``(cells, layers, related, centres)`` for states ``x`` (k, n).

        Parameters
        ----------
        x : ndarray, shape (k, n)
        q : ndarray of int, shape (k,)
            DFA states (the layer is chosen by the value at ``q``).
        t : int, optional
            Step (a reach relation's bounds depend on it).
        """
        cells = self.grid.nearest_cell(x)
        centers = self.grid.centers_of(cells)
        diff = x - centers
        if self.nr == 1:  # one layer: the only choice
            related = self.in_relation(diff, np.zeros(cells.shape, np.int64), t)
            return cells, np.zeros(cells.shape, np.int64), related, centers
        holds = np.stack([self.in_relation(diff, np.full(cells.shape, i), t) for i in range(self.nr)], axis=1)
        score = np.where(holds, self.values[:, q, cells].T, -np.inf)
        related = np.asarray(holds.any(axis=1))
        layer = np.where(related, np.argmax(score, axis=1), int(np.argmax(self.eps)))
        return cells, layer, related, centers

    def enter(self, state: LoopState, idx: np.ndarray, x: np.ndarray, layer: np.ndarray) -> np.ndarray:
        """Switch runs at ``x`` into ``layer`` at their own cell ``Pi(x)``; whether the relation holds.

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int, shape (k,)
            The runs.
        x : ndarray, shape (k, n)
            Their states.
        layer : ndarray of int, shape (k,)
            The grid layer each run enters.

        Returns
        -------
        ndarray of bool, shape (k,)
            ``x`` lies in the grid and ``||x - xhat||_D <= eps_layer``.
        """
        cells = self.grid.project(x)
        in_grid = cells < self.grid.n_cells
        cells = np.where(in_grid, cells, self.grid.nearest_cell(x))
        holds = in_grid & self.in_relation(x - self.grid.centers_of(cells), layer)
        mem, _ = self.memory(state)
        mem.cell[idx] = cells
        mem.layer[idx] = layer
        return holds

    def abstract_successor(self, cell, u_index, what, *, center: np.ndarray | None = None) -> np.ndarray:
        """``Pi(snap(A xhat + B uhat + c) + Bw what)``: the abstraction's kernel driven by ``what``.

        Parameters
        ----------
        cell, u_index : ndarray of int, shape (k,)
        what : ndarray, shape (k, nw)
            Abstract noise (``N(0, I)``).
        center : ndarray, shape (k, n), optional
            ``xhat``, the centres of ``cell`` when the caller has them.

        Returns
        -------
        ndarray of int64, shape (k,)
            Next cells; ``grid.sink`` outside the grid.
        """
        return self.successor(cell, u_index, what, center=center)[0]

    def successor(self, cell, u_index, what, *, center: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`abstract_successor` and the centres of the next cells (meaningless at the sink).

        Parameters
        ----------
        cell, u_index : ndarray of int, shape (k,)
        what : ndarray, shape (k, nw)
        center : ndarray, shape (k, n), optional
            The centres of ``cell`` when the caller has them.
        """
        xhat = self.grid.centers_of(cell) if center is None else center
        assert self.snap is not None  # a robust abstraction moves xhat to x's own cell, without a kernel
        mean = self.snap(self.system.mean_next(xhat, self.input_points[u_index]))
        return self.grid.locate(mean + what @ self.system.Bw.T)

    # -- protocol -------------------------------------------------------------------------------

    def allocate(self, state: LoopState) -> None:
        """Create the grid memory and counters on ``state`` (:meth:`ControlMode.allocate`).

        Parameters
        ----------
        state : LoopState
        """
        state.grid = GridMemory.empty(state.runs)
        state.grid_stats = GridStats.empty(self.nr)

    def begin(self, state: LoopState, idx: np.ndarray, x: np.ndarray, t: int, *, start: Start | None) -> None:
        """Put runs into the grid mode: at the start's cell and layer, else re-anchored at ``x``.

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int
            The runs.
        x : ndarray, shape (len(idx), n)
            Their states.
        t : int
            Time step (unused: the anchor does not depend on it).
        start : Start or None
            A start in grid mode (``start.mode == "grid"``) is used as it is.
        """
        if start is not None and start.mode == "grid":
            mem, _ = self.memory(state)
            mem.cell[idx] = start.cell
            mem.layer[idx] = start.layer
            state.related[idx] = True
        else:
            self.anchor(state, idx, x, state.q[idx], t)

    def control(self, state: LoopState, idx: np.ndarray, t: int, x: np.ndarray) -> np.ndarray:
        """``u = uhat`` or ``u = uhat + K (x - xhat)`` of the policy at time ``t``; records the switch.

        With ``K``, inputs of unrelated runs that leave ``U`` are clipped into it; related ones are counted.

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int
            The runs in grid mode.
        t : int
            Time step (selects the decisions of a time-varying policy).
        x : ndarray, shape (len(idx), n)
            Their states.

        Returns
        -------
        ndarray, shape (len(idx), m)
        """
        (mem, _), q = self.memory(state), state.q[idx]
        cell, layer = mem.cell[idx], mem.layer[idx]
        decisions = self.policy.at(t)
        grid_input, grid_layer = decisions.grid_input, decisions.grid_layer
        assert grid_input is not None and grid_layer is not None  # the policy of grid layers decides both
        u_index = np.asarray(grid_input[layer, q, cell], dtype=np.int64)
        mem.u_index[idx] = u_index
        mem.next_layer[idx] = np.asarray(grid_layer[layer, q, cell], dtype=np.int64)
        return self.input_of(u_index, x, cell, state.related[idx], stats=self.memory(state)[1])

    def input_of(self, u_index: np.ndarray, x: np.ndarray, cell: np.ndarray, related: np.ndarray, *,
                 stats: GridStats | None = None, center: np.ndarray | None = None) -> np.ndarray:
        """``uhat`` or ``uhat + K (x - xhat)``; with ``K``, unrelated runs' inputs outside ``U`` clipped.

        Parameters
        ----------
        u_index : ndarray of int, shape (k,)
        x : ndarray, shape (k, n)
        cell : ndarray of int, shape (k,)
        related : ndarray of bool, shape (k,)
        stats : GridStats, optional
            Counts related runs whose input leaves ``U``.
        center : ndarray, shape (k, n), optional
            The centres of ``cell`` when the caller has them.
        """
        u = self.input_points[u_index]
        if self.K is None:
            return u
        xhat = self.grid.centers_of(cell) if center is None else center
        u = u + (x - xhat) @ self.K.T
        box = self.system.inputs
        outside = ~box.contains(u)
        if stats is not None:
            stats.inputs_outside_U += int(np.count_nonzero(outside & related))
        clip = outside & ~related
        if clip.any():
            u = u.copy()
            u[clip] = np.clip(u[clip], box.lower, box.upper)
        return u

    def advance(self, state: LoopState, idx: np.ndarray, t: int, x: np.ndarray, u: np.ndarray,
                x_next: np.ndarray, q_next: np.ndarray, *, rng: np.random.Generator) -> None:
        """Move ``xhat`` by the coupled abstract noise, switch to the chosen layer, count losses.

        Parameters
        ----------
        state : LoopState
        idx : ndarray of int
            The runs in grid mode.
        t : int
            Time of the step (a loss is recorded at ``t + 1``).
        x, u, x_next : ndarray
            States, inputs and successor states of the runs.
        q_next : ndarray of int
            DFA states after reading the label of ``C x_next`` (used to re-anchor lost runs).
        rng : numpy.random.Generator
            Draws of the coupling kernel.
        """
        mem, stats = self.memory(state)
        cell, i, j = mem.cell[idx], mem.layer[idx], mem.next_layer[idx]
        if self.robust:
            self._advance_to_own_cell(state, idx, t, i, j, x_next)
            return
        w = recover_noise(self.system, x, u, x_next, left_inverse=self.left_inverse)
        xhat = self.grid.centers_of(cell)
        if self.unshifted:  # no noise shift (a reach relation, F = 0): the abstract noise is the real one
            what, coupled = w, np.ones(w.shape[0], dtype=bool)
            g = None
        else:
            g = np.einsum("rkn,rn->rk", self.F[i, j], x - xhat)
            what, coupled = sample_coupled_noise(w, g, rng)
        cell_next, xhat_next = self.successor(cell, mem.u_index[idx], what, center=xhat)
        in_grid = cell_next < self.grid.n_cells
        safe_cell = np.where(in_grid, cell_next, 0)
        holds = in_grid & self.in_relation(x_next - xhat_next, j, t + 1)

        counted = state.related[idx]
        self._count(stats, i[counted], j[counted], coupled[counted], holds[counted], in_grid[counted])
        stats.losses_while_coupled += int(np.count_nonzero(counted & coupled & in_grid & ~holds))
        if self.r is not None and g is not None and counted.any():
            radius = self.r[i[counted], j[counted]]
            norm_g = np.linalg.norm(g[counted], axis=1)
            ratio = np.divide(norm_g, radius, out=np.zeros_like(norm_g), where=radius > 0)
            stats.max_shift_ratio = max(stats.max_shift_ratio, float(ratio.max(initial=0.0)))

        mem.cell[idx] = safe_cell
        mem.layer[idx] = j
        state.related[idx] = holds
        lost = ~holds
        if lost.any():
            state.record_loss(idx[lost], t)
            self.anchor(state, idx[lost], x_next[lost], q_next[lost], t + 1)

    def _advance_to_own_cell(self, state: LoopState, idx: np.ndarray, t: int, i: np.ndarray, j: np.ndarray,
                             x_next: np.ndarray) -> None:
        """Robust abstraction: the next abstract state is the cell of ``x_next``; leaving the grid is the loss."""
        mem, stats = self.memory(state)
        cell_next = self.grid.project(x_next)
        in_grid = cell_next < self.grid.n_cells
        counted = state.related[idx]
        self._count(stats, i[counted], j[counted], np.ones(int(np.count_nonzero(counted)), bool),
                    in_grid[counted], in_grid[counted])
        mem.cell[idx] = np.where(in_grid, cell_next, self.grid.nearest_cell(x_next))
        mem.layer[idx] = j
        state.related[idx] = in_grid
        lost = ~in_grid
        if lost.any():
            state.record_loss(idx[lost], t)

    def _count(self, stats: GridStats, i, j, coupled, holds, in_grid) -> None:
        nr = self.nr
        if nr == 1:  # one switch: the counts are sums
            stats.transitions[0, 0] += i.size
            stats.coupled[0, 0] += int(np.count_nonzero(coupled))
            stats.relation_losses[0, 0] += int(np.count_nonzero(in_grid & ~holds))
            stats.sink_exits[0, 0] += int(np.count_nonzero(~in_grid))
            return
        pair = i * nr + j

        def count(sel):
            return np.bincount(pair[sel], minlength=nr * nr).reshape(nr, nr)

        stats.transitions += count(slice(None))
        stats.coupled += count(coupled)
        stats.relation_losses += count(in_grid & ~holds)
        stats.sink_exits += count(~in_grid)

"""One step of the grid layers (eq:Bell-orig, eq:Tmu-epsdel), optimal or under a fixed policy.

``V'(xhat, q, i) = max_j L(M_j(xhat, q) - delta_ij)`` with ``M_j = max_uhat E_uhat[W_j]`` and
``W_j(xhat+, q) = min_{q+ in Q+_eps_j(q, yhat+)} V(xhat+, q+, j)``, ``L`` the clip to [0, 1].
Value arrays hold 1 on accepting DFA states and 0 on traps; the sink (outside the grid) is 0.
Every computed value is lowered by :func:`value_rounding` before the clip, so that it lies below
the exact step of the values it read (docs/theory/synthesis.md section 2).
"""

from __future__ import annotations

import numpy as np

from .._numerics import UNIT_ROUNDOFF, c_strides
from ..model import BoxMargin, BoxRegion
from ..spec import possible_letters, possible_letters_of_boxes, possible_letters_on_lattice, successor_sets

__all__ = ["ROUNDING_SLACK", "GridBackup", "FixedGridStep", "certified_margin", "value_rounding"]

#: Least bound on the rounding of one computed value of a sweep (values in [0, 1]).
ROUNDING_SLACK = 1e-13


def value_rounding(terms: float) -> float:
    """``max(ROUNDING_SLACK, 2 (terms + 8) u)``: at least twice the rounding of one computed value.

    A value sums ``terms`` products of masses and values in [0, 1] (the kernel's
    ``summed_terms``), then takes the worst successor, subtracts delta and clips: at most
    ``(terms + 6) u`` of rounding (``u`` the unit round-off).

    Parameters
    ----------
    terms : float
    """
    return max(ROUNDING_SLACK, 2.0 * (float(terms) + 8.0) * UNIT_ROUNDOFF)


def certified_margin(problem) -> float:
    """How far below the exact step of what it read every computed value lies, at least.

    Each sweep lowers its values by the slack (:func:`value_rounding`, :data:`ROUNDING_SLACK` for
    waypoints) of which rounding takes at most half: ``ROUNDING_SLACK / 2``; 0 for a robust
    abstraction, whose operator subtracts its own rounding.  A stored value above a recomputed
    one by more than this is not certified by the recomputation (``verify_controller``).

    Parameters
    ----------
    problem : SynthesisProblem
    """
    return 0.0 if problem.grid is not None and problem.grid.robust else 0.5 * ROUNDING_SLACK


def _input_dtype(n_inputs: int):
    return np.uint8 if n_inputs < 256 else (np.uint16 if n_inputs < 65536 else np.uint32)


def worst_case_successor_values(values_j: np.ndarray, succ: np.ndarray, live: np.ndarray) -> np.ndarray:
    """``W_j(xhat+, q)`` for the live states ``q``: the minimum over ``Q+_eps(q, yhat+)``.

    Parameters
    ----------
    values_j : ndarray, shape (n_states, N)
        Values of layer j (1 on accepting, 0 on traps).
    succ : ndarray of bool, shape (n_states, N, n_states)
        Successor sets of layer j (eq:Qplus-orig).
    live : ndarray of int
        Indices of the non-accepting, non-trap states.

    Returns
    -------
    ndarray, shape (n_live, N)
    """
    n_states, n_cells = values_j.shape
    out = np.full((live.size, n_cells), np.inf)
    for a, q in enumerate(live):
        for qn in range(n_states):
            np.minimum(out[a], values_j[qn], out=out[a], where=succ[q, :, qn])
    out[~np.isfinite(out)] = 0.0
    return out


def _distinct_outputs(grid, C: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Outputs ``C xhat`` of the cell centres, computed once per cell of the axes ``C`` reads.

    When ``C`` ignores some state axes (BAS: ``y = (x1, x2)`` of a 4-D state) the labels are
    those of the lattice of the other axes; the second array maps every cell to its point
    there (``None`` when ``C`` reads every axis).
    """
    used = np.flatnonzero(np.any(C != 0, axis=0))
    if used.size == grid.dim:
        return grid.centers() @ C.T, None
    mesh = np.meshgrid(*[grid.axes[i] for i in used], indexing="ij")
    sub_centres = np.stack([m.ravel() for m in mesh], axis=-1).reshape(-1, used.size)
    index = np.zeros(grid.cells, dtype=np.int64)
    for axis, stride in zip(used, c_strides(tuple(int(grid.cells[i]) for i in used))):
        shape = [1] * grid.dim
        shape[axis] = int(grid.cells[axis])
        index += (np.arange(grid.cells[axis], dtype=np.int64) * int(stride)).reshape(shape)
    return sub_centres @ C[:, used].T, index.ravel()


def _selected_axes(C: np.ndarray) -> np.ndarray | None:
    """The state axis each output reads when ``y`` selects state axes in increasing order.

    ``None`` unless every row of ``C`` is a unit vector and the rows read increasing state axes
    (``y = (x1, x2)`` of the BAS, ``C = I``): the outputs of the cells are then a product lattice,
    in the C order of :func:`_distinct_outputs`.
    """
    nonzero = C != 0
    if not np.all(nonzero.sum(axis=1) == 1):
        return None
    axes = np.argmax(nonzero, axis=1)
    if not np.all(C[np.arange(C.shape[0]), axes] == 1.0) or not np.all(np.diff(axes) > 0):
        return None
    return axes


def _output_lattice(grid, C: np.ndarray) -> list[np.ndarray] | None:
    """Per output axis, the values of the cell centres when ``y`` selects state axes in order
    (:func:`_selected_axes`), else ``None``."""
    axes = _selected_axes(C)
    return None if axes is None else [np.asarray(grid.axes[a], dtype=float) for a in axes]


def _exact_cell_boxes(grid, axes: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A robust layer's exact cells in the outputs, per output axis ``(lower ends, upper ends)``.

    The abstraction counts a successor in the exact cell that its masses integrate over (what
    leaves the grid is the sink, of value 0), so the letters of a cell's points are those of its
    exact box, tested on the floats without a margin (docs/theory/nonlinear.md section 1).
    """
    edges = [grid.cell_edges(int(a)) for a in axes]
    return [e[:-1] for e in edges], [e[1:] for e in edges]


class GridBackup:
    """What a sweep of the grid layers needs and keeps between sweeps.

    Parameters
    ----------
    layers : GridLayers
    dfa : DFA
    regions : RegionSet
    fixed_layer : ndarray of int, shape (NR, n_live, N), optional
        Surrogate switching (Alg. 2): the layer j chosen per (i, q, cell), fixed.
    """

    def __init__(self, layers, dfa, regions, *, fixed_layer: np.ndarray | None = None):
        self.layers = layers
        self.abstraction = layers.abstraction
        self.dfa = dfa
        self.live = dfa.live_indices
        self.delta = np.asarray(layers.delta, dtype=float)
        self.masks = layers.masks
        self.fixed_layer = fixed_layer
        grid = self.abstraction.grid
        self.regions = regions
        C = np.asarray(self.abstraction.system.C, dtype=float)
        self.outputs, self.output_index = _distinct_outputs(grid, C)
        axes = _selected_axes(C) if all(isinstance(r, BoxRegion) for r in regions.regions) else None
        self.lattice = None if axes is None else _output_lattice(grid, C)
        # a robust layer labels its exact cells (another C: the margin of label_margin)
        self.cell_boxes = None if axes is None or not layers.robust else _exact_cell_boxes(grid, axes)
        self.time_varying = layers.reach is not None
        self._succ_key: tuple | None = None
        self.succ = None if self.time_varying else self._successors(None)
        self.n_layers = layers.n_layers
        self.n_cells = grid.n_cells
        self.input_dtype = _input_dtype(self.abstraction.inputs.n_inputs)
        self.layer_dtype = np.uint8 if self.n_layers < 256 else np.uint16
        # a robust abstraction's operator subtracts its own rounding (docs/theory/nonlinear.md)
        self.rounding = 0.0 if layers.robust else value_rounding(self.abstraction.kernel_impl.summed_terms)

    def lowered(self, out: np.ndarray) -> np.ndarray:
        """``out`` lowered by :attr:`rounding` and clipped to [0, 1], in place: the last step of every
        computed value (so that it lies below the exact step of what it read)."""
        out -= self.rounding
        np.clip(out, 0.0, 1.0, out=out)
        return out

    def initial(self) -> np.ndarray:
        """``V_0``: 1 on accepting states, 0 elsewhere, shape ``(NR, n_states, N)``."""
        values = np.zeros((self.n_layers, self.dfa.n_states, self.n_cells))
        values[:, np.asarray(self.dfa.accepting_mask), :] = 1.0
        return values

    def _successors(self, t: int | None, states: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        out = []
        for j in range(self.layers.n_layers):
            margin = self.layers.label_margin(j, t)
            if self.cell_boxes is not None:  # a robust layer: the exact cells, no margin
                possible = possible_letters_of_boxes(self.regions, *self.cell_boxes)
            elif self.lattice is not None and isinstance(margin, BoxMargin):
                possible = possible_letters_on_lattice(self.regions, self.lattice, margin)
            else:
                possible = possible_letters(self.regions, self.outputs, margin)
            succ = successor_sets(self.dfa, possible, regions=self.regions, states=states)
            out.append(succ if self.output_index is None else np.take(succ, self.output_index, axis=1))
        return tuple(out)

    def successors_at(self, t: int | None, states: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """``Q+(q, yhat+)`` per layer for successors at step ``t`` (the same for every ``t`` unless
        the layers carry a reach relation, whose labels change with ``t``; kept for the last ``t``).

        ``states``: the rows needed (default all); with a reach relation only those are filled.
        """
        if not self.time_varying:
            assert self.succ is not None  # computed once at construction
            return self.succ
        # t None: every step (an unbounded relation's invariant margins), or past a horizon the
        # relation's last step (decisions there carry no guarantee)
        key = (t, None if states is None else tuple(int(q) for q in states))
        if self._succ_key != key:
            self.succ, self._succ_key = self._successors(t, states), key
        assert self.succ is not None
        return self.succ

    def _worst(self, values: np.ndarray, j: int, t: int | None = None, states: np.ndarray | None = None) -> np.ndarray:
        live = self.live if states is None else states
        return worst_case_successor_values(values[j], self.successors_at(t, states)[j], live)

    def sweep(self, values: np.ndarray, *, record: bool, t: int | None = None,
              rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """New values of the live states ``(NR, n_live, N)`` [and inputs, layers chosen].

        ``t`` is the step of the successors (needed by the labels of a reach relation).
        ``rows`` are the positions in ``live`` of the states to compute (default: all); the
        other rows get the value 0, input 0 and their own layer.
        """
        states = None if rows is None else self.live[rows]
        best, arg = [], []
        for j in range(self.n_layers):
            if states is not None and states.size == 0:  # nothing to compute at this step
                best.append(np.zeros((0, self.n_cells)))
                arg.append(np.zeros((0, self.n_cells), dtype=np.int64))
                continue
            w = self._worst(values, j, t, states)
            if record:
                m, a = self.abstraction.max_expectation(w, return_argmax=True)
                arg.append(a)
            else:
                m = self.abstraction.max_expectation(w)
            best.append(m)
        M = np.stack(best)
        new, choice = self._switch(M, rows)
        if self.masks is not None:
            new = np.where(self.masks[:, None, :], new, 0.0)
        chosen_u = None
        if record:
            chosen_u = np.take_along_axis(np.stack(arg), choice.astype(np.int64), axis=0).astype(self.input_dtype)
            choice = choice.astype(self.layer_dtype)
        if rows is not None and rows.size < self.live.size:
            new, chosen_u, choice = self._scatter(rows, new, chosen_u, choice if record else None)
        if not record:
            return new, None, None
        return new, chosen_u, choice

    def _scatter(self, rows: np.ndarray, new: np.ndarray, chosen_u, choice):
        """Full ``(NR, n_live, N)`` arrays from those of ``rows``: 0, input 0 and own layer elsewhere."""
        shape = (self.n_layers, self.live.size, self.n_cells)
        full = np.zeros(shape)
        full[:, rows] = new
        if chosen_u is None:
            return full, None, None
        u = np.zeros(shape, dtype=self.input_dtype)
        u[:, rows] = chosen_u
        layer = np.broadcast_to(np.arange(self.n_layers, dtype=self.layer_dtype)[:, None, None], shape).copy()
        layer[:, rows] = choice
        return full, u, layer

    def _switch(self, M: np.ndarray, rows: np.ndarray | None = None):
        """``V'(i) = max_j L(M_j - delta_ij)`` (or with the layer fixed); first maximiser wins."""
        nr = M.shape[0]
        out = np.empty(M.shape)
        if self.fixed_layer is not None:
            fixed = self.fixed_layer if rows is None else self.fixed_layer[:, rows]
            for i in range(nr):
                picked = np.take_along_axis(M, fixed[i][None], axis=0)[0]
                out[i] = picked - self.delta[i][fixed[i]]
            return self.lowered(out), fixed
        choice = np.zeros(M.shape, dtype=np.int64)
        for i in range(nr):
            best = M[0] - self.delta[i, 0]
            for j in range(1, nr):
                cand = M[j] - self.delta[i, j]
                better = cand > best
                np.copyto(best, cand, where=better)
                choice[i][better] = j
            out[i] = best
        return self.lowered(out), choice

    def fixed(self, grid_input: np.ndarray, grid_layer: np.ndarray, rows: np.ndarray | None = None) -> FixedGridStep:
        """The step under fixed inputs and layer switches (full ``(NR, n_states, N)`` arrays).

        ``rows``: the positions in ``live`` of the DFA states to compute (default all).
        """
        return FixedGridStep(self, grid_input, grid_layer, rows)


class FixedGridStep:
    """One grid step under a fixed (input, switch) policy: live values ``(NR, n_live, N)``.

    ``rows`` (positions in ``live``) restricts the step to those DFA states (the others get 0),
    as a sweep of a bounded problem does; ``t`` of the call is the step of the successors (the
    labels of a reach relation depend on it).
    """

    def __init__(self, backup: GridBackup, grid_input: np.ndarray, grid_layer: np.ndarray,
                 rows: np.ndarray | None = None):
        self.backup = backup
        self.rows = rows
        self.states = backup.live if rows is None else backup.live[rows]
        abstraction = backup.abstraction
        self.operators = [abstraction.fixed_input_operator(np.asarray(grid_input[i][self.states], np.int64))
                          for i in range(backup.n_layers)]
        layers = [np.asarray(grid_layer[i][self.states], np.int64) for i in range(backup.n_layers)]
        self.choices = [[(int(j), layers[i] == j) for j in np.unique(layers[i])] for i in range(backup.n_layers)]

    def __call__(self, values: np.ndarray, t: int | None = None) -> np.ndarray:
        b = self.backup
        new = np.zeros((b.n_layers, b.live.size, b.n_cells))
        if not self.states.size:
            return new
        states = None if self.rows is None else self.states
        prepared = [self.operators[0].prepare(b._worst(values, j, t, states)) for j in range(b.n_layers)]
        part = np.zeros((b.n_layers, self.states.size, b.n_cells))
        for i in range(b.n_layers):
            for j, chosen in self.choices[i]:
                np.copyto(part[i], self.operators[i].finish(prepared[j]) - b.delta[i, j], where=chosen)
        b.lowered(part)
        if b.masks is not None:
            part = np.where(b.masks[:, None, :], part, 0.0)
        if self.rows is None:
            return part
        new[:, self.rows] = part
        return new

"""One online run of a grid-only controller, its memory held as scalars (the fast path of ``step``).

The arithmetic is :class:`GridMode`'s own, on arrays of one run (shape ``(1, n)``), so the inputs
are those of the vectorised protocol driven for one run, bit for bit (a batch of many runs may
round its products differently in the last bit); only the bookkeeping over many runs and the
Monte-Carlo counters are left out.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ._coupling import recover_noise, sample_coupled_noise

if TYPE_CHECKING:
    from ._controller import RefinedController

__all__ = ["GridRun"]


class GridRun:
    """The memory of one run of a controller with grid layers only: DFA state, cell, layer.

    Parameters
    ----------
    controller : RefinedController
        With grid layers and no waypoints.
    x0 : ndarray, shape (n,)
        The measured initial state (the start is :meth:`RefinedController.start`'s).
    rng : numpy.random.Generator
        Draws of the coupling kernel.
    """

    def __init__(self, controller: RefinedController, x0: np.ndarray, rng: np.random.Generator):
        mode = controller.grid_mode
        assert mode is not None and controller.waypoint_mode is None  # chosen by RefinedController for grid only
        state = controller.start(x0[None, :])
        memory, _ = mode.memory(state)
        self._mode = mode
        self._rng = rng
        self._table = np.asarray(controller.dfa.table)
        self._regions = controller.regions
        self._C = controller._C  # the protocol's own array: the same product, the same last bits
        self._n_cells = mode.grid.n_cells
        self.q = int(state.q[0])
        self._related: np.ndarray = state.related[:1].copy()
        self._cell = memory.cell[:1].copy()
        self._layer = int(memory.layer[0])
        self._xhat = mode.grid.centers_of(self._cell)
        self._u_index = self._cell.copy()
        self._next_layer = self._layer

    @property
    def related(self) -> bool:
        """Whether the measured state and ``xhat`` are in the relation of the current layer."""
        return bool(self._related[0])

    def control(self, t: int, x: np.ndarray) -> np.ndarray:
        """The input ``(1, m)`` at time ``t`` in the state ``x`` ``(1, n)``."""
        mode = self._mode
        decisions = mode.policy.at(t)
        assert decisions.grid_input is not None and decisions.grid_layer is not None  # a grid policy decides both
        cell = int(self._cell[0])
        self._u_index[0] = decisions.grid_input[self._layer, self.q, cell]
        self._next_layer = int(decisions.grid_layer[self._layer, self.q, cell])
        return mode.input_of(self._u_index, x, self._cell, self._related, center=self._xhat)

    def observe(self, t: int, x: np.ndarray, u: np.ndarray, x_next: np.ndarray) -> None:
        """Advance the DFA and ``xhat`` after the step ``x -> x_next`` under ``u`` (all ``(1, .)``)."""
        mode = self._mode
        self.q = int(self._table[self.q, int(self._regions.label(x_next @ self._C.T)[0])])
        w = recover_noise(mode.system, x, u, x_next, left_inverse=mode.left_inverse)
        j = self._next_layer
        if mode.unshifted:
            what = w
        else:
            g = np.einsum("rkn,rn->rk", mode.F[self._layer, j][None], x - self._xhat)
            what, _ = sample_coupled_noise(w, g, self._rng)
        cell_next, xhat = mode.successor(self._cell, self._u_index, what, center=self._xhat)
        self._layer = j
        if int(cell_next[0]) < self._n_cells:
            if bool(mode.in_relation(x_next - xhat, np.array([j]), t + 1)[0]):
                self._cell, self._xhat, self._related[0] = cell_next, xhat, True
                return
        self._cell, layer, self._related, self._xhat = mode.anchor_choice(x_next, np.array([self.q]), t + 1)
        self._layer = int(layer[0])

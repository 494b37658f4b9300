"""Successor means ``A c + B u + c0`` (or ``f(c, u)``) of the cell centres (eq:model_MLAbsLTI)."""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np

from ..._validation import require_finite
from ...errors import ShapeError
from ...model import LinearStochasticSystem
from .._grid import Grid, InputGrid

__all__ = ["SuccessorMeans", "diagonal_structure", "is_diagonal"]


def is_diagonal(M: np.ndarray) -> bool:
    """Whether ``M`` is square with no non-zero entry off the diagonal.

    Parameters
    ----------
    M : ndarray (n, n)
    """
    M = np.asarray(M)
    return M.ndim == 2 and M.shape[0] == M.shape[1] and not np.any(M - np.diag(np.diag(M)))


def diagonal_structure(A, B, dynamics: Callable | None = None) -> tuple[bool, bool]:
    """``(diagonal_A, diagonal)``: A diagonal and the linear dynamics; and B diagonal too.

    The one test behind :attr:`SuccessorMeans.diagonal` (the per-axis fast paths) and the
    memory estimate made before the means are built.

    Parameters
    ----------
    A, B : array_like
    dynamics : callable, optional
    """
    diagonal_A = dynamics is None and is_diagonal(np.asarray(A))
    return diagonal_A, diagonal_A and is_diagonal(np.asarray(B))


class SuccessorMeans:
    """Means of the successor of every cell centre, one input at a time.

    With A and B diagonal the mean is computed axis by axis, ``a_ii x_i + b_ii u_i + c_i``, so
    that the per-axis fast paths get bit-identical values.

    Parameters
    ----------
    system : LinearStochasticSystem
        Supplies A, B and the affine term ``offset``.
    grid : Grid
    inputs : InputGrid
    dynamics : callable, optional
        Deterministic map ``f(x (N, n), u (N, m)) -> (N, n)`` replacing ``A x + B u + c``.
    """

    def __init__(self, system: LinearStochasticSystem, grid: Grid, inputs: InputGrid,
                 dynamics: Callable | None = None):
        self.grid = grid
        self.inputs = inputs
        self.dynamics = dynamics
        self.A, self.B = np.asarray(system.A, dtype=float), np.asarray(system.B, dtype=float)
        self.c = np.asarray(system.offset, dtype=float)
        self.diagonal_A, self.diagonal = diagonal_structure(self.A, self.B, dynamics)
        #: per state axis i, the state axes that row i of A reads (increasing)
        self.columns = tuple(np.flatnonzero(self.A[i]) for i in range(self.A.shape[0]))

    @functools.cached_property
    def centers(self) -> np.ndarray:
        """Cell centres ``(N, n)``, built on first use (the per-axis paths do not need them)."""
        return self.grid.centers()

    def axis_mean(self, axis: int, x_axis: np.ndarray, u_axis: np.ndarray) -> np.ndarray:
        """Diagonal case only: ``a_ii x_i + b_ii u_i + c_i`` (broadcasting).

        Parameters
        ----------
        axis : int
        x_axis, u_axis : ndarray
            State and input coordinates of that axis.
        """
        return x_axis * self.A[axis, axis] + u_axis * self.B[axis, axis] + self.c[axis]

    def input_term(self, u_index: int) -> np.ndarray:
        """``B u`` of the input of index ``u_index``, shape ``(n,)``.

        Parameters
        ----------
        u_index : int
        """
        return self.inputs.points[u_index] @ self.B.T

    def linear_axis_mean(self, axis: int, coords, bu_axis: float) -> np.ndarray:
        """Linear dynamics: ``sum_k A_ik x_k + (B u)_i + c_i`` over the axes row ``i`` reads.

        The terms are added in increasing ``k``, so a mean computed on a sub-lattice of those
        axes and broadcast is bit-identical to the mean computed cell by cell.

        Parameters
        ----------
        axis : int
            The row ``i``.
        coords : sequence of ndarray
            State coordinates per axis (broadcast against each other); only the read ones are used.
        bu_axis : float
            ``(B u)_i`` (:meth:`input_term`).
        """
        total = None
        for k in self.columns[axis]:
            term = coords[k] * self.A[axis, k]
            total = term if total is None else total + term
        return (np.zeros(()) if total is None else total) + bu_axis + self.c[axis]

    def of_input(self, u_index: int, cells: np.ndarray | None = None) -> np.ndarray:
        """Means ``(N, n)`` (or ``(len(cells), n)``) under the input of index ``u_index``.

        Parameters
        ----------
        u_index : int
        cells : ndarray of int, optional
            Flat cell indices; all cells when omitted.
        """
        x = self.centers if cells is None else self.centers[cells]
        u = self.inputs.points[u_index]
        if self.dynamics is not None:
            uu = np.broadcast_to(u, (x.shape[0], u.shape[0])).copy()
            out = np.asarray(self.dynamics(x, uu), dtype=float)
            if out.shape != x.shape:
                raise ShapeError(
                    f"dynamics(x, u) must return shape (N, n) = {x.shape}, got {out.shape}"
                )
            require_finite("dynamics(x, u)", out)
            return out
        if self.diagonal:
            return np.stack([self.axis_mean(i, x[:, i], u[i]) for i in range(x.shape[1])], axis=-1)
        bu = self.input_term(u_index)
        coords = [x[:, k] for k in range(x.shape[1])]
        return np.stack([np.broadcast_to(self.linear_axis_mean(i, coords, bu[i]), x.shape[:1])
                         for i in range(x.shape[1])], axis=-1)

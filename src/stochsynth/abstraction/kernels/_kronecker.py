"""Exact Kronecker kernel: A and the noise covariance diagonal (docs/notes/method.md section 2).

``P(cell' | cell, u) = prod_i P_i[x_i, j_i]`` with dense per-axis matrices of the exact
Gaussian cell masses around the true mean (full rows, nothing truncated); ``E[W]`` is ``d``
axis contractions per input.  Derivations: ``docs/theory/kernels.md``.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

from ..._memory import estimate_abstraction_bytes
from .._grid import Grid, InputGrid
from .._noise import NoiseModel
from .._normal import normal_interval_mass
from ._base import ExactKernel, check_matrix_budget
from ._means import SuccessorMeans

__all__ = ["KroneckerKernel", "KRONECKER_CACHE_BUDGET", "row_kron_index"]

#: Largest total size of the cached dense per-axis matrices.
KRONECKER_CACHE_BUDGET = 25_000_000


class KroneckerKernel(ExactKernel):
    """A and covariance diagonal: ``P(.|x,u) = prod_i P_i^{(Bu)_i}[x_i, .]`` (full rows).

    Parameters
    ----------
    means : SuccessorMeans
        With a diagonal A (B may be full: the per-axis shift ``(B u + c)_i`` keys the matrices).
    grid : Grid
    inputs : InputGrid
    noise : NoiseModel
        Diagonal.
    bar : progress bar, optional
        Unused: the per-axis matrices are computed when first used (:meth:`build_work` is 0).
    """

    name = "kronecker"

    def __init__(self, means: SuccessorMeans, grid: Grid, inputs: InputGrid, noise: NoiseModel, *, bar=None):
        super().__init__(means, grid, inputs, noise)
        self.sigma = np.asarray(noise.sigma, dtype=float)
        shift = inputs.points @ np.asarray(means.B).T + means.c  # (M, n): B u + c
        self.keys = []  # per axis: index of the unique shift used by each input
        self.shifts = []
        for i in range(grid.dim):
            uniq, inv = np.unique(shift[:, i], return_inverse=True)
            self.shifts.append(uniq)
            self.keys.append(inv.ravel())
        total = sum(len(s) * n * n for s, n in zip(self.shifts, grid.cells))
        self._cache = {} if total <= KRONECKER_CACHE_BUDGET else None

    @classmethod
    def check_size(cls, grid: Grid, inputs: InputGrid, noise: NoiseModel, **_) -> int:
        """Bytes of the cached per-axis matrices (at most :data:`KRONECKER_CACHE_BUDGET` entries)."""
        M = inputs.n_inputs
        kron = min(sum(M * n * n for n in grid.cells), KRONECKER_CACHE_BUDGET)
        return estimate_abstraction_bytes(grid.n_cells, M, grid.dim, kernel="exact", kronecker_entries=kron)

    @property
    def halfwidth(self) -> tuple[int, ...]:
        return tuple(int(n) for n in self.grid.cells)

    @property
    def summed_terms(self) -> int:
        """One dense axis product after the other: ``sum(n_i)``."""
        return int(sum(int(n) for n in self.grid.cells))

    def axis_matrix(self, axis: int, key: int) -> np.ndarray:
        """``P_i[x_i, j_i]`` for the ``key``-th distinct input shift of this axis (dense)."""
        if self._cache is not None and (axis, key) in self._cache:
            return self._cache[(axis, key)]
        g = self.grid
        mean = g.axes[axis] * self.means.A[axis, axis] + self.shifts[axis][key]
        edges = g.lower[axis] + np.arange(g.cells[axis] + 1) * g.h[axis]
        sigma = float(self.sigma[axis])
        if sigma == 0.0:
            P = self._point_mass_matrix(axis, mean)
        else:
            P = normal_interval_mass(edges[None, :-1] - mean[:, None], edges[None, 1:] - mean[:, None], sigma)
        if self._cache is not None:
            P.setflags(write=False)
            self._cache[(axis, key)] = P
        return P

    def _point_mass_matrix(self, axis: int, mean: np.ndarray) -> np.ndarray:
        g = self.grid
        j = np.floor((mean - g.lower[axis]) / g.h[axis]).astype(np.int64)
        j = np.where((mean == g.upper[axis]), g.cells[axis] - 1, j)
        P = np.zeros((mean.shape[0], g.cells[axis]))
        ok = (j >= 0) & (j < g.cells[axis])
        P[np.flatnonzero(ok), j[ok]] = 1.0
        return P

    def _axis_product(self, X: np.ndarray, axis: int, key: int) -> np.ndarray:
        """``P_axis`` applied along ``axis`` of C-ordered values ``X (..., N)`` (a batched matmul)."""
        cells = self.grid.cells
        before = int(np.prod(cells[:axis], dtype=np.int64))
        after = int(np.prod(cells[axis + 1:], dtype=np.int64))
        P = self.axis_matrix(axis, key)
        if after == 1:  # the last axis: rows of X times P^T (one matmul, not one per row)
            return np.matmul(X.reshape(X.shape[:-1] + (before, int(cells[axis]))), P.T).reshape(X.shape)
        view = X.reshape(X.shape[:-1] + (before, int(cells[axis]), after))
        return np.matmul(P, view).reshape(X.shape)

    def apply(self, X: np.ndarray, u: int) -> np.ndarray:
        """``(P_1 x ... x P_d) X`` for values ``X (..., n_1, ..., n_d)`` under input ``u``."""
        shape = X.shape
        flat = np.ascontiguousarray(X).reshape(shape[:X.ndim - self.grid.dim] + (-1,))
        for i in range(self.grid.dim):
            flat = self._axis_product(flat, i, int(self.keys[i][u]))
        return flat.reshape(shape)

    def input_expectation(self, u: int, W: np.ndarray) -> np.ndarray:
        return self.apply(W.reshape(W.shape[:-1] + self.grid.cells), u).reshape(W.shape)

    def input_expectations(self, W: np.ndarray, inputs=None):
        """``(u, P_u W)`` depth first over the per-axis shifts: inputs that share the shifts of the
        first axes share those products (3 x 3 inputs on a 2-D grid: 3 + 9 products instead of
        18), and at most one partial product per axis is held at a time."""
        wanted = range(self.inputs.n_inputs) if inputs is None else sorted({int(u) for u in inputs})
        keys = np.stack(self.keys, axis=1)  # (M, d)
        yield from self._tree(np.ascontiguousarray(W), 0, [int(u) for u in wanted], keys)

    def _tree(self, X: np.ndarray, axis: int, inputs: list[int], keys: np.ndarray):
        if axis == self.grid.dim:
            for u in inputs:
                yield u, X
            return
        for key in dict.fromkeys(int(keys[u, axis]) for u in inputs):
            group = [u for u in inputs if keys[u, axis] == key]
            yield from self._tree(self._axis_product(X, axis, key), axis + 1, group, keys)

    def matrix(self, u: int, threshold: float, cells: np.ndarray | None = None) -> sparse.csr_matrix:
        """Rows of the Kronecker product of the per-axis matrices, entries ``> threshold`` kept.

        Per-axis entries ``<= threshold`` are dropped first (a product of factors at most 1
        is at most each factor, so nothing above the threshold is lost by that)."""
        g = self.grid
        cells = np.arange(g.n_cells) if cells is None else np.asarray(cells, dtype=np.int64)
        multi = np.unravel_index(cells, g.cells)
        factors = []
        for i in range(g.dim):
            P = np.array(self.axis_matrix(i, int(self.keys[i][u])))
            P[P <= threshold] = 0.0
            factors.append(sparse.csr_matrix(P)[multi[i]])
        row_nnz = np.ones(cells.size, dtype=np.int64)
        for f in factors:
            row_nnz = row_nnz * np.diff(f.indptr)
        check_matrix_budget(int(row_nnz.sum()))
        out = factors[0]
        for f in factors[1:]:
            out = _row_kron(out, f)
        out.data[out.data <= threshold] = 0.0
        return out

    def row(self, cell: int, u: int):
        multi = self.grid.to_multi(np.array(cell))
        rows = [self.axis_matrix(i, int(self.keys[i][u]))[int(multi[i])] for i in range(self.grid.dim)]
        probs = rows[0]
        for r in rows[1:]:
            probs = np.multiply.outer(probs, r)
        return np.arange(self.grid.n_cells), probs.ravel()


def row_kron_index(a_indptr: np.ndarray, b_indptr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pattern of the row-wise Kronecker product of two CSR matrices with equal rows.

    Row ``r`` of the product is ``kron(A[r], B[r])``: returns its ``indptr`` and, per entry, the
    positions ``ia`` in A's and ``ib`` in B's data (B's entries vary fastest).

    Parameters
    ----------
    a_indptr, b_indptr : ndarray of int (R + 1,)
    """
    na, nb = np.diff(a_indptr), np.diff(b_indptr)
    count = na * nb
    indptr = np.zeros(count.size + 1, dtype=np.int64)
    np.cumsum(count, out=indptr[1:])
    k = np.arange(int(indptr[-1])) - np.repeat(indptr[:-1], count)
    per = np.maximum(np.repeat(nb, count), 1)
    ia = np.repeat(a_indptr[:-1], count) + k // per
    ib = np.repeat(b_indptr[:-1], count) + k % per
    return indptr, ia, ib


def _row_kron(A: sparse.csr_matrix, B: sparse.csr_matrix) -> sparse.csr_matrix:
    """Row-wise Kronecker product: row r is ``kron(A[r], B[r])`` (same number of rows)."""
    R = A.shape[0]  # pyright: ignore[reportOptionalSubscript]  # scipy has no stubs: shape is inferred as None
    indptr, ia, ib = row_kron_index(A.indptr, B.indptr)
    cols = A.indices[ia].astype(np.int64) * B.shape[1] + B.indices[ib]  # pyright: ignore[reportOptionalSubscript]  # as above
    vals = A.data[ia] * B.data[ib]
    n_cols = A.shape[1] * B.shape[1]  # pyright: ignore[reportOptionalSubscript]  # as above
    return sparse.csr_matrix((vals, cols, indptr), shape=(R, n_cols))

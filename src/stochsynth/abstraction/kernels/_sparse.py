"""Exact sparse kernel: general A or correlated noise (docs/notes/method.md section 2).

One sparse ``N x N`` matrix per input; row ``(cell, u)`` holds the Gaussian masses (sound lower
bounds for correlated blocks, :mod:`stochsynth.abstraction._noise`) of a window of ``2 L_i + 1``
cells per axis around the cell of the true mean, built in chunks of rows.  Beyond a storage
budget the rows are recomputed in those chunks at every use instead.  Derivations:
``docs/theory/kernels.md``.
"""

from __future__ import annotations

from typing import cast

import numpy as np
from scipy import sparse

from ..._memory import estimate_abstraction_bytes
from ...errors import AbstractionSizeError
from .._grid import Grid, InputGrid
from .._noise import NoiseModel
from ._base import ExactKernel, check_matrix_budget, window_matrix
from ._means import SuccessorMeans

__all__ = ["SparseKernel", "EXACT_SPARSE_BUDGET", "EXACT_STREAM_BUDGET", "EXACT_BIVARIATE_BUDGET"]

#: Largest number of stored entries (N * M * window); larger kernels recompute their rows.
EXACT_SPARSE_BUDGET = 20_000_000
#: Largest number of entries (N * M * window) recomputed per sweep when not stored.
EXACT_STREAM_BUDGET = 400_000_000
#: Largest number of bivariate normal CDF evaluations of one build (or one sweep, streamed).
EXACT_BIVARIATE_BUDGET = 100_000_000
#: Entries of one chunk of recomputed rows.
STREAM_CHUNK_ENTRIES = 4_000_000
_FLOAT = 8
_INDEX = 8


class SparseKernel(ExactKernel):
    """General A or correlated covariance: one sparse matrix per input, windowed rows.

    Parameters
    ----------
    means : SuccessorMeans
    grid : Grid
    inputs : InputGrid
    noise : NoiseModel
    bar : progress bar, optional
        Advanced by the rows of every chunk of stored rows built (:meth:`build_work` in all).
    """

    name = "sparse"
    build_unit = "row"

    def __init__(self, means: SuccessorMeans, grid: Grid, inputs: InputGrid, noise: NoiseModel, *, bar=None):
        super().__init__(means, grid, inputs, noise)
        self.L = noise.halfwidths(grid.h)
        self.stored = self.stores_rows(grid.n_cells * inputs.n_inputs * self.grid_window_cells(grid, noise))
        self._chunk = self.chunk_rows(grid, noise)
        self._check_work()
        self.matrices = [self._stored_rows(u, bar) for u in range(inputs.n_inputs)] if self.stored else None

    @staticmethod
    def window(grid: Grid, noise: NoiseModel) -> tuple[int, ...]:
        """Cells per axis of one row's window, ``2 L_i + 1``."""
        return tuple(2 * L + 1 for L in noise.halfwidths(grid.h))

    @classmethod
    def grid_window_cells(cls, grid: Grid, noise: NoiseModel) -> int:
        """Most cells of one row's window inside the grid, ``prod_i min(2 L_i + 1, n_i)``: the entries a
        row can store, and the only cells whose masses are computed."""
        return int(np.prod([min(w, int(n)) for w, n in zip(cls.window(grid, noise), grid.cells)], dtype=np.int64))

    @staticmethod
    def stores_rows(entries: int) -> bool:
        """Whether the rows (``N M`` times the in-grid window) are stored, within :data:`EXACT_SPARSE_BUDGET`
        (else recomputed at every sweep); the estimate of :meth:`check_size` and the build agree."""
        return entries <= EXACT_SPARSE_BUDGET

    @classmethod
    def chunk_rows(cls, grid: Grid, noise: NoiseModel) -> int:
        """Rows computed at a time (about :data:`STREAM_CHUNK_ENTRIES` entries), stored or streamed."""
        return max(1, STREAM_CHUNK_ENTRIES // int(np.prod(cls.window(grid, noise), dtype=np.int64)))

    @classmethod
    def build_work(cls, grid: Grid, inputs: InputGrid, noise: NoiseModel, **_) -> int:
        """The rows ``N M`` built when they are stored, else 0 (recomputed at every sweep)."""
        rows = grid.n_cells * inputs.n_inputs
        return rows if cls.stores_rows(rows * cls.grid_window_cells(grid, noise)) else 0

    @classmethod
    def check_size(cls, grid: Grid, inputs: InputGrid, noise: NoiseModel, **_) -> int:
        """Refuse beyond :data:`EXACT_STREAM_BUDGET` entries; return the bytes to allocate.  (The CDF
        evaluations, :data:`EXACT_BIVARIATE_BUDGET`, are counted from the successor means, before
        any is computed.)"""
        N, M, d = grid.n_cells, inputs.n_inputs, grid.dim
        cells = cls.window(grid, noise)
        window = int(np.prod(cells, dtype=np.int64))
        in_grid = cls.grid_window_cells(grid, noise)
        entries = N * M * in_grid
        if entries > EXACT_STREAM_BUDGET:
            raise AbstractionSizeError(
                f"kernel='exact' with a non-diagonal A or noise covariance needs N*M*window = "
                f"{N}*{M}*{in_grid} = {entries} entries per sweep (budget {EXACT_STREAM_BUDGET}; up to "
                f"{EXACT_SPARSE_BUDGET} are stored, more are recomputed at every sweep; window: the cells of a "
                "row's window that can lie in the grid); use kernel='tensor' or a coarser grid"
            )
        rows = min(N, cls.chunk_rows(grid, noise))  # one chunk of rows (and their pair corners) at once
        stored = cls.stores_rows(entries)
        temporaries = rows * window * (4 * _FLOAT + 1) + noise.temporary_floats(rows, cells) * _FLOAT
        if stored and rows < N:  # an input's chunks (in-grid entries) beside the matrix they are stacked into
            temporaries += N * in_grid * (_FLOAT + _INDEX)
        return estimate_abstraction_bytes(N, M, d, kernel="exact", window=in_grid if stored else 1) + temporaries

    def cdf_evaluations(self, limit: int | None = None) -> int:
        """Bivariate CDF values of the build (stored rows) or of one sweep (streamed rows):
        :meth:`NoiseModel.cdf_evaluations` of the rows' in-grid cells, batch by batch as computed
        (:meth:`chunk_rows` rows at a time, stored or streamed; windows are shared within a chunk).

        Parameters
        ----------
        limit : int, optional
            Stop counting at the first batch that takes the count beyond ``limit`` and return the
            count so far (a lower bound of the total, above ``limit``).  Default: count everything.
        """
        if all(len(b) < 2 for b in self.noise.blocks):
            return 0
        N = self.grid.n_cells
        if self.stored and self._chunk >= N:  # as _stored_rows: all rows in one go
            batches = [None]
        else:
            batches = [np.arange(s, min(N, s + self._chunk)) for s in range(0, N, self._chunk)]
        total = 0
        for u in range(self.inputs.n_inputs):
            for cells in batches:
                _, edges, used = self._edges(self.means.of_input(u, cells))
                total += self.noise.cdf_evaluations(edges, used, None if limit is None else limit - total)
                if limit is not None and total > limit:
                    return total
        return total

    def _check_work(self) -> None:
        """Refuse beyond :data:`EXACT_BIVARIATE_BUDGET` CDF evaluations, before computing any (counting
        stops at the first batch beyond the budget: a too-large build is refused quickly)."""
        n_cdf = self.cdf_evaluations(limit=EXACT_BIVARIATE_BUDGET)
        if n_cdf > EXACT_BIVARIATE_BUDGET:
            per_sweep = "" if self.stored else " per sweep"
            why = "" if self.stored else "; its rows are too many to store and are recomputed at every sweep"
            raise AbstractionSizeError(
                f"kernel='exact' with a correlated noise covariance needs at least {n_cdf} bivariate CDF "
                f"evaluations{per_sweep} (budget {EXACT_BIVARIATE_BUDGET}{per_sweep}{why}); "
                "use kernel='tensor' or a coarser grid"
            )

    @property
    def halfwidth(self) -> tuple[int, ...]:
        return tuple(int(v) for v in self.L)

    def _edges(self, mean: np.ndarray):
        """Per-row window start ``j0 (R, d)``, the cell edges relative to the mean per axis ``(R, 2 L_i + 2)``
        and the window cells inside the grid per axis ``(R, 2 L_i + 1)``."""
        g = self.grid
        j0 = np.floor((mean - g.lower) / g.h).astype(np.int64) - np.asarray(self.L)
        edges = [g.lower[a] + (j0[:, a, None] + np.arange(2 * self.L[a] + 2)[None, :]) * g.h[a] - mean[:, a, None]
                 for a in range(g.dim)]
        cell = [j0[:, a, None] + np.arange(2 * self.L[a] + 1)[None, :] for a in range(g.dim)]
        used = [(c >= 0) & (c < int(g.cells[a])) for a, c in enumerate(cell)]
        return j0, edges, used

    def _window_masses(self, mean: np.ndarray):
        """Per-row window start ``j0 (R, d)`` and masses ``(R, 2L_0+1, ..., 2L_{d-1}+1)`` (those of the
        cells outside the grid, which no row stores, are not computed for correlated blocks)."""
        j0, edges, used = self._edges(mean)
        return j0, self.noise.window_masses(edges, used)

    def _stored_rows(self, u: int, bar) -> sparse.csr_matrix:
        """The rows of input ``u``, built :meth:`chunk_rows` at a time: the same matrix as in one go, up
        to the order of the same roundings for a block of 3+ correlated axes (the batch decides how
        BLAS orders a bivariate CDF's Gauss-Legendre sum: an ulp on a few entries)."""
        N = self.grid.n_cells
        if self._chunk >= N:
            P = self._rows(u)
            if bar is not None:
                bar.update(N)
            return P
        parts = []
        for s in range(0, N, self._chunk):
            parts.append(self._rows(u, np.arange(s, min(N, s + self._chunk))))
            if bar is not None:
                bar.update(parts[-1].shape[0])
        return cast(sparse.csr_matrix, sparse.vstack(parts, format="csr"))

    def _rows(self, u: int, cells: np.ndarray | None = None) -> sparse.csr_matrix:
        mean = self.means.of_input(u, cells)
        j0, masses = self._window_masses(mean)
        return window_matrix(self.grid, j0, masses.shape[1:], masses.reshape(mean.shape[0], -1), 0.0)

    def input_expectation(self, u: int, W: np.ndarray) -> np.ndarray:
        """``P_u W`` for values ``W (..., N)`` (stored matrix, or rows recomputed in chunks)."""
        flat = W.reshape(-1, W.shape[-1])
        if self.matrices is not None:
            return (self.matrices[u] @ flat.T).T.reshape(W.shape)
        out = np.empty(flat.shape)
        N = self.grid.n_cells
        for s in range(0, N, self._chunk):
            cells = np.arange(s, min(N, s + self._chunk))
            out[:, cells] = (self._rows(u, cells) @ flat.T).T
        return out.reshape(W.shape)

    def matrix(self, u: int, threshold: float, cells: np.ndarray | None = None) -> sparse.csr_matrix:
        if self.matrices is not None:
            P = self.matrices[u] if cells is None else self.matrices[u][np.asarray(cells, dtype=np.int64)]
            check_matrix_budget(int(P.nnz))
            P = P.copy()
        else:
            n_rows = self.grid.n_cells if cells is None else len(cells)
            check_matrix_budget(n_rows * self.grid_window_cells(self.grid, self.noise))
            P = self._rows(u, None if cells is None else np.asarray(cells, dtype=np.int64))
        P.data[P.data <= threshold] = 0.0
        return P

    def row(self, cell: int, u: int):
        P = self.matrices[u] if self.matrices is not None else self._rows(u, np.array([cell]))
        r = cell if self.matrices is not None else 0
        start, stop = P.indptr[r], P.indptr[r + 1]
        return P.indices[start:stop].astype(np.int64), P.data[start:stop].copy()

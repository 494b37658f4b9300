"""The rows of a chunk of cells, read from the kernel, and their product-state lines."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..abstraction import GridAbstraction
from ._product import Product
from ._rounding import one_minus_down, sum_up

__all__ = ["ChunkRows", "assemble_rows", "point_input_rows", "point_rows", "product_lines"]


@dataclass(frozen=True)
class ChunkRows:
    """The rows ``(cell, u)`` of a chunk of cells, sink entry appended, in cell-major order.

    Attributes
    ----------
    cells : ndarray of int64 (R,)
    offsets : ndarray of int64 (R * M + 1,)
        Row ``r = local_cell * M + u`` holds entries ``offsets[r]:offsets[r + 1]``.
    cols : ndarray of int64 (E,)
        Successor cell (``N`` for the sink), increasing within a row.
    values : ndarray of float64 (E,)
        Probabilities (first column of interval bounds).
    upper : ndarray of float64 (E,) or None
        Upper bounds (interval models).
    """

    cells: np.ndarray
    offsets: np.ndarray
    cols: np.ndarray
    values: np.ndarray
    upper: np.ndarray | None = None

    @property
    def counts(self) -> np.ndarray:
        return np.diff(self.offsets)


def assemble_rows(cells: np.ndarray, n_cells: int, parts: list) -> ChunkRows:
    """Interleave per-input CSR rows (and sink entries) into cell-major rows.

    Parameters
    ----------
    cells : ndarray of int64 (R,)
    n_cells : int
        ``N``: the column of the sink entries.
    parts : list of (csr_values, csr_upper or None, indptr, indices, sink_values, sink_upper or None)
        One per input; the sink entry of a row is written where ``sink_values > 0`` (or, for
        interval rows, ``sink_upper > 0``).
    """
    R, M = cells.size, len(parts)
    interval = parts[0][1] is not None
    nnz = np.empty((R, M), dtype=np.int64)
    has_sink = np.empty((R, M), dtype=bool)
    for u, (_, _, indptr, _, sv, su) in enumerate(parts):
        nnz[:, u] = np.diff(indptr)
        has_sink[:, u] = (su if interval else sv) > 0.0
    counts = (nnz + has_sink).ravel()
    offsets = np.zeros(R * M + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    E = int(offsets[-1])
    cols = np.empty(E, dtype=np.int64)
    values = np.empty(E)
    upper = np.empty(E) if interval else None
    start = offsets[:-1].reshape(R, M)
    for u, (data, dup, indptr, indices, sv, su) in enumerate(parts):
        n = nnz[:, u]
        pos = np.repeat(start[:, u] - indptr[:-1], n) + np.arange(int(indptr[-1]))
        cols[pos] = indices
        values[pos] = data
        if upper is not None:
            upper[pos] = dup
        rows = np.flatnonzero(has_sink[:, u])
        spos = start[rows, u] + n[rows]
        cols[spos] = n_cells
        values[spos] = sv[rows]
        if upper is not None:
            upper[spos] = su[rows]
    return ChunkRows(cells, offsets, cols, values, upper)


def point_input_rows(abstraction: GridAbstraction, u: int, cells: np.ndarray, threshold: float):
    """Kernel rows of ``cells`` under input ``u`` and the sink's rounded-down remainder.

    The remainder is at most ``1 - sum`` of the row's entries in exact arithmetic, so no
    written row sums above 1; a row without entries sends everything to the sink.

    Parameters
    ----------
    abstraction : GridAbstraction
    u : int
    cells : ndarray of int64
    threshold : float
    """
    P = abstraction.transition_matrix(u, threshold=threshold, cells=cells)
    n = np.diff(P.indptr)
    total = np.asarray(P.sum(axis=1)).ravel()
    rest = np.where(n > 0, one_minus_down(np.minimum(sum_up(total, n), 1.0)), 1.0)
    return P, np.maximum(rest, 0.0)


def point_rows(abstraction: GridAbstraction, cells: np.ndarray, threshold: float) -> ChunkRows:
    """Kernel rows of ``cells`` for every input, with the sink entries (:func:`point_input_rows`).

    Parameters
    ----------
    abstraction : GridAbstraction
    cells : ndarray of int64
    threshold : float
    """
    parts = []
    for u in range(abstraction.n_inputs):
        P, rest = point_input_rows(abstraction, u, cells, threshold)
        parts.append((P.data, None, P.indptr, P.indices, rest, None))
    return assemble_rows(cells, abstraction.n_cells, parts)


def product_lines(product: Product, rows: ChunkRows):
    """Line data of the product rows of a chunk: ``(entry, src, choice, dst, first_of_state, first_of_choice)``.

    Lines run over ``(cell, q, u, successor)`` in that order: sorted by source and choice.

    Parameters
    ----------
    product : Product
    rows : ChunkRows
    """
    R, M, nq = rows.cells.size, product.n_inputs, product.n_dfa_states
    cell_start = rows.offsets[0:R * M:M]
    cell_len = rows.offsets[M:R * M + 1:M] - cell_start
    lens = np.repeat(cell_len, nq)
    L = int(lens.sum())
    out_start = np.zeros(lens.size, dtype=np.int64)
    np.cumsum(lens[:-1], out=out_start[1:])
    entry = np.repeat(np.repeat(cell_start, nq) - out_start, lens) + np.arange(L)
    pair_q = np.tile(np.arange(nq, dtype=np.int64), R)
    qi = np.repeat(pair_q, lens)
    src = np.repeat(np.repeat(rows.cells * nq, nq) + pair_q, lens)
    choice = np.repeat(np.tile(np.arange(M, dtype=np.int64), R), rows.counts)[entry]
    dst = product.successor[qi, rows.cols[entry]]
    first_state = np.zeros(L, dtype=bool)
    first_state[out_start] = True
    row_first = np.zeros(int(rows.offsets[-1]), dtype=bool)
    row_first[rows.offsets[:-1]] = True
    return entry, src, choice, dst, first_state, row_first[entry]

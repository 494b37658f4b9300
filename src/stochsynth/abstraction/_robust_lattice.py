"""The mean lattice of a robust abstraction, its sparse tables and the queries' index boxes.

The lattice covers the enclosures (clipped to the grid +- 6 sigma), the masses ``P[k, j]`` blur
a value array onto it, and sparse tables of minima on some of its axes let a query read the
minimum over its covering lattice box in ``2^k`` reads (docs/theory/nonlinear.md, section 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from .._numerics import c_strides
from .._validation import readonly_array
from ._grid import Grid
from ._robust_queries import _Covering, _Interpolated, _Queries

__all__ = ["LATTICE_REACH", "TABLE_BUDGET", "lattice_table"]

#: Lattice means farther than this many standard deviations outside the grid are not kept:
#: a reach box that reaches them gets the value 0 (a lower bound, as every value is >= 0).
LATTICE_REACH = 6.0


def _lattice_axis(lo: np.ndarray, hi: np.ndarray, grid: Grid, axis: int, sigma: float, spacing: float) -> np.ndarray:
    """Lattice points covering the reach boxes on ``axis``, clipped to the grid +- 6 sigma."""
    first = max(float(lo.min()), float(grid.lower[axis]) - LATTICE_REACH * sigma)
    last = min(float(hi.max()), float(grid.upper[axis]) + LATTICE_REACH * sigma)
    if last <= first:
        return readonly_array(np.array([first]))
    count = int(math.ceil((last - first) / spacing)) + 1
    return readonly_array(first + spacing * np.arange(count))


def _axis_masses(points: np.ndarray, grid: Grid, axis: int, sigma: float) -> np.ndarray:
    """``P[k, j]``: the N(points[k], sigma^2) mass of cell ``j`` of ``axis`` (no truncation)."""
    edges = grid.cell_edges(axis)
    z = (edges[None, :] - points[:, None]) / sigma
    za, zb = z[:, :-1], z[:, 1:]
    upper_tail = za > 0.0  # both edges above the mean: the tails avoid cancellation
    mass = np.where(upper_tail, ndtr(-za) - ndtr(-zb), ndtr(zb) - ndtr(za))
    return np.maximum(mass, 0.0)


def lattice_table(values: np.ndarray, masses: tuple[np.ndarray, ...], table_levels: tuple[int, ...]) -> np.ndarray:
    """The sparse table of ``g`` on the lattice: ``(L_a, ..., K_0, ..., K_{n-1})``.

    Entry ``[l_a, ..., k]`` is the minimum of ``g`` over ``2^l_i`` points from ``k_i`` along
    every table axis ``i`` (the last ones; the others hold the lattice as it is).

    Parameters
    ----------
    values : ndarray, shape (n_0, ..., n_{n-1})
        The values ``W`` on the cells, in the grid's shape.
    masses : tuple of ndarray
        Per axis ``P[k, j]``, the mass of cell ``j`` under the lattice point ``k``.
    table_levels : tuple of int
        Levels of the sparse table on each of the last ``len(table_levels)`` axes.
    """
    g = values
    for axis, P in enumerate(masses):
        g = np.moveaxis(np.tensordot(P, g, axes=(1, axis)), 0, axis)
    table = g
    first_axis = g.ndim - len(table_levels)
    for j, count in enumerate(table_levels):
        axis = j + first_axis + j  # j level axes precede the lattice axes in the table
        levels = [table]
        for level in range(1, count):
            prev, k = levels[-1], 1 << (level - 1)
            nxt = prev.copy()
            head = [slice(None)] * prev.ndim
            tail = list(head)
            head[axis], tail[axis] = slice(None, -k), slice(k, None)
            np.minimum(nxt[tuple(head)], prev[tuple(tail)], out=nxt[tuple(head)])
            levels.append(nxt)
        table = np.stack(levels, axis=j)
    return table


def _index_dtype(size: int):
    """int32 for flat indices of an array of ``size`` elements below 2^31, else int64 (half the memory)."""
    return np.int32 if size < 2**31 else np.int64


#: Bytes one sparse table of the mean lattice may take; more axes get tables while it fits.
TABLE_BUDGET = 64 * 2**20

#: Queries whose index boxes are worked out at once (bounds the temporaries of the build).
_QUERY_CHUNK = 500_000


def _index_boxes(lo: np.ndarray, hi: np.ndarray, lattice) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(a, b, valid)`` of some queries: ``a`` the last lattice point ``<= lo``, ``b`` the first
    ``>= hi``; an invalid query (its box leaves the lattice) gets ``a = b = 0``."""
    a = np.empty(lo.shape, dtype=np.int64)
    b = np.empty(lo.shape, dtype=np.int64)
    valid = np.ones(lo.shape[0], dtype=bool)
    for i, p in enumerate(lattice):
        a[:, i] = np.searchsorted(p, lo[:, i], side="right") - 1
        b[:, i] = np.searchsorted(p, hi[:, i], side="left")
        valid &= (a[:, i] >= 0) & (b[:, i] < p.size)
    a[~valid] = 0
    b[~valid] = 0
    return a, b, valid


def _query_chunks(total: int) -> list[slice]:
    """The chunks of :data:`_QUERY_CHUNK` queries that :func:`_queries` takes (each pass)."""
    return [slice(start, min(start + _QUERY_CHUNK, total)) for start in range(0, total, _QUERY_CHUNK)]


def _queries(lower: np.ndarray, upper: np.ndarray, lattice: tuple[np.ndarray, ...], bar=None) -> _Queries:
    """The covering lattice index boxes, split into the interpolated queries (at most 3 points per
    axis) and the covering reading every query has; two passes over chunks of queries (the first
    finds the sparse table's levels)."""
    n = lower.shape[-1]
    lo, hi = lower.reshape(-1, n), upper.reshape(-1, n)
    total = lo.shape[0]
    chunks = _query_chunks(total)
    counts, widest = np.ones(n, dtype=np.int64), np.ones(n, dtype=np.int64)
    for c in chunks:  # pass 1: the sparse table's levels per axis
        a, b, _ = _index_boxes(lo[c], hi[c], lattice)
        width = b - a + 1
        counts = np.maximum(counts, _levels(width).max(axis=0, initial=0) + 1)
        widest = np.maximum(widest, width.max(axis=0, initial=1))
        if bar is not None:
            bar.update(1)
    table = _Table.choose(lattice, [int(v) for v in counts])
    valid = np.empty(total, dtype=bool)
    is_small = np.empty(total, dtype=bool)
    corners = np.empty((1 << table.k, total), dtype=_index_dtype(table.size))
    free_a = np.empty((total, n - table.k), dtype=np.int32)
    free_b = np.empty((total, n - table.k), dtype=np.int32)
    level0 = tuple(int(v) for v in c_strides(tuple(p.size for p in lattice)))
    parts = []
    for c in chunks:  # pass 2: the reads of every query, the interpolation data of the small ones
        a, b, valid[c] = _index_boxes(lo[c], hi[c], lattice)
        width = b - a + 1
        small = np.all(width <= 3, axis=1)
        is_small[c] = small
        corners[:, c] = table.corners(a, b)
        free_a[c], free_b[c] = a[:, :n - table.k], b[:, :n - table.k]
        parts.append(_interpolated(a[small], width[small], lo[c][small], hi[c][small], lattice, level0))
        if bar is not None:
            bar.update(1)
    slot = np.zeros(total, dtype=np.int32)  # a query count below 2^31 (the lattice's memory check)
    slot[is_small] = np.arange(int(is_small.sum()), dtype=np.int32)
    small_part = _Interpolated(base=np.concatenate([q.base for q in parts]), width=np.concatenate([q.width for q in parts]),
                               t_lo=np.concatenate([q.t_lo for q in parts]), t_hi=np.concatenate([q.t_hi for q in parts]),
                               code=np.concatenate([q.code for q in parts]), strides=level0)
    free = tuple(int(v) for v in widest[:n - table.k])
    large = _Covering(a=free_a, b=free_b, levels=table.levels, corners=corners, max_width=free,
                      strides=tuple(int(table.strides[table.k + i]) for i in range(n - table.k)))
    return _Queries(valid=valid, is_small=is_small, slot=slot, small=small_part, large=large)


def _levels(width: np.ndarray) -> np.ndarray:
    """``floor(log2(width))`` per entry: the sparse-table level that covers a box of that width."""
    return np.floor(np.log2(np.maximum(width, 1))).astype(np.int64)


@dataclass(frozen=True)
class _Table:
    """The sparse table's layout: tables on the last ``k`` lattice axes (``levels`` each)."""

    k: int
    levels: tuple[int, ...]
    strides: np.ndarray
    size: int

    @classmethod
    def choose(cls, lattice, counts: list[int]) -> _Table:
        """Tables on the last axis always, on more while one table fits :data:`TABLE_BUDGET`."""
        n = len(lattice)
        points = int(np.prod([p.size for p in lattice], dtype=np.int64))
        k = 1
        while k < n and points * int(np.prod(counts[n - k - 1:])) * 8 <= TABLE_BUDGET:
            k += 1
        levels = tuple(counts[n - k:])
        shape = levels + tuple(p.size for p in lattice)
        return cls(k, levels, c_strides(shape), int(np.prod(shape, dtype=np.int64)))

    def corners(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """The ``2^k`` flat reads of each box ``a..b`` on the table axes (levels and positions)."""
        n, k = a.shape[1], self.k
        level = _levels(b - a + 1)
        out = np.zeros((1 << k, a.shape[0]), dtype=np.int64)
        for corner in range(1 << k):
            for j in range(k):
                i = n - k + j
                pos = a[:, i] if not corner >> j & 1 else b[:, i] - (1 << level[:, i]) + 1
                out[corner] += level[:, i] * self.strides[j] + pos * self.strides[k + i]
        return out


def _interpolated(a, width, lo, hi, lattice, strides) -> _Interpolated:
    n = a.shape[1]
    t_lo = np.zeros(a.shape, dtype=np.float32)
    t_hi = np.ones(a.shape, dtype=np.float32)
    for i, p in enumerate(lattice):
        wide = width[:, i] >= 2
        if not wide.any():
            continue
        ai = a[wide, i]
        cell_lo = p[ai], p[ai + 1]
        top = ai + width[wide, i] - 1  # b: the cell of hi is [b - 1, b]
        cell_hi = p[top - 1], p[top]
        with np.errstate(invalid="ignore", divide="ignore"):
            f_lo = (lo[wide, i] - cell_lo[0]) / (cell_lo[1] - cell_lo[0])
            f_hi = (hi[wide, i] - cell_hi[0]) / (cell_hi[1] - cell_hi[0])
        # outward: lo's point moves down, hi's up (float64 error < 4 u, far below a float32 step)
        t_lo[wide, i] = np.clip(np.nextafter(np.float32(f_lo), np.float32(-1.0)), 0.0, 1.0)
        t_hi[wide, i] = np.clip(np.nextafter(np.float32(f_hi), np.float32(2.0)), 0.0, 1.0)
    base = (a * np.asarray(strides, dtype=np.int64)).sum(axis=1) if n else np.zeros(0, np.int64)
    code = ((width - 1) * (3 ** np.arange(n, dtype=np.int64))).sum(axis=1)
    return _Interpolated(base=base.astype(_index_dtype(int(np.prod([p.size for p in lattice])))),
                         width=width.astype(np.int8), t_lo=t_lo, t_hi=t_hi, code=code,
                         strides=strides)

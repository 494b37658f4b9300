"""The worst-case readings of a robust abstraction's queries on the lattice tables.

A query ``(cell, input)`` reads the minimum of the lattice values over its covering lattice box
(:class:`_Covering`, by sparse tables), or, for small boxes, the exact minimum of the
multilinear interpolant over its enclosure (:class:`_Interpolated`); docs/theory/nonlinear.md,
section 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class _Covering:
    """Queries read as the minimum over their covering lattice box, by sparse tables.

    The last ``len(levels)`` lattice axes have sparse tables (``levels[j]`` levels each); a
    query reads ``2^len(levels)`` corners of them (``corners``: flat offsets of the levels and
    positions) and, on every other axis ``i``, the ``max_width[i]`` points from ``a_i`` (clipped
    at ``b_i``) at the table's ``strides[i]``.
    """

    a: np.ndarray
    b: np.ndarray
    levels: tuple[int, ...]
    corners: np.ndarray
    max_width: tuple[int, ...]
    strides: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class _Interpolated:
    """Queries whose covering box has at most 3 lattice points per axis: the exact minimum of
    the multilinear interpolant over ``R`` (docs/theory/nonlinear.md section 3).

    ``base``: flat index of the box's lowest lattice point (in the table's level-0 block);
    ``width`` (1..3) per axis; ``t_lo`` / ``t_hi``: where ``lo`` and ``hi`` lie in their lattice
    cells, as fractions rounded outward (``t_lo`` down, ``t_hi`` up; float32); ``code``: the
    width pattern, ``sum_i (width_i - 1) 3^i``; ``strides``: of the lattice axes in the table.
    """

    base: np.ndarray
    width: np.ndarray
    t_lo: np.ndarray
    t_hi: np.ndarray
    code: np.ndarray
    strides: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class _Queries:
    """Per (cell, input), in C order: valid (the covering box inside the lattice), the covering
    reading of every query (``large``), and for the small ones (``is_small``) the interpolated
    reading at position ``slot`` of ``small``."""

    valid: np.ndarray
    is_small: np.ndarray
    slot: np.ndarray
    small: _Interpolated
    large: _Covering

    @property
    def levels(self) -> tuple[int, ...]:
        return self.large.levels

    @property
    def size(self) -> int:
        return int(self.valid.size)


def _covering_minimum(flat: np.ndarray, q: _Covering, rows: np.ndarray | None) -> np.ndarray:
    """The minimum of the lattice values over each query's covering box (``rows``; None: all)."""
    if rows is None:
        a, b, corners = q.a, q.b, q.corners
    else:
        a, b, corners = q.a[rows], q.b[rows], q.corners[:, rows]
    count = corners.shape[1]
    best = np.full(count, np.inf)
    for offset in np.ndindex(*q.max_width):
        if not q.max_width:  # tables on every axis: the corners are the whole index
            for corner in corners:
                np.minimum(best, flat[corner], out=best)
            continue
        base = np.zeros(count, dtype=np.int64)
        for axis in range(len(q.max_width)):
            base += np.minimum(a[:, axis] + offset[axis], b[:, axis]).astype(np.int64) * q.strides[axis]
        for corner in corners:
            np.minimum(best, flat[base + corner], out=best)
    return best


def _interpolated_minimum(flat: np.ndarray, q: _Interpolated, rows: np.ndarray) -> np.ndarray:
    """``min`` of the multilinear interpolant over ``R``: at the points whose coordinates are
    ``lo_i``, the lattice point strictly inside (width 3) and ``hi_i`` (the vertices of ``R`` cut
    by the lattice cells), one width pattern at a time."""
    out = np.empty(rows.shape[0])
    n = q.width.shape[1]
    codes = q.code[rows]
    for code in np.unique(codes):
        sel = np.flatnonzero(codes == code)
        r = rows[sel]
        widths = [int(code) // 3**i % 3 + 1 for i in range(n)]
        index = q.base[r].astype(np.int64)
        index = index.reshape((-1,) + (1,) * n)
        for i, w in enumerate(widths):
            shape = [1] * (n + 1)
            shape[1 + i] = w
            index = index + (np.arange(w, dtype=np.int64) * q.strides[i]).reshape(shape)
        values = flat[index]  # (G, w_0, ..., w_{n-1})
        for i, w in enumerate(widths):
            axis = 1 + i
            if w == 1:
                continue
            shape = [-1] + [1] * (values.ndim - 1)
            t_lo = q.t_lo[r, i].astype(float).reshape(shape)
            t_hi = q.t_hi[r, i].astype(float).reshape(shape)
            v0, v1 = np.take(values, 0, axis=axis), np.take(values, 1, axis=axis)
            t_lo, t_hi = np.squeeze(t_lo, axis=axis), np.squeeze(t_hi, axis=axis)
            at_lo = v0 + t_lo * (v1 - v0)
            if w == 2:
                at_hi = v0 + t_hi * (v1 - v0)
                values = np.stack([at_lo, at_hi], axis=axis)
            else:
                v2 = np.take(values, 2, axis=axis)
                at_hi = v1 + t_hi * (v2 - v1)
                values = np.stack([at_lo, v1, at_hi], axis=axis)
        out[sel] = values.reshape(sel.size, -1).min(axis=1)
    return out

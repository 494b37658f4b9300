"""Uniform state grids and finite input sets (the discretization-based layer, docs/notes/method.md section 2).

A :class:`Grid` partitions a box (the state space X or a sub-box of it) into
``cells[0] x ... x cells[d-1]`` equal cells; the abstract states are the cell centres, in C
(row-major) order.  Everything outside the box maps to one extra *sink* index ``n_cells``.

Cells are half-open ``[lower + j h, lower + (j+1) h)`` except the last cell of each axis, which
also contains the upper face, so that the closed box is covered exactly once.

An :class:`InputGrid` is a finite set of inputs ``points (M, m)``; when built by
:meth:`InputGrid.from_box` it is a product grid and keeps its per-axis ``factors`` (the
separable max fast path of the tensor kernel needs them).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from numbers import Integral

import numpy as np

from .._validation import as_int, as_matrix
from .._validation import readonly_array as _readonly
from ..errors import InvalidValueError, ShapeError
from ..model import Box

__all__ = ["Grid", "InputGrid"]

#: Lattice indices are clipped to +-this (far outside any grid, well inside int64).
_FAR_INDEX = float(2**62)


def _check_counts(name: str, counts, dim: int) -> tuple[int, ...]:
    """Validate per-axis cell counts: ``dim`` positive integers (a scalar is broadcast)."""
    if isinstance(counts, Integral) and not isinstance(counts, bool):
        counts = (int(counts),) * dim
    try:
        items = tuple(counts)
    except TypeError:
        raise ShapeError(f"{name} must be an int or a sequence of {dim} ints, got {counts!r}") from None
    if len(items) != dim:
        raise ShapeError(f"{name} must have {dim} entries (one per axis), got {len(items)}: {items!r}")
    return tuple(as_int(f"{name}[{i}]", c, minimum=1) for i, c in enumerate(items))


@dataclass(frozen=True, eq=False, init=False)
class Grid:
    """Uniform grid of a box; abstract states are the cell centres (C order).

    Parameters
    ----------
    box : Box or (lower, upper)
        The gridded box; every axis must have positive width.
    cells : int or sequence of int
        Number of cells per axis (an int is used for every axis).

    Attributes
    ----------
    box : Box
    cells : tuple of int
        Cell counts per axis (also available as ``shape``).
    h : ndarray, shape (d,)
        Cell widths.
    axes : tuple of ndarray
        Cell-centre coordinates per axis.
    n_cells : int
        ``N = prod(cells)``; also the :attr:`sink` index.

    Raises
    ------
    ShapeError, InvalidValueError
        For a malformed box or cell counts.
    """

    box: Box
    cells: tuple[int, ...]
    h: np.ndarray = field(repr=False)
    axes: tuple[np.ndarray, ...] = field(repr=False)

    def __init__(self, box, cells):
        box = Box.coerce(box, name="grid box")
        counts = _check_counts("grid cells", cells, box.dim)
        flat = np.flatnonzero(box.width <= 0)
        if flat.size:
            i = int(flat[0])
            raise InvalidValueError(
                f"grid box must have positive width on every axis, axis {i} has width {box.width[i]}"
            )
        h = box.width / np.asarray(counts, dtype=float)
        axes = tuple(
            _readonly(box.lower[i] + (np.arange(c) + 0.5) * h[i]) for i, c in enumerate(counts)
        )
        object.__setattr__(self, "box", box)
        object.__setattr__(self, "cells", counts)
        object.__setattr__(self, "h", _readonly(h))
        object.__setattr__(self, "axes", axes)

    # ------------------------------------------------------------------ sizes
    @property
    def dim(self) -> int:
        """State dimension d."""
        return len(self.cells)

    @property
    def shape(self) -> tuple[int, ...]:
        """Cell counts per axis (same as ``cells``)."""
        return self.cells

    @functools.cached_property
    def n_cells(self) -> int:
        """Number of cells N."""
        return int(np.prod(self.cells, dtype=np.int64))

    @property
    def sink(self) -> int:
        """Flat index of the sink (everything outside the grid): ``n_cells``."""
        return self.n_cells

    @property
    def lower(self) -> np.ndarray:
        """Lower corner of the box."""
        return self.box.lower

    @property
    def upper(self) -> np.ndarray:
        """Upper corner of the box."""
        return self.box.upper

    # ---------------------------------------------------------------- geometry
    def cell_edges(self, axis: int) -> np.ndarray:
        """The float edges of the cells of ``axis`` (``n + 1``; the last is the grid's upper face):
        the exact cells that masses integrate over.

        Parameters
        ----------
        axis : int
        """
        edges = self.lower[axis] + self.h[axis] * np.arange(self.cells[axis] + 1)
        edges[-1] = self.upper[axis]
        return edges

    def centers(self) -> np.ndarray:
        """Cell centres, shape ``(N, d)``, in C order of the multi-index."""
        mesh = np.meshgrid(*self.axes, indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=-1)

    def centers_of(self, flat) -> np.ndarray:
        """Centres ``(..., d)`` of the given cells (the rows of :meth:`centers`, bit for bit).

        Parameters
        ----------
        flat : array_like of int, shape (...)
            Flat cell indices in ``0..N-1``.
        """
        f = np.asarray(flat)
        if f.dtype.kind not in "iu" or (f.size and (f.min() < 0 or f.max() >= self.n_cells)):
            self.to_multi(f)  # raises the message of a bad index
        return self._center_at((f[..., None] // self._strides) % self._counts)

    def _center_at(self, multi: np.ndarray) -> np.ndarray:
        """Centre of the lattice cell of per-axis index ``multi`` (inside the grid or not)."""
        return self.lower + (multi + 0.5) * self.h

    @functools.cached_property
    def _counts(self) -> np.ndarray:
        return np.asarray(self.cells, dtype=np.int64)

    @functools.cached_property
    def _strides(self) -> np.ndarray:
        """Element strides of the C-order flat index (``flat = multi @ strides``)."""
        return np.concatenate([np.cumprod(self._counts[:0:-1])[::-1], [1]]).astype(np.int64)

    def lattice_index(self, x) -> np.ndarray:
        """Per-axis index of the cell containing ``x`` on the infinite lattice extending the grid.

        ``floor((x - lower) / h)``, unbounded (negative or ``>= cells`` outside the grid; beyond
        ``2**62`` cells, or not finite, at ``+-2**62``, ``nan`` at -1: outside the grid too);
        points on the upper face of the box belong to the last cell.  Shape ``(..., d)``, int64.

        Parameters
        ----------
        x : array_like, shape (..., d)
        """
        p = self._points(x)
        q = np.floor((p - self.lower) / self.h)
        if not np.all(np.abs(q) < _FAR_INDEX):  # a diverged state (inf, nan, huge) lies far outside
            q = np.clip(np.nan_to_num(q, nan=-1.0), -_FAR_INDEX, _FAR_INDEX)
        j = q.astype(np.int64)
        j -= (p == self.upper) & (j == self._counts)  # the upper face belongs to the last cell
        return j

    def project(self, x) -> np.ndarray:
        """Flat index of the cell containing each point; ``sink`` (= N) outside the grid.

        Parameters
        ----------
        x : array_like, shape (..., d)

        Returns
        -------
        ndarray of int64, shape (...)
        """
        return self._flat_of(self.lattice_index(x))

    def locate(self, x) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`project` and the centre of each point's cell of the infinite lattice.

        The centres of points in the grid are their cells' (:meth:`centers_of`, bit for bit).

        Parameters
        ----------
        x : array_like, shape (..., d)

        Returns
        -------
        flat : ndarray of int64, shape (...)
            As :meth:`project`.
        centers : ndarray, shape (..., d)
        """
        j = self.lattice_index(x)
        return self._flat_of(j), self._center_at(j)

    def _flat_of(self, j: np.ndarray) -> np.ndarray:
        inside = ((j >= 0) & (j < self._counts)).all(axis=-1)
        return np.where(inside, j @ self._strides, self.sink)

    def nearest_cell(self, x) -> np.ndarray:
        """Flat index of the cell containing each point, or of the nearest cell outside the grid.

        The per-axis lattice index is clipped to the grid (the nearest cell in the max-norm sense
        of the index lattice; it is the containing cell for points of the box).

        Parameters
        ----------
        x : array_like, shape (..., d)

        Returns
        -------
        ndarray of int64, shape (...)
        """
        return np.clip(self.lattice_index(x), 0, self._counts - 1) @ self._strides

    def to_multi(self, flat) -> np.ndarray:
        """Multi-index ``(..., d)`` of flat cell indices (sink not allowed).

        Parameters
        ----------
        flat : array_like of int, shape (...)
            Flat cell indices in ``0..N-1``.
        """
        f = np.asarray(flat)
        if f.dtype.kind not in "iu":
            raise InvalidValueError(f"flat cell indices must be integers, got dtype {f.dtype}")
        bad = (f < 0) | (f >= self.n_cells)
        if np.any(bad):
            raise InvalidValueError(
                f"flat cell index {int(f[bad].ravel()[0])} is outside 0..{self.n_cells - 1}"
            )
        return np.stack(np.unravel_index(f, self.cells), axis=-1).astype(np.int64)

    def to_flat(self, multi) -> np.ndarray:
        """Flat index of multi-indices ``(..., d)``; raises for indices outside the grid.

        Parameters
        ----------
        multi : array_like of int, shape (..., d)
        """
        mi = np.asarray(multi)
        if mi.ndim == 0 or mi.shape[-1] != self.dim:
            raise ShapeError(f"multi-indices must have last dimension {self.dim}, got shape {mi.shape}")
        if mi.dtype.kind not in "iu":
            raise InvalidValueError(f"multi-indices must be integers, got dtype {mi.dtype}")
        bad = np.any((mi < 0) | (mi >= np.asarray(self.cells)), axis=-1)
        if np.any(bad):
            where = tuple(int(v) for v in mi[bad][0])
            raise InvalidValueError(f"multi-index {where} is outside the grid of shape {self.cells}")
        return np.ravel_multi_index(tuple(np.moveaxis(mi, -1, 0)), self.cells).astype(np.int64)  # pyright: ignore[reportReturnType]  # numpy stubs take a tuple of arrays for the scalar overload

    def cell_bounds(self, flat) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners ``(..., d)`` of the given cells.

        Parameters
        ----------
        flat : array_like of int, shape (...)
            Flat cell indices in ``0..N-1``.
        """
        j = self.to_multi(flat)
        lo = self.lower + j * self.h
        return lo, lo + self.h

    def _points(self, x) -> np.ndarray:
        p = np.asarray(x, dtype=float)
        if p.ndim == 0 or p.shape[-1] != self.dim:
            raise ShapeError(f"points for the grid must have last dimension {self.dim}, got shape {p.shape}")
        return p

    def __repr__(self):
        return f"Grid(box={self.box!r}, cells={self.cells})"


@dataclass(frozen=True, eq=False, init=False)
class InputGrid:
    """A finite set of inputs.

    Parameters
    ----------
    points : array_like, shape (M, m)
        The inputs (a 1-D array is read as M scalar inputs).
    factors : tuple of 1-D arrays, optional
        Set by :meth:`from_box`: the per-axis values when ``points`` is their product grid
        in C order.  Leave it ``None`` for an explicit list.

    Attributes
    ----------
    points : ndarray (M, m), read-only
    factors : tuple of ndarray or None
    """

    points: np.ndarray
    factors: tuple[np.ndarray, ...] | None = None

    def __init__(self, points, factors=None):
        p = np.array(points, dtype=float)
        if p.ndim == 1:
            p = p[:, None]
        pts = as_matrix("input points", p)
        if pts.shape[0] == 0:
            raise ShapeError("input points must hold at least one input, got shape (0, m)")
        if factors is not None:
            factors = tuple(_readonly(np.asarray(f, dtype=float).ravel()) for f in factors)
            if len(factors) != pts.shape[1]:
                raise ShapeError(
                    f"input factors must have one entry per input axis ({pts.shape[1]}), got {len(factors)}"
                )
            product = np.stack([m.ravel() for m in np.meshgrid(*factors, indexing="ij")], axis=-1)
            if product.shape != pts.shape or not np.array_equal(product, pts):
                raise InvalidValueError("input points are not the C-order product of the given factors")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "factors", factors)

    @classmethod
    def from_box(cls, box, counts) -> InputGrid:
        """Product grid of the centres of a uniform partition of ``box`` (``counts`` per axis).

        Parameters
        ----------
        box : Box or (lower, upper)
        counts : int or sequence of int
            Values per input axis (an int is used for every axis).
        """
        box = Box.coerce(box, name="input box")
        counts = _check_counts("input counts", counts, box.dim)
        factors = tuple(
            box.lower[i] + (np.arange(c) + 0.5) * (box.width[i] / c) for i, c in enumerate(counts)
        )
        product = np.stack([m.ravel() for m in np.meshgrid(*factors, indexing="ij")], axis=-1)
        return cls(product, factors=factors)

    @property
    def n_inputs(self) -> int:
        """Number of inputs M."""
        return int(self.points.shape[0])

    @property
    def dim(self) -> int:
        """Input dimension m."""
        return int(self.points.shape[1])

    @property
    def is_product(self) -> bool:
        """Whether the per-axis factors are known (product grid in C order)."""
        return self.factors is not None

    @property
    def counts(self) -> tuple[int, ...] | None:
        """Values per axis of a product grid, else ``None``."""
        return None if self.factors is None else tuple(len(f) for f in self.factors)

    def __len__(self):
        return self.n_inputs

    def __repr__(self):
        kind = f"product {self.counts}" if self.is_product else "explicit"
        return f"InputGrid(M={self.n_inputs}, m={self.dim}, {kind})"

"""Gaussian noise on the grid axes: the noise model (docs/notes/method.md section 2, eq:model_MLAbsLTI).

Independent covariance blocks and the sound masses of a window of cells: per-axis interval
masses (``_normal``), bivariate rectangle masses (``_bivariate``) and the conditioning bound of
blocks of three or more axes (``_conditioning``).  A computed mass never exceeds the true one.
Derivations and error bounds: ``docs/theory/correlated_noise.md``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from .._numerics import UNIT_ROUNDOFF, unit_scale
from .._validation import readonly_array
from ..errors import InvalidValueError
from ._bivariate import bivariate_rectangle_masses
from ._conditioning import (
    _ROW_CHUNK_ENTRIES,
    _conditioned_evaluations,
    _conditioned_masses,
    _conditioning_plan,
    _row_groups,
    gaussian_tv_bound,
    pair_corners,
)
from ._normal import ellipse_radius, normal_interval_mass, tail_halfwidth

__all__ = ["NoiseModel", "noise_blocks"]


# --------------------------------------------------------------------------------------------
# covariance blocks and the noise model
# --------------------------------------------------------------------------------------------
_SMALLEST_SUBNORMAL = 2.0**-1074


def noise_blocks(cov) -> list[tuple[int, ...]]:
    """Independent blocks (sorted axis tuples) of a covariance: components of its non-zero graph.

    Parameters
    ----------
    cov : array_like (n, n)
    """
    pattern = sparse.csr_matrix(np.asarray(cov) != 0.0)
    n_comp, labels = connected_components(pattern, directed=False)
    return [tuple(int(i) for i in np.flatnonzero(labels == c)) for c in range(n_comp)]


class NoiseModel:
    """The successor noise ``N(0, cov)`` in grid coordinates, split into independent blocks.

    Parameters
    ----------
    cov : array_like (d, d)
        Noise covariance ``Bw Bw^T``.
    truncation : float
        Per-axis tail mass allowed outside a window; correlated pairs also drop the rectangles
        outside the ellipse of mass ``truncation`` (:func:`ellipse_radius`).
    cov_error : array_like (d, d), optional
        An entrywise bound on how far ``cov`` (computed) lies from the exact covariance; the
        masses of a correlated block are then lowered by the total variation this allows
        (:meth:`from_noise_matrix` gives it for ``Bw Bw^T``).  Default: ``cov`` is exact.

    Attributes
    ----------
    cov : ndarray (d, d), read-only
    sigma : ndarray (d,), read-only
        Per-axis standard deviations.
    blocks : tuple of tuple of int
        Axes of the independent blocks (connected components of the non-zero pattern).
    truncation : float
    radius : float
        Mahalanobis radius of the ellipse for correlated pairs.
    """

    def __init__(self, cov, truncation: float, *, cov_error=None):
        cov = np.asarray(cov, dtype=float)
        self.cov = readonly_array(cov)
        self.cov_error = None if cov_error is None else readonly_array(np.abs(np.asarray(cov_error, dtype=float)))
        self.sigma = readonly_array(np.sqrt(np.clip(np.diag(cov), 0.0, None)))
        self.blocks = tuple(noise_blocks(cov))
        self.truncation = float(truncation)
        self.radius = ellipse_radius(self.truncation)
        for blk in self.blocks:
            if len(blk) >= 2:
                sub = cov[np.ix_(blk, blk)]
                if np.linalg.eigvalsh(sub).min() <= 0.0:
                    raise InvalidValueError(
                        f"noise covariance block on axes {blk} is singular; a correlated block must be "
                        "positive definite"
                    )
        # per correlated block: the power of two that brings it to unit size (its largest variance
        # in [1/4, 1)), and the total variation to the exact covariance (0 when cov is exact)
        self._scale = {blk: unit_scale(math.sqrt(float(np.max(np.diag(cov[np.ix_(blk, blk)])))))
                       for blk in self.blocks if len(blk) >= 2}
        self._exactness_loss = {blk: self._total_variation_loss(blk) for blk in self._scale}

    @classmethod
    def from_noise_matrix(cls, Bw, truncation: float) -> NoiseModel:
        """The noise ``Bw w``, ``w ~ N(0, I)``: ``cov = Bw Bw^T`` as computed, with its rounding bound
        ``gamma_k |Bw| |Bw|^T`` (``k`` columns, ``gamma_k = k u / (1 - k u)``, any order of the sums).

        Parameters
        ----------
        Bw : array_like (d, k)
        truncation : float
        """
        Bw = np.asarray(Bw, dtype=float)
        k = Bw.shape[1]
        gamma = k * UNIT_ROUNDOFF / (1.0 - k * UNIT_ROUNDOFF)
        # relative rounding of the k products and sums, and an absolute 2^-1074 per product that
        # underflows (cov_error's own products are rounded up by the factor)
        error = gamma * (np.abs(Bw) @ np.abs(Bw).T) * (1.0 + 4.0 * UNIT_ROUNDOFF) + k * _SMALLEST_SUBNORMAL
        return cls(Bw @ Bw.T, truncation, cov_error=error)

    @property
    def dim(self) -> int:
        return int(self.cov.shape[0])

    @property
    def is_diagonal(self) -> bool:
        """Whether every block is a single axis (a product of per-axis masses)."""
        return all(len(b) == 1 for b in self.blocks)

    def halfwidths(self, h) -> tuple[int, ...]:
        """Window half-width per axis (cells of width ``h``), see :func:`tail_halfwidth`.

        Parameters
        ----------
        h : array_like (d,)
            Cell widths.
        """
        return tuple(tail_halfwidth(float(self.sigma[i]), float(h[i]), self.truncation) for i in range(self.dim))

    def block_masses(self, block: tuple, edges: list, used=None) -> np.ndarray:
        """Sound rectangle masses of one block.

        Parameters
        ----------
        block : tuple of int
            One of :attr:`blocks`.
        edges : list of ndarray (R, E_a)
            Increasing cell edges relative to the mean, one array per axis of the block.
        used : list of ndarray of bool (R, E_a - 1), optional
            The cells wanted per axis and row; a correlated block computes only the rectangles of
            wanted cells (the others get 0; the wanted ones do not depend on them).  Default: all.

        Returns
        -------
        ndarray (R, E_a0 - 1, ...)
        """
        if len(block) == 1:
            e = np.asarray(edges[0], dtype=float)
            return normal_interval_mass(e[:, :-1], e[:, 1:], float(self.sigma[block[0]]))
        cov, edges = self._unit_block(block, edges)
        if len(block) == 2:
            return self._for_the_exact_covariance(block, bivariate_rectangle_masses(cov, edges[0], edges[1],
                                                                                    radius=self.radius, used=used))
        plan = _conditioning_plan(cov, tuple(e.shape[1] - 1 for e in edges))
        out = np.zeros((edges[0].shape[0],) + tuple(e.shape[1] - 1 for e in edges))
        for batch in _wanted_boxes(edges, used, plan[0][0]):
            for rows in self._row_chunks(batch.edges, batch.used, plan):
                part = _conditioned_masses(cov, [e[rows] for e in batch.edges], plan, self.radius,
                                           None if batch.used is None else [_rows_of(u, rows) for u in batch.used])
                out[batch.place(rows)] = part
        return self._for_the_exact_covariance(block, out)

    def _unit_block(self, block: tuple, edges: list) -> tuple[np.ndarray, list]:
        """A correlated block's covariance and edges scaled by a power of two to unit size (exact: masses
        do not change when the covariance and the edges scale together), so that no product
        underflows or overflows."""
        scale = self._scale[block]
        return self.cov[np.ix_(block, block)] * (scale * scale), [np.asarray(e, dtype=float) * scale for e in edges]

    def _row_chunks(self, edges: list, used, plan: list) -> list:
        """Rows of a 3+ block per chunk of the conditioning bound: at most :data:`_ROW_CHUNK_ENTRIES`
        floats each, the rows whose inner edges are equal (they share the inner masses at the
        common nodes, :func:`_node_windows`) in one chunk where a group fits."""
        R = edges[0].shape[0]
        cells = tuple(e.shape[1] - 1 for e in edges)
        step = max(1, _ROW_CHUNK_ENTRIES // max(1, self._conditioning_entries(plan, cells)))
        if R <= step:
            return [np.arange(R)]
        rest = [i for i in range(len(edges)) if i != plan[0][0]]
        groups = _row_groups([edges[i] for i in rest] + [np.asarray(used[i], dtype=bool) for i in rest
                                                         if used is not None and used[i] is not None])
        order = np.argsort(groups, kind="stable")
        sorted_groups = groups[order]
        starts = np.flatnonzero(np.concatenate([[True], sorted_groups[1:] != sorted_groups[:-1]]))
        chunks, s = [], 0
        while s < R:
            limit = s + step
            if limit >= R:
                end = R
            else:
                last = int(starts[np.searchsorted(starts, limit, side="right") - 1])
                end = last if last > s else limit  # a group larger than a chunk is split
            chunks.append(order[s:end])
            s = end
        return chunks

    def _total_variation_loss(self, block: tuple) -> float:
        """What a mass of ``block`` under the computed covariance may exceed the exact one by (0: exact)."""
        if self.cov_error is None:
            return 0.0
        idx = np.ix_(block, block)
        tv = gaussian_tv_bound(np.asarray(self.cov[idx]), np.asarray(self.cov_error[idx]))
        return 0.0 if tv == 0.0 else tv * (1.0 + 8.0 * UNIT_ROUNDOFF) + 4.0 * UNIT_ROUNDOFF

    def _for_the_exact_covariance(self, block: tuple, masses: np.ndarray) -> np.ndarray:
        """Masses of the computed covariance lowered by the total variation to the exact one."""
        loss = self._exactness_loss[block]
        return masses if loss == 0.0 else np.fmax(masses - loss, 0.0)

    def window_masses(self, edges: list, used=None) -> np.ndarray:
        """Rectangle masses of the whole window: the product over the blocks.

        Parameters
        ----------
        edges : list of ndarray (R, E_i)
            Cell edges relative to the mean, one array per grid axis.
        used : list of ndarray of bool (R, E_i - 1), optional
            The cells wanted per axis and row (:meth:`block_masses`); the others may get 0.

        Returns
        -------
        ndarray (R, E_0 - 1, ..., E_{d-1} - 1)
        """
        d = self.dim
        R = np.asarray(edges[0]).shape[0]
        masses = np.ones((R,) + (1,) * d)
        for blk in self.blocks:
            part = self.block_masses(blk, [edges[a] for a in blk], None if used is None else [used[a] for a in blk])
            shape = [R] + [1] * d
            for a in blk:
                shape[1 + a] = np.asarray(edges[a]).shape[1] - 1
            masses = masses * part.reshape(shape)
        return masses

    def cdf_evaluations(self, edges: list, used=None, limit: int | None = None) -> int:
        """Bivariate CDF values :meth:`window_masses` computes for these edges (and wanted cells): the
        corners of the wanted rectangles of every pair window, one window per distinct node window
        of the conditioning bound; the ellipse trimming evaluates fewer.

        Parameters
        ----------
        edges, used :
            As in :meth:`window_masses`.
        limit : int, optional
            Stop counting (return the partial count, a lower bound) once it exceeds ``limit``.
        """
        total = 0
        for blk in self.blocks:
            if len(blk) < 2:
                continue
            sub_used = None if used is None else [np.asarray(used[a], dtype=bool) for a in blk]
            if len(blk) == 2:
                total += pair_corners(np.shape(edges[blk[0]]), np.shape(edges[blk[1]]), sub_used)
                if limit is not None and total > limit:
                    return int(total)
                continue
            cov, sub = self._unit_block(blk, [edges[a] for a in blk])
            plan = _conditioning_plan(cov, tuple(e.shape[1] - 1 for e in sub))
            for batch in _wanted_boxes(sub, sub_used, plan[0][0]):
                for rows in self._row_chunks(batch.edges, batch.used, plan):
                    total += _conditioned_evaluations(cov, [e[rows] for e in batch.edges], plan,
                                                      None if batch.used is None else [_rows_of(u, rows) for u in batch.used])
                    if limit is not None and total > limit:
                        return int(total)
        return int(total)

    def temporary_floats(self, n_rows: int, cells) -> int:
        """Floats alive at once while :meth:`window_masses` computes ``n_rows`` rows (estimate).

        Parameters
        ----------
        n_rows : int
        cells : sequence of int
            Window cells per axis.
        """
        total = 0
        for blk in self.blocks:
            sub = tuple(int(cells[a]) for a in blk)
            if len(blk) == 2:
                total += 3 * int(n_rows) * (sub[0] + 1) * (sub[1] + 1)  # corners, masks, masses
            elif len(blk) > 2:
                per_row = self._conditioning_entries(_conditioning_plan(self.cov[np.ix_(blk, blk)], sub), sub)
                total += min(int(n_rows) * per_row, max(per_row, _ROW_CHUNK_ENTRIES))  # chunked rows
        return total

    @staticmethod
    def _conditioning_evaluations(plan: list, cells: tuple) -> int:
        counts = list(cells)
        rows = 1
        for j, extra in plan:
            rows *= counts[j] + 1 + extra
            counts.pop(j)
        return rows * (counts[0] + 1) * (counts[1] + 1)

    @classmethod
    def _conditioning_entries(cls, plan: list, cells: tuple) -> int:
        """Floats alive per row of the conditioning bound (the deepest level dominates)."""
        return 4 * cls._conditioning_evaluations(plan, cells)


# --------------------------------------------------------------------------------------------
# the wanted cells of a 3+ block as dense boxes
# --------------------------------------------------------------------------------------------
def _rows_of(mask, rows):
    return None if mask is None else mask[rows]


class _WantedBox:
    """Rows whose wanted cells are, on every axis but the conditioning one, a run of the same length:
    their edges cut to the runs (the dense sub-windows), the conditioning axis's wanted cells, and
    where the sub-windows lie in the rows' windows."""

    def __init__(self, rows: np.ndarray, edges: list, used, starts: list):
        self.rows, self.edges, self.used, self.starts = rows, edges, used, starts

    def place(self, chunk: np.ndarray) -> tuple:
        """Index of the chunk's sub-windows (rows ``self.rows[chunk]``) in the block's output."""
        d = len(self.edges)
        index = [self.rows[chunk].reshape((-1,) + (1,) * d)]
        for a in range(d):
            shape = [1] * (d + 1)
            n = self.edges[a].shape[1] - 1
            shape[1 + a] = n
            run = np.arange(n).reshape(shape)
            index.append(run if self.starts[a] is None else self.starts[a][chunk].reshape((-1,) + (1,) * d) + run)
        return tuple(index)


def _wanted_boxes(edges: list, used, j: int) -> list:
    """The rows of a 3+ block in :class:`_WantedBox` batches (the wanted cells of every axis but ``j``
    contiguous in each row, as in a grid; else one batch with the masks).  A cell's bound reads
    only its own sub-intervals and inner rectangles (docs/theory/correlated_noise.md section 7), so
    the cut windows give the wanted cells their masses; the rows wanting none are left out."""
    R = edges[0].shape[0]
    everything = _WantedBox(np.arange(R), edges, used, [None] * len(edges))
    if used is None:
        return [everything]
    runs = {}
    for i, u in enumerate(used):
        if i == j or u is None:
            continue
        u = np.asarray(u, dtype=bool)
        rises = u[:, 0].astype(np.int64) + (np.diff(u.astype(np.int8), axis=1) == 1).sum(axis=1)
        if np.any(rises > 1):
            return [everything]  # not one run per row: the masks
        runs[i] = (np.argmax(u, axis=1), u.sum(axis=1))
    if not runs:
        return [everything]
    keep = np.all([n > 0 for _, n in runs.values()], axis=0)
    if used[j] is not None:
        keep &= np.asarray(used[j], dtype=bool).any(axis=1)
    lengths = np.stack([n for _, n in runs.values()], axis=1)[keep]
    kept = np.flatnonzero(keep)
    boxes = []
    for cells in np.unique(lengths, axis=0):
        rows = kept[np.all(lengths == cells, axis=1)]
        sub_edges, starts = [], []
        for i, e in enumerate(edges):
            if i in runs:
                first = runs[i][0][rows]
                sub_edges.append(np.take_along_axis(e[rows], first[:, None] + np.arange(runs[i][1][rows[0]] + 1), axis=1))
                starts.append(first)
            else:
                sub_edges.append(e[rows])
                starts.append(None)
        sub_used = [None if (i in runs or used[i] is None) else np.asarray(used[i], dtype=bool)[rows]
                    for i in range(len(edges))]
        boxes.append(_WantedBox(rows, sub_edges, sub_used, starts))
    return boxes

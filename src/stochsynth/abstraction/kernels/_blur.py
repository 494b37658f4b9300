"""Blurs of the tensor kernel: the value array spread by the noise masses around every sub-lattice point.

:class:`Blur` is the extension point; :class:`SeparableBlur` (diagonal covariance: banded products
per axis, on the rows the gathers read) is here, :class:`~._fft_blur.FFTBlur` (any covariance:
n-D kernels and FFT correlation) in ``_fft_blur``, and :func:`~._fft_blur.blur_class` chooses one
for the ``convolution`` option.  Derivations: ``docs/theory/kernels.md`` section 3.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import ClassVar

import numpy as np

from .._grid import Grid
from .._noise import NoiseModel
from .._normal import normal_interval_mass

__all__ = ["Lattice", "Blur", "SeparableBlur"]

#: Per-block cost (entries) when choosing the height of the banded blur blocks.
_BLOCK_OVERHEAD = 4096


class Lattice:
    """The padded sub-lattice a blur writes (the layout of :class:`TensorKernel`'s notes).

    Parameters
    ----------
    grid : Grid
    k : int
        Sub-lattice factor.
    L : tuple of int
        Noise window half-width per axis (cells).

    Attributes
    ----------
    S : tuple of int
        ``n_i + 2 L_i + 1``: the lattice cells of one sub-lattice offset, the sentinel last.
    G : tuple of int
        ``k S_i``: the entries of the blurred array along axis i.
    delta : ndarray (k,)
        Offset of each sub-lattice point from the centre of its cell (cell widths).
    """

    def __init__(self, grid: Grid, k: int, L: tuple[int, ...]):
        self.grid, self.k, self.L = grid, k, L
        self.S = tuple(n + 2 * v + 1 for n, v in zip(grid.cells, L))
        self.G = tuple(k * s for s in self.S)
        self.delta = (np.arange(k) + 0.5) / k - 0.5


class Blur(abc.ABC):
    """Blurred values ``Wb`` of shape ``(..., k S_1, ..., k S_d)`` for one noise model.

    Parameters
    ----------
    lattice : Lattice
    noise : NoiseModel

    Attributes
    ----------
    name : str
        The resolved ``convolution`` option: ``"separable"`` or ``"fft"``.
    axis_kernels : list of ndarray (k, 2 L_i + 1)
        Per axis: mass of cell ``j + t`` around the sub-lattice point of offset r.
    """

    name: ClassVar[str]

    def __init__(self, lattice: Lattice, noise: NoiseModel):
        self.lattice = lattice
        self.axis_kernels = [self._axis_kernel(float(noise.sigma[i]), i) for i in range(lattice.grid.dim)]

    @classmethod
    def build(cls, lattice: Lattice, noise: NoiseModel, read_rows: Callable[[int], np.ndarray]) -> Blur:
        """The blur of ``noise`` on ``lattice``.

        Parameters
        ----------
        lattice : Lattice
        noise : NoiseModel
        read_rows : callable
            ``read_rows(axis)``: the sorted combined indices of axis ``axis`` that some gather
            reads (used by a blur that computes those rows only).
        """
        return cls(lattice, noise)

    @classmethod
    def check_size(cls, grid: Grid, noise: NoiseModel, sublattice: int) -> int:
        """Raise :class:`AbstractionSizeError` where the blur's own arrays would exceed a budget
        (here none); the bytes of the kernels it keeps (here the per-axis ones, counted as 0).

        Parameters
        ----------
        grid : Grid
        noise : NoiseModel
        sublattice : int
        """
        return 0

    def _axis_kernel(self, sigma: float, axis: int) -> np.ndarray:
        """``(k, 2L+1)``: mass of cell ``j + t`` around the sub-lattice point of offset r."""
        lat = self.lattice
        h, L = float(lat.grid.h[axis]), lat.L[axis]
        a = (np.arange(-L, L + 1)[None, :] - 0.5 - lat.delta[:, None]) * h
        K = normal_interval_mass(a, a + h, sigma)
        for r in range(lat.k):  # offsets r and k-1-r are mirror images: keep the smaller mass
            mirror = K[lat.k - 1 - r, ::-1]
            K[r] = np.minimum(K[r], mirror)
        return K

    @property
    def summed_terms(self) -> int:
        """One axis after the other: ``sum(2 L_i + 1)`` (an FFT blur also subtracts its own margin)."""
        return int(sum(2 * int(L) + 1 for L in self.lattice.L))

    def shortfall(self) -> float:
        """How far below the exact correlation of values in [0, 1] a blurred value may lie, beyond the
        rounding of :attr:`summed_terms` (0: nothing is subtracted)."""
        return 0.0

    @abc.abstractmethod
    def blurred(self, W: np.ndarray) -> np.ndarray:
        """``Wb`` of shape ``(..., k S_1, ..., k S_d)``; the sentinel entries are exactly 0.

        Parameters
        ----------
        W : ndarray (..., N)
        """

    @abc.abstractmethod
    def kernel(self, r) -> np.ndarray:
        """The n-D kernel (``prod(2L_i+1)``) for the sub-lattice offsets ``r``.

        Parameters
        ----------
        r : sequence of int (d,)
        """

    def peak_bytes(self, batch: int) -> int | None:
        """Peak bytes of :meth:`blurred` on ``batch`` value arrays; ``None``: not counted (the generic estimate applies).

        Parameters
        ----------
        batch : int
        """
        return None

    def _padded(self, W: np.ndarray) -> np.ndarray:
        """``W`` on the lattice of one offset: ``(..., S_1, ..., S_d)``, zero outside the grid."""
        lat, b = self.lattice, W.ndim - 1
        return np.pad(W.reshape(W.shape[:-1] + lat.grid.cells), [(0, 0)] * b + [(L, L + 1) for L in lat.L])


class SeparableBlur(Blur):
    """Per-axis blur as banded matrix products, on the rows some gather reads only.

    Needs a diagonal covariance.  Owns the read rows of every axis and the band blocks of each
    axis's blur matrix.

    Parameters
    ----------
    lattice : Lattice
    noise : NoiseModel
    read : list of ndarray of int
        Per axis, the sorted combined indices ``r S + e`` some gather reads (no sentinel).
    """

    name = "separable"

    def __init__(self, lattice: Lattice, noise: NoiseModel, read: list[np.ndarray]):
        super().__init__(lattice, noise)
        self.read = read
        self.bands = [self._band_blocks(i, rows) for i, rows in enumerate(read)]
        self._scatter = None

    @classmethod
    def build(cls, lattice: Lattice, noise: NoiseModel, read_rows: Callable[[int], np.ndarray]) -> SeparableBlur:
        return cls(lattice, noise, [read_rows(i) for i in range(lattice.grid.dim)])

    def kernel(self, r) -> np.ndarray:
        d, L = self.lattice.grid.dim, self.lattice.L
        K = np.ones((1,) * d)
        for i, ri in enumerate(r):
            shape = [1] * d
            shape[i] = 2 * L[i] + 1
            K = K * self.axis_kernels[i][ri].reshape(shape)
        return K

    # --- the blur matrices ---------------------------------------------------------------------
    def _axis_blur_rows(self, axis: int, rows: np.ndarray, c0: int, c1: int) -> np.ndarray:
        """Blur matrix of axis ``axis`` on the combined ``rows`` and source cells ``c0..c1-1``.

        Entry ``[row, b - c0]`` is ``K_r[b - j + L]`` (0 outside the kernel window) for the row
        ``r S + e`` with ``j = e - L``.
        """
        S, L = self.lattice.S[axis], self.lattice.L[axis]
        r, e = np.divmod(rows, S)
        j = e - L  # lattice cell of the snapped mean
        t = np.arange(c0, c1)[None, :] - j[:, None] + L  # kernel tap for each (row, source cell)
        valid = (t >= 0) & (t <= 2 * L)
        K = self.axis_kernels[axis]
        return np.where(valid, K[r[:, None], np.clip(t, 0, 2 * L)], 0.0)

    def _band_blocks(self, axis: int, rows: np.ndarray) -> list:
        """Split the blur matrix of one axis into row blocks with their column band.

        Returns ``(r0, r1, c0, c1, T_block)`` tuples: rows ``r0..r1-1`` of the restricted
        matrix only touch source cells ``c0..c1-1`` (the band ``j - L .. j + L``).  Blocks do
        not mix sub-lattice offsets; the block height minimises the stored entries plus a
        per-block overhead (about one 64 x 64 block).
        """
        S, L, n = self.lattice.S[axis], self.lattice.L[axis], self.lattice.grid.cells[axis]
        r_of_row, e = np.divmod(rows, S)
        j = e - L
        groups = np.split(np.arange(rows.size), np.flatnonzero(np.diff(r_of_row)) + 1)

        def spans(height):
            out = []
            for grp in groups:
                for start in range(0, grp.size, height):
                    blk = grp[start:start + height]
                    c0 = int(max(0, j[blk].min() - L))
                    c1 = int(min(n, j[blk].max() + L + 1))
                    out.append((int(blk[0]), int(blk[-1]) + 1, c0, max(c0, c1)))
            return out

        candidates = [spans(hgt) for hgt in (16, 32, 64, 128, 256, max(1, rows.size))]
        best = min(candidates, key=lambda sp: sum((r1 - r0) * (c1 - c0) + _BLOCK_OVERHEAD for r0, r1, c0, c1 in sp))
        return [(r0, r1, c0, c1, self._axis_blur_rows(axis, rows[r0:r1], c0, c1)) for r0, r1, c0, c1 in best]

    # --- the blur ------------------------------------------------------------------------------
    def compact(self, W: np.ndarray, pad: bool = False) -> np.ndarray:
        """The blur on the read rows only: shape ``(..., R_1, ..., R_d)``.

        Entry ``[..., a_1, .., a_d]`` is the blur at the combined indices ``read[i][a_i]``.  With
        ``pad`` every axis gets one extra trailing entry that is exactly 0 (``R_i + 1``): the
        target of gathers that read a row outside the read rows (the sentinel).

        Parameters
        ----------
        W : ndarray (..., N)
        pad : bool
        """
        batch = W.shape[:-1]
        Z = W.reshape((-1,) + self.lattice.grid.cells)
        for i in range(self.lattice.grid.dim):
            Z = _banded_axis_product(Z, 1 + i, self.bands[i], self.read[i].size, pad=pad)
        return Z.reshape(batch + Z.shape[1:])

    def blurred(self, W: np.ndarray) -> np.ndarray:
        """:meth:`compact` scattered into the whole lattice; rows never read stay 0.

        Entry ``(r S_i + e)`` along axis i is ``sum_b K_r[b - j + L] X[b]`` with ``j = e - L``,
        identical (up to summation order) to :meth:`correlated` on the read rows.

        Parameters
        ----------
        W : ndarray (..., N)
        """
        Z = self.compact(W)
        out = np.zeros(W.shape[:-1] + self.lattice.G)
        out[(Ellipsis,) + self._scatter_index()] = Z
        return out

    def correlated(self, W: np.ndarray) -> np.ndarray:
        """Reference blur by ``ndimage.correlate1d`` on the whole padded lattice.

        Parameters
        ----------
        W : ndarray (..., N)
        """
        from scipy import ndimage  # lazy: scipy.ndimage, ~20 ms of every start-up (docs/architecture.md)

        lat, b = self.lattice, W.ndim - 1
        X = self._padded(W)
        for i in range(lat.grid.dim):
            parts = [
                ndimage.correlate1d(X, self.axis_kernels[i][r], axis=b + i, mode="constant")
                for r in range(lat.k)
            ]
            X = np.concatenate(parts, axis=b + i) if lat.k > 1 else parts[0]
        return X

    def _scatter_index(self) -> tuple:
        """Index of the read rows in the full blurred array: slices where they are contiguous."""
        if self._scatter is None:
            rows = self.read
            if all(r.size and r[-1] - r[0] + 1 == r.size for r in rows):
                self._scatter = tuple(slice(int(r[0]), int(r[-1]) + 1) for r in rows)
            else:
                self._scatter = np.ix_(*rows)
        return self._scatter

    # --- the compact layout --------------------------------------------------------------------
    def compact_shape(self, pad: bool) -> tuple[int, ...]:
        """Shape ``(R_1 [+ 1], ..., R_d [+ 1])`` of one :meth:`compact` blur.

        Parameters
        ----------
        pad : bool
        """
        return tuple(int(rows.size) + int(pad) for rows in self.read)

    def compact_position(self, axis: int, index: np.ndarray) -> np.ndarray:
        """Positions of the combined indices ``index`` of axis ``axis`` in the read rows.

        An index outside the read rows (the sentinel) maps to ``R_i``, the 0 pad.

        Parameters
        ----------
        axis : int
        index : ndarray of int
        """
        rows = self.read[axis]
        lookup = np.full(self.lattice.G[axis], rows.size, dtype=np.intp)
        lookup[rows] = np.arange(rows.size)
        return lookup[index]

    def compact_bytes(self, batch: int, pad: bool) -> int:
        """Peak bytes of :meth:`compact` on ``batch`` value arrays: input and output of one axis.

        Parameters
        ----------
        batch : int
        pad : bool
        """
        cells = [int(c) for c in self.lattice.grid.cells]
        rows = list(self.compact_shape(pad))
        d = len(cells)
        blur = [batch * int(np.prod(rows[:i] + cells[i:], dtype=np.int64)) for i in range(d + 1)]
        return max(blur[i] + blur[i + 1] for i in range(d)) * 8

    def peak_bytes(self, batch: int) -> int:
        """:meth:`compact_bytes`, then the compact blur and the whole lattice it is scattered into.

        Parameters
        ----------
        batch : int
        """
        Z = batch * int(np.prod(self.compact_shape(False), dtype=np.int64))
        full = batch * int(np.prod(self.lattice.G, dtype=np.int64))
        return max(self.compact_bytes(batch, False), (Z + full) * 8)


def _banded_axis_product(Z: np.ndarray, axis: int, blocks: list, n_rows: int, *, pad: bool) -> np.ndarray:
    """``out[.., r, ..] = sum_b T[r, b] Z[.., b, ..]`` along ``axis`` with ``T`` given by band blocks.

    ``Z`` is C-contiguous; the product is done on the ``(P, n, Q)`` view (``Q = 1`` for the
    last axis: one GEMM ``Z[:, band] @ T_block^T`` per block, else ``T_block @ Z[p, band, :]``).
    With ``pad`` the result gets one extra trailing entry along ``axis`` (and keeps the pads of
    the axes before it), set to 0.
    """
    shape = Z.shape
    P = int(np.prod(shape[:axis], dtype=np.int64))
    Q = int(np.prod(shape[axis + 1:], dtype=np.int64))
    R = n_rows + (1 if pad else 0)
    out = np.empty((P, R, Q))
    if pad:
        out[:, n_rows, :] = 0.0
    Z3 = Z.reshape(P, shape[axis], Q)
    if Q == 1:
        Z2, out2 = Z3[:, :, 0], out[:, :, 0]
        for r0, r1, c0, c1, Tb in blocks:
            out2[:, r0:r1] = Z2[:, c0:c1] @ Tb.T
    else:
        for r0, r1, c0, c1, Tb in blocks:
            np.matmul(Tb, Z3[:, c0:c1, :], out=out[:, r0:r1, :])
    return out.reshape(shape[:axis] + (R,) + shape[axis + 1:])

"""Tensor (snap-and-blur) kernel: ``xhat+ = Pi(snap(A xhat + B uhat) + Bw what)`` (docs/notes/method.md section 2).

The mean is snapped to the lattice of cell centres extended beyond the grid (spacing ``h / k``
with a sub-lattice) and spread by the cell masses of the noise relative to the snapped point:
a translation-invariant blur.  Derivations: ``docs/theory/kernels.md``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import sparse

from ..._options import CONVOLUTIONS as _CONVOLUTIONS
from ..._options import DEFAULT_CONVOLUTION, DEFAULT_SUBLATTICE, Convolution
from ...errors import AbstractionSizeError, InvalidValueError
from .._grid import Grid, InputGrid
from .._memory import estimate_abstraction_bytes
from .._noise import NoiseModel
from .._normal import normal_interval_mass
from ._base import (
    FixedInputOperator,
    TransitionKernel,
    c_strides,
    check_matrix_budget,
    kernel_deviation,
    snap_to_sublattice,
    window_matrix,
)
from ._means import SuccessorMeans

__all__ = ["TensorKernel", "GATHER_CACHE_BUDGET", "ND_KERNEL_BUDGET", "CONVOLUTIONS"]

#: Largest gather-index cache (entries N * M, int32/int64).
GATHER_CACHE_BUDGET = 25_000_000
#: Largest n-D noise kernel (entries, all sub-lattice offsets together).
ND_KERNEL_BUDGET = 50_000_000
#: The ``convolution`` options.
CONVOLUTIONS = _CONVOLUTIONS  # the option's values (stochsynth._options)
_FFT_SAFETY = 32.0
#: Per-block cost (entries) when choosing the height of the banded blur blocks.
_BLOCK_OVERHEAD = 4096


class TensorKernel(TransitionKernel):
    """Snap-and-blur kernel; values are read from a blurred, zero-padded copy of W.

    Layout of the blurred array ``Wb`` (per batch entry): axis i has ``k * S_i`` entries,
    ``S_i = n_i + 2 L_i + 1``; entry ``r * S_i + e`` is the blur at lattice cell ``e - L_i`` for
    sub-lattice offset ``r``; entry ``S_i - 1`` (for every r) is identically 0 and is the target
    of every snapped mean too far outside the grid to reach it.

    Parameters
    ----------
    means : SuccessorMeans
    grid : Grid
    inputs : InputGrid
    noise : NoiseModel
    sublattice : int
        Snap to spacing ``h / sublattice`` (``sublattice**d`` blurs).
    convolution : {"auto", "separable", "fft"}
        Per-axis blur (needs a diagonal covariance) or n-D FFT blur.
    """

    name = "tensor"
    family = "tensor"

    def __init__(self, means: SuccessorMeans, grid: Grid, inputs: InputGrid, noise: NoiseModel, *,
                 sublattice: int = DEFAULT_SUBLATTICE, convolution: Convolution = DEFAULT_CONVOLUTION):
        super().__init__(means, grid, inputs, noise)
        k = self.k = int(sublattice)
        d = grid.dim
        self.L = noise.halfwidths(grid.h)
        self.S = tuple(n + 2 * L + 1 for n, L in zip(grid.cells, self.L))
        self.G = tuple(k * s for s in self.S)
        self.delta = (np.arange(k) + 0.5) / k - 0.5  # offset of sub-lattice point from the centre
        self.convolution = self.resolve_convolution(noise, convolution)
        self.axis_kernels = [self._axis_kernel(float(noise.sigma[i]), i) for i in range(d)]
        if self.convolution == "fft":
            self.nd_kernels = self._nd_kernels()
        self.separable_max = bool(means.diagonal and inputs.is_product and inputs.dim == d)
        self._gather = self._build_gather_cache()
        self._compact_idx = None
        self._scatter = None
        if self.convolution == "separable":  # the rows gathers read, and their band blocks, per axis
            self._read = [self._read_rows(i) for i in range(d)]
            self._bands = [self._band_blocks(i, rows) for i, rows in enumerate(self._read)]

    # --- sizes -------------------------------------------------------------------------------
    @staticmethod
    def resolve_convolution(noise: NoiseModel, convolution: str) -> str:
        """``"separable"`` or ``"fft"`` for the ``convolution`` option (``"auto"`` resolved)."""
        if convolution == "auto":
            return "separable" if noise.is_diagonal else "fft"
        if convolution == "separable" and not noise.is_diagonal:
            raise InvalidValueError(
                "convolution='separable' needs a diagonal noise covariance Bw Bw^T; use 'fft'"
            )
        return convolution

    @classmethod
    def check_size(cls, grid: Grid, inputs: InputGrid, noise: NoiseModel, *, diagonal: bool,
                   sublattice: int = DEFAULT_SUBLATTICE, convolution: Convolution = DEFAULT_CONVOLUTION,
                   **_) -> int:
        """Refuse an n-D kernel beyond :data:`ND_KERNEL_BUDGET`; bytes of the gather cache."""
        N, M, d = grid.n_cells, inputs.n_inputs, grid.dim
        if cls.resolve_convolution(noise, convolution) == "fft":
            L = noise.halfwidths(grid.h)
            size = int(sublattice) ** d * int(np.prod([2 * v + 1 for v in L], dtype=np.int64))
            if size > ND_KERNEL_BUDGET:
                raise AbstractionSizeError(
                    f"the n-D noise kernel would have {size} entries (budget {ND_KERNEL_BUDGET}); "
                    "increase truncation, coarsen the grid or lower the sub-lattice factor"
                )
        return estimate_abstraction_bytes(N, M, d, kernel="tensor",
                                          gather_cache=cls.stores_gather_cache(N, M, diagonal))

    @staticmethod
    def stores_gather_cache(n_cells: int, n_inputs: int, diagonal: bool) -> bool:
        """Whether the ``(M, N)`` gather-index cache is stored: non-diagonal means, within
        :data:`GATHER_CACHE_BUDGET` (the estimate of :meth:`check_size` and the build agree)."""
        return not diagonal and n_cells * n_inputs <= GATHER_CACHE_BUDGET

    @property
    def halfwidth(self) -> tuple[int, ...]:
        return tuple(int(v) for v in self.L)

    @property
    def summed_terms(self) -> int:
        """One axis after the other: ``sum(2 L_i + 1)`` (an FFT blur also subtracts its own margin)."""
        return int(sum(2 * int(L) + 1 for L in self.L))

    @property
    def deviation(self) -> np.ndarray:
        """``h/2 + h/(2k)``: the snap error plus the quantisation of the successor."""
        return kernel_deviation(self.grid, "tensor", self.k)

    @property
    def blurred_shape(self) -> tuple[int, ...]:
        """The padded compact blur ``(R_1 + 1, ..., R_d + 1)`` (only the rows the means read)
        when the separable max runs on it, else the whole blurred lattice ``G``."""
        if self.separable_max and self.convolution == "separable":
            return tuple(int(rows.size) + 1 for rows in self._read)
        return tuple(int(v) for v in self.G)

    def snap_mean(self, mean: np.ndarray) -> np.ndarray:
        """The sub-lattice point of spacing ``h / k`` below-left-centred on ``mean``.

        ``lower + (floor((mean - lower) / (h / k)) + 0.5) h / k``: the centre of the cell of the
        infinite lattice for ``k = 1``; the same point :meth:`snap_axis` indexes.
        """
        return snap_to_sublattice(self.grid, self.k, mean)

    # --- kernels -----------------------------------------------------------------------------
    def _axis_kernel(self, sigma: float, axis: int) -> np.ndarray:
        """``(k, 2L+1)``: mass of cell ``j + t`` around the sub-lattice point of offset r."""
        h, L = float(self.grid.h[axis]), self.L[axis]
        a = (np.arange(-L, L + 1)[None, :] - 0.5 - self.delta[:, None]) * h
        K = normal_interval_mass(a, a + h, sigma)
        for r in range(self.k):  # offsets r and k-1-r are mirror images: keep the smaller mass
            mirror = K[self.k - 1 - r, ::-1]
            K[r] = np.minimum(K[r], mirror)
        return K

    def _block_kernel(self, blk, offsets) -> np.ndarray:
        """Masses of one noise block around the sub-lattice point of the given offsets."""
        if len(blk) == 1:
            return self.axis_kernels[blk[0]][offsets[0]]
        edges = []
        for axis, r in zip(blk, offsets):
            L, h = self.L[axis], float(self.grid.h[axis])
            edges.append(((np.arange(-L, L + 2) - 0.5 - self.delta[r]) * h)[None, :])
        return self.noise.block_masses(blk, edges)[0]

    def _nd_kernels(self) -> dict:
        d, k = self.grid.dim, self.k
        kernels = {}
        for r in np.ndindex(*(k,) * d):
            K = np.ones((1,) * d)
            for blk in self.noise.blocks:
                part = self._block_kernel(blk, [r[a] for a in blk])
                shape = [1] * d
                for a in blk:
                    shape[a] = 2 * self.L[a] + 1
                K = K * part.reshape(shape)
            kernels[r] = K
        return kernels

    def kernel_for(self, r) -> np.ndarray:
        """The n-D kernel (``prod(2L_i+1)``) for the sub-lattice offsets ``r``."""
        if self.convolution == "fft":
            return self.nd_kernels[tuple(int(v) for v in r)]
        K = np.ones((1,) * self.grid.dim)
        for i, ri in enumerate(r):
            shape = [1] * self.grid.dim
            shape[i] = 2 * self.L[i] + 1
            K = K * self.axis_kernels[i][ri].reshape(shape)
        return K

    # --- snapping ----------------------------------------------------------------------------
    def snap_axis(self, axis: int, mean: np.ndarray) -> np.ndarray:
        """Per-axis combined index ``r * S + e`` into ``Wb`` (sentinel when unreachable)."""
        lower, h, k = self.grid.lower[axis], self.grid.h[axis], self.k
        s = np.floor((mean - lower) / (h / k)).astype(np.int64)
        j, r = np.floor_divide(s, k), np.mod(s, k)
        e = j + self.L[axis]
        sentinel = self.S[axis] - 1
        valid = (e >= 0) & (e < sentinel)
        return np.where(valid, r * self.S[axis] + e, sentinel)

    def gather_index(self, u_index: int, cells: np.ndarray | None = None) -> np.ndarray:
        """Flat indices into the blurred array for every cell (or ``cells``) under one input."""
        if cells is None and self._gather is not None:
            return self._gather[u_index]
        return self._computed_gather_index(u_index, cells)

    def _computed_gather_index(self, u_index: int, cells: np.ndarray | None = None) -> np.ndarray:
        """:meth:`gather_index` without the cache."""
        if cells is None and self.means.dynamics is None:
            return self._linear_gather_index(u_index)
        mean = self.means.of_input(u_index, cells)
        g = [self.snap_axis(i, mean[:, i]) for i in range(self.grid.dim)]
        return np.ravel_multi_index(tuple(g), self.G)

    def _axis_coords(self) -> list[np.ndarray]:
        """The centres of each axis, shaped to broadcast over the grid."""
        d = self.grid.dim
        return [self.grid.axes[k].reshape([-1 if a == k else 1 for a in range(d)]) for k in range(d)]

    def _linear_axis_snap(self, axis: int, u_index: int) -> np.ndarray:
        """Snapped means of one axis, on the sub-lattice of the axes its row of A reads (broadcastable)."""
        bu = self.means.input_term(u_index)
        return self.snap_axis(axis, self.means.linear_axis_mean(axis, self._axis_coords(), bu[axis]))

    def _linear_gather_index(self, u_index: int) -> np.ndarray:
        """Linear dynamics: the flat index is a broadcast sum of per-axis indices, each computed on
        the sub-lattice of the axes its row of A reads (BAS: 2 of 4; one axis when A is diagonal),
        bit-identical to the means of :meth:`SuccessorMeans.of_input`."""
        strides = c_strides(self.G)
        flat = np.zeros((1,) * self.grid.dim, dtype=np.int64)
        for i in range(self.grid.dim):
            flat = flat + self._linear_axis_snap(i, u_index) * strides[i]
        return np.broadcast_to(flat, self.grid.cells).ravel()

    def _build_gather_cache(self):
        N, M = self.grid.n_cells, self.inputs.n_inputs
        if not self.stores_gather_cache(N, M, self.means.diagonal):
            return None
        dtype = np.int32 if int(np.prod(self.G, dtype=np.int64)) < 2**31 else np.int64
        cache = np.empty((M, N), dtype=dtype)
        for u in range(M):
            cache[u] = self._computed_gather_index(u)
        return cache

    # --- blur --------------------------------------------------------------------------------
    def blur(self, W: np.ndarray) -> np.ndarray:
        """Blurred values ``Wb`` of shape ``(..., k S_1, ..., k S_d)`` (see the class notes)."""
        if self.convolution == "separable":
            return self._blur_matmul(W)
        b = W.ndim - 1
        X = np.pad(W.reshape(W.shape[:-1] + self.grid.cells), [(0, 0)] * b + [(L, L + 1) for L in self.L])
        return self._blur_fft(X, W)

    def _blur_correlate(self, W: np.ndarray) -> np.ndarray:
        """Reference separable blur by ``ndimage.correlate1d`` on the whole padded lattice."""
        from scipy import ndimage

        d, b = self.grid.dim, W.ndim - 1
        X = np.pad(W.reshape(W.shape[:-1] + self.grid.cells), [(0, 0)] * b + [(L, L + 1) for L in self.L])
        for i in range(d):
            parts = [
                ndimage.correlate1d(X, self.axis_kernels[i][r], axis=b + i, mode="constant")
                for r in range(self.k)
            ]
            X = np.concatenate(parts, axis=b + i) if self.k > 1 else parts[0]
        return X

    def _read_rows(self, axis: int) -> np.ndarray:
        """Sorted combined indices ``r S + e`` of axis ``axis`` that some gather reads."""
        read = np.zeros(self.G[axis], dtype=bool)  # snap_axis indexes 0 .. k S_i - 1
        if self.means.diagonal:
            read[self._axis_gather_all(axis).ravel()] = True
        elif self.means.dynamics is None:
            for u in range(self.inputs.n_inputs):
                read[self._linear_axis_snap(axis, u).ravel()] = True
        else:
            for u in range(self.inputs.n_inputs):
                read[self.snap_axis(axis, self.means.of_input(u)[:, axis])] = True
        rows = np.flatnonzero(read)
        S = self.S[axis]
        return rows[(rows % S) != S - 1]

    def _axis_gather_all(self, axis: int) -> np.ndarray:
        x = self.grid.axes[axis][:, None]
        u = np.unique(self.inputs.points[:, axis])[None, :]
        return self.snap_axis(axis, self.means.axis_mean(axis, x, u))

    def _axis_blur_rows(self, axis: int, rows: np.ndarray, c0: int, c1: int) -> np.ndarray:
        """Blur matrix of axis ``axis`` on the combined ``rows`` and source cells ``c0..c1-1``.

        Entry ``[row, b - c0]`` is ``K_r[b - j + L]`` (0 outside the kernel window) for the row
        ``r S + e`` with ``j = e - L``.
        """
        S, L = self.S[axis], self.L[axis]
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
        S, L, n = self.S[axis], self.L[axis], self.grid.cells[axis]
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

    def _blur_compact(self, W: np.ndarray, pad: bool = False) -> np.ndarray:
        """Separable blur on the read rows only: shape ``(..., R_1, ..., R_d)``.

        Entry ``[..., a_1, .., a_d]`` is the blur at the combined indices ``rows_i[a_i]``.  With
        ``pad`` every axis gets one extra trailing entry that is exactly 0 (``R_i + 1``): the
        target of gathers that read a row outside the read rows (the sentinel).
        """
        d = self.grid.dim
        batch = W.shape[:-1]
        Z = W.reshape((-1,) + self.grid.cells)
        for i in range(d):
            Z = _banded_axis_product(Z, 1 + i, self._bands[i], self._read[i].size, pad=pad)
        return Z.reshape(batch + Z.shape[1:])

    def _blur_matmul(self, W: np.ndarray) -> np.ndarray:
        """Separable blur as banded products, only on the rows that gathers read.

        Entry ``(r S_i + e)`` along axis i is ``sum_b K_r[b - j + L] X[b]`` with ``j = e - L``,
        identical (up to summation order) to the ``correlate1d`` blur of the padded array;
        rows never read stay 0.
        """
        Z = self._blur_compact(W)
        out = np.zeros(W.shape[:-1] + self.G)
        out[(Ellipsis,) + self._scatter_index()] = Z
        return out

    def _scatter_index(self) -> tuple:
        """Index of the read rows in the full blurred array: slices where they are contiguous."""
        if self._scatter is None:
            rows = self._read
            if all(r.size and r[-1] - r[0] + 1 == r.size for r in rows):
                self._scatter = tuple(slice(int(r[0]), int(r[-1]) + 1) for r in rows)
            else:
                self._scatter = np.ix_(*rows)
        return self._scatter

    def _blur_fft(self, X: np.ndarray, W: np.ndarray) -> np.ndarray:
        from scipy import signal  # imported here: scipy.signal costs ~1 s of start-up
        d, k = self.grid.dim, self.k
        b = X.ndim - d
        out = np.zeros(X.shape[:b] + self.G)
        axes = tuple(range(b, b + d))
        # The FFT convolution's error is bounded in the 2-norm, ||err||_2 <= c log2(n) u ||x||_2 ||k||_2
        # (Higham, Accuracy and Stability, sec. 24.1), which bounds every entry; c = _FFT_SAFETY
        # covers the three transforms and the product.
        flat = W.reshape(-1, W.shape[-1]) if W.size else np.zeros((1, 1))
        scale = float(np.sqrt(np.max(np.einsum("bi,bi->b", flat, flat))))
        margin = _FFT_SAFETY * np.finfo(float).eps * math.log2(max(2, int(np.prod(self.S)))) * scale
        nonneg = bool(np.all(W >= 0.0))
        for r in np.ndindex(*(k,) * d):
            K = self.nd_kernels[r]
            flipped = K[(slice(None, None, -1),) * d].reshape((1,) * b + K.shape)
            Y = signal.fftconvolve(X, flipped, mode="same", axes=axes) - margin * float(np.sqrt(np.sum(K * K)))
            if nonneg:
                np.maximum(Y, 0.0, out=Y)
            for i in range(d):  # the sentinel slices are exactly zero
                idx = [slice(None)] * Y.ndim
                idx[b + i] = -1
                Y[tuple(idx)] = 0.0
            target = tuple(slice(None) for _ in range(b)) + tuple(
                slice(r[i] * self.S[i], (r[i] + 1) * self.S[i]) for i in range(d)
            )
            out[target] = Y
        return out

    # --- operators ---------------------------------------------------------------------------
    def expectation(self, W: np.ndarray) -> np.ndarray:
        flat = self.blur(W).reshape(W.shape[:-1] + (-1,))
        M = self.inputs.n_inputs
        if self._gather is not None:
            return np.moveaxis(flat[..., self._gather], -2, -1)
        out = np.empty(W.shape + (M,))
        for u in range(M):
            out[..., u] = flat[..., self.gather_index(u)]
        return out

    def max_expectation_bytes(self, batch: int, *, argmax: bool) -> int | None:
        """Peak bytes of :meth:`max_expectation` on ``batch`` value arrays (compact path only).

        Counts the arrays alive together: the banded blur (input and output of one axis), then
        the padded compact blur with, per stage of the separable max, its input, the maximum and
        its buffer, and with ``argmax`` the stage argmaxes kept for the end and the chosen inputs.
        Without the separable max the compact blur is scattered into the whole blurred lattice
        and the maximum over the inputs gathers from it (a few arrays of the value's size).
        ``None`` for the FFT blur (the generic estimate applies).
        """
        if self.convolution != "separable":
            return None
        d = self.grid.dim
        cells = [int(c) for c in self.grid.cells]
        pad = 1 if self.separable_max else 0
        rows = [int(r.size) + pad for r in self._read]
        blur = [batch * int(np.prod(rows[:i] + cells[i:], dtype=np.int64)) for i in range(d + 1)]
        peak = max(blur[i] + blur[i + 1] for i in range(d)) * 8
        Z = blur[d]
        values = batch * int(np.prod(cells, dtype=np.int64))
        if not self.separable_max:
            full = batch * int(np.prod(self.G, dtype=np.int64))
            running = (4 if argmax else 1) * values * 8 + (values if argmax else 0)  # best, vals, new best, arg; mask
            return int(max(peak, (Z + full) * 8, full * 8 + running))
        kept = 0
        T = Z
        stages = 0
        for i in reversed(range(d)):
            out = batch * int(np.prod(rows[:i] + cells[i:], dtype=np.int64))
            alive = Z + (T if T is not Z else 0) + 2 * out
            if argmax:
                alive += out + (out + 7) // 8 + kept  # this stage's argmax (intp), the mask, earlier ones
                kept += out
            stages = max(stages, alive * 8)
            T = out
        chosen = (d + 2) * batch * int(np.prod(cells, dtype=np.int64)) * 8 if argmax else 0
        return int(max(peak, stages + chosen))

    def max_expectation(self, W: np.ndarray, *, return_argmax: bool = False):
        if self.separable_max and self.convolution == "separable":
            return self._separable_max(self._blur_compact(W, pad=True), self._compact_gathers(), return_argmax)
        Wb = self.blur(W)
        if self.separable_max:
            return self._separable_max(Wb, [self._axis_gather(i) for i in range(self.grid.dim)], return_argmax)
        flat = Wb.reshape(W.shape[:-1] + (-1,))
        return self._max_over_inputs(lambda u: flat[..., self.gather_index(u)], W.shape, return_argmax)

    def _axis_gather(self, axis: int) -> np.ndarray:
        """``(n_i, M_i)`` combined per-axis index ``g_i(x_i, u_i)`` for the separable max."""
        factors = self.inputs.factors
        assert factors is not None  # separable_max needs a product input grid
        x = self.grid.axes[axis][:, None]
        u = factors[axis][None, :]
        return self.snap_axis(axis, self.means.axis_mean(axis, x, u))

    def _compact_gathers(self) -> list:
        """Per axis ``(n_i, M_i)`` positions of ``g_i(x_i, u_i)`` in the read rows (``R_i``: the 0 pad)."""
        if self._compact_idx is None:
            out = []
            for i, rows in enumerate(self._read):
                lookup = np.full(self.G[i], rows.size, dtype=np.intp)
                lookup[rows] = np.arange(rows.size)
                out.append(lookup[self._axis_gather(i)])
            self._compact_idx = out
        return self._compact_idx

    def _separable_max(self, T: np.ndarray, gathers: list, return_argmax: bool):
        """``max_u1 .. max_ud T[g_1(x_1,u_1), .., g_d(x_d,u_d)]`` one axis at a time (last first).

        ``T`` is the full blurred array with the gathers of :meth:`_axis_gather`, or the padded
        compact blur ``(..., R_1 + 1, ..., R_d + 1)`` with :meth:`_compact_gathers` (the same
        values: the pad entries are 0 like the sentinel and the rows never read); ties go to the
        smallest input index (strict ``>`` while scanning inputs in increasing order, as
        ``argmax`` does).
        """
        d = self.grid.dim
        b = T.ndim - d
        stage_arg: list[np.ndarray | None] = [None] * d
        for i in reversed(range(d)):
            T, stage_arg[i] = _max_over_axis_gathers(T, b + i, gathers[i], return_argmax)
        best = T.reshape(T.shape[:b] + (-1,))
        if not return_argmax:
            return best
        return best, self._chosen_inputs(stage_arg, gathers, best.shape[:-1])

    def _chosen_inputs(self, stage_arg, gathers, bshape) -> np.ndarray:
        """Flat input index from the per-stage argmaxes (stage i: ``(.., n_<=i, R_>i + 1)``)."""
        d = self.grid.dim
        n_batch = int(np.prod(bshape, dtype=np.int64))
        x_idx = tuple(np.indices(self.grid.cells))
        b_idx = np.arange(n_batch).reshape((n_batch,) + (1,) * d)
        chosen = []
        for i in range(d):
            stage = stage_arg[i].reshape((n_batch,) + stage_arg[i].shape[-d:])
            prefix = tuple(gathers[a][x_idx[a], chosen[a]] for a in range(i))
            chosen.append(stage[(b_idx,) + prefix + x_idx[i:]])  # (n_batch, n_1..n_d)
        flat_u = np.ravel_multi_index(tuple(chosen), self._input_counts())
        return flat_u.reshape(bshape + (-1,)).astype(np.int64)

    def _input_counts(self) -> tuple[int, ...]:
        """Values per axis of the product input grid (the separable max needs one)."""
        counts = self.inputs.counts
        assert counts is not None  # separable_max is set for product input grids only
        return counts

    def matrix(self, u: int, threshold: float, cells: np.ndarray | None = None) -> sparse.csr_matrix:
        """Vectorised rows of one input: kernel values at ``j + t`` for every cell (or ``cells``)."""
        g, d, k = self.grid, self.grid.dim, self.k
        R = g.n_cells if cells is None else len(cells)
        window = int(np.prod([2 * L + 1 for L in self.L], dtype=np.int64))
        check_matrix_budget(R * window)
        mean = self.means.of_input(u, cells)
        s = np.floor((mean - g.lower) / (g.h / k)).astype(np.int64)
        j, r = np.floor_divide(s, k), np.mod(s, k)
        r_flat = np.ravel_multi_index(tuple(r.T), (k,) * d)
        kernels = np.stack([self.kernel_for(rr).ravel() for rr in np.ndindex(*(k,) * d)])
        vals = kernels[r_flat]  # (R, window)
        return window_matrix(g, j - np.asarray(self.L), tuple(2 * L + 1 for L in self.L), vals, threshold)

    def row(self, cell: int, u: int):
        mean = self.means.of_input(u, np.array([cell]))[0]
        d, k = self.grid.dim, self.k
        j, r = [], []
        for i in range(d):
            s = int(np.floor((mean[i] - self.grid.lower[i]) / (self.grid.h[i] / k)))
            j.append(s // k)
            r.append(s % k)
        K = self.kernel_for(r)
        offsets = np.indices(K.shape).reshape(d, -1).T - np.asarray(self.L)
        target = offsets + np.asarray(j)
        inside = np.all((target >= 0) & (target < np.asarray(self.grid.cells)), axis=1)
        flat = np.ravel_multi_index(tuple(target[inside].T), self.grid.cells)
        return flat, K.ravel()[inside]

    def fixed_input(self, inputs: np.ndarray) -> FixedInputOperator:
        return _TensorFixedInput(self, inputs)


class _TensorFixedInput(FixedInputOperator[TensorKernel]):
    """One blur (shared by every operator of the kernel) plus one gather per call."""

    def __init__(self, kernel: TensorKernel, inputs: np.ndarray):
        super().__init__(kernel, inputs)
        self._compact = kernel.separable_max and kernel.convolution == "separable"
        if self._compact:
            self._gather = self._compact_gather_index(kernel, inputs)
        else:
            idx = np.empty(inputs.shape, dtype=np.int64)
            for u in self._used:
                mask = inputs == u
                idx[mask] = np.broadcast_to(kernel.gather_index(u), inputs.shape)[mask]
            self._gather = idx

    @staticmethod
    def _compact_gather_index(kernel: TensorKernel, inputs: np.ndarray) -> np.ndarray:
        """Flat index into the padded compact blur ``(R_1 + 1, ..., R_d + 1)`` per (cell, input).

        Diagonal A, B and a product input grid: the snapped mean of axis i depends on
        ``(x_i, u_i)`` only, so the index is ``sum_i g_i[x_i, u_i] * stride_i``.
        """
        gathers = kernel._compact_gathers()
        shape = tuple(rows.size + 1 for rows in kernel._read)
        strides = c_strides(shape)
        x = np.unravel_index(np.arange(kernel.grid.n_cells), kernel.grid.cells)
        u = np.unravel_index(inputs, kernel._input_counts())
        flat = np.zeros(inputs.shape, dtype=np.int64)
        for i in range(kernel.grid.dim):
            flat += gathers[i][x[i], u[i]].astype(np.int64) * int(strides[i])
        return flat

    def _prepare(self, W: np.ndarray):
        if self._compact:
            return self.kernel._blur_compact(W, pad=True).reshape(W.shape[:-1] + (-1,))
        return self.kernel.blur(W).reshape(W.shape[:-1] + (-1,))

    def finish(self, prepared) -> np.ndarray:
        return np.take_along_axis(prepared, self._gather, axis=-1)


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


def _max_over_axis_gathers(T: np.ndarray, axis: int, idx: np.ndarray, return_argmax: bool):
    """``max_u T[.., idx[x, u], ..]`` along ``axis`` (shape ``n`` replaces that axis) [and argmax].

    One ``take`` into a reused buffer and one in-place maximum per input; no temporary of size
    ``n * M``.  The argmax is the first maximising ``u`` (strict ``>``).  The indices are in
    range by construction, so ``mode="clip"`` changes nothing but avoids numpy buffering ``out``.
    """
    best = np.take(T, idx[:, 0], axis=axis, mode="clip")
    buf = np.empty_like(best)
    if not return_argmax:
        for u in range(1, idx.shape[1]):
            np.take(T, idx[:, u], axis=axis, out=buf, mode="clip")
            np.maximum(best, buf, out=best)
        return best, None
    arg = np.zeros(best.shape, dtype=np.intp)
    better = np.empty(best.shape, dtype=bool)
    for u in range(1, idx.shape[1]):
        np.take(T, idx[:, u], axis=axis, out=buf, mode="clip")
        np.greater(buf, best, out=better)
        np.copyto(arg, u, where=better)
        np.copyto(best, buf, where=better)
    return best, arg

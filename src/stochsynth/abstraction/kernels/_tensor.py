"""Tensor (snap-and-blur) kernel: ``xhat+ = Pi(snap(A xhat + B uhat) + Bw what)`` (docs/notes/method.md section 2).

The mean is snapped to the lattice of cell centres extended beyond the grid (spacing ``h / k``
with a sub-lattice) and spread by the cell masses of the noise relative to the snapped point:
a translation-invariant blur.  Derivations: ``docs/theory/kernels.md``.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

from ..._memory import estimate_abstraction_bytes
from ..._options import CONVOLUTIONS as _CONVOLUTIONS
from ..._options import DEFAULT_CONVOLUTION, DEFAULT_SUBLATTICE, Convolution
from .._grid import Grid, InputGrid
from .._noise import NoiseModel
from ._base import (
    FixedInputOperator,
    TransitionKernel,
    c_strides,
    check_matrix_budget,
    kernel_deviation,
    snap_to_sublattice,
    window_matrix,
)
from ._blur import Lattice, SeparableBlur
from ._fft_blur import blur_class
from ._means import SuccessorMeans

__all__ = ["TensorKernel", "GATHER_CACHE_BUDGET", "CONVOLUTIONS"]

#: Largest gather-index cache (entries N * M, int32/int64).
GATHER_CACHE_BUDGET = 25_000_000
#: The ``convolution`` options.
CONVOLUTIONS = _CONVOLUTIONS  # the option's values (stochsynth._options)


class TensorKernel(TransitionKernel):
    """Snap-and-blur kernel; values are read from a blurred, zero-padded copy of W.

    Layout of the blurred array ``Wb`` (per batch entry): axis i has ``k * S_i`` entries,
    ``S_i = n_i + 2 L_i + 1``; entry ``r * S_i + e`` is the blur at lattice cell ``e - L_i`` for
    sub-lattice offset ``r``; entry ``S_i - 1`` (for every r) is identically 0 and is the target
    of every snapped mean too far outside the grid to reach it.

    The blur is a :class:`~._blur.Blur` chosen once, at construction, by :func:`~._fft_blur.blur_class`:
    :class:`~._blur.SeparableBlur` (banded products on the rows the gathers read) or
    :class:`~._fft_blur.FFTBlur` (n-D kernels).  The snap, the gathers and the maximum over the
    inputs are this class's.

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
    bar : progress bar, optional
        Advanced by every pass over the cells (one input, one axis) the build makes
        (:meth:`build_work` in all).
    """

    name = "tensor"
    family = "tensor"
    build_unit = "pass"

    def __init__(self, means: SuccessorMeans, grid: Grid, inputs: InputGrid, noise: NoiseModel, *,
                 sublattice: int = DEFAULT_SUBLATTICE, convolution: Convolution = DEFAULT_CONVOLUTION, bar=None):
        super().__init__(means, grid, inputs, noise)
        lattice = Lattice(grid, int(sublattice), noise.halfwidths(grid.h))
        self.k, self.L, self.S, self.G = lattice.k, lattice.L, lattice.S, lattice.G
        self._blur = blur_class(noise, convolution).build(lattice, noise, lambda axis: self._read_rows(axis, bar))
        self.separable_max = bool(means.diagonal and inputs.is_product and inputs.dim == grid.dim)
        # the separable max reads the compact blur (only the rows gathers read) where there is one
        self._compact = self._blur if self.separable_max and isinstance(self._blur, SeparableBlur) else None
        self._gather = self._build_gather_cache(bar)
        self._compact_idx = None

    # --- sizes -------------------------------------------------------------------------------
    @classmethod
    def check_size(cls, grid: Grid, inputs: InputGrid, noise: NoiseModel, *, diagonal: bool,
                   sublattice: int = DEFAULT_SUBLATTICE, convolution: Convolution = DEFAULT_CONVOLUTION,
                   **_) -> int:
        """Refuse an n-D kernel beyond ``ND_KERNEL_BUDGET`` (:meth:`~._blur.Blur.check_size`); bytes of
        the blur's kernels, the means and the gather cache."""
        N, M, d = grid.n_cells, inputs.n_inputs, grid.dim
        blur_bytes = blur_class(noise, convolution).check_size(grid, noise, sublattice)
        return blur_bytes + estimate_abstraction_bytes(N, M, d, kernel="tensor",
                                                       gather_cache=cls.stores_gather_cache(N, M, diagonal))

    @classmethod
    def build_work(cls, grid: Grid, inputs: InputGrid, noise: NoiseModel, *, diagonal: bool,
                   convolution: Convolution = DEFAULT_CONVOLUTION, **_) -> int:
        """Passes over the cells (one input, one axis) of a build whose means are not diagonal: the
        rows the separable blur reads, then the gather-index cache where it is stored.  ``0`` for
        diagonal means (read axis by axis, all inputs at once)."""
        if diagonal:
            return 0
        passes = grid.dim * inputs.n_inputs
        read = passes if blur_class(noise, convolution) is SeparableBlur else 0
        return read + (passes if cls.stores_gather_cache(grid.n_cells, inputs.n_inputs, diagonal) else 0)

    @staticmethod
    def stores_gather_cache(n_cells: int, n_inputs: int, diagonal: bool) -> bool:
        """Whether the ``(M, N)`` gather-index cache is stored: non-diagonal means, within
        :data:`GATHER_CACHE_BUDGET` (the estimate of :meth:`check_size` and the build agree)."""
        return not diagonal and n_cells * n_inputs <= GATHER_CACHE_BUDGET

    @property
    def halfwidth(self) -> tuple[int, ...]:
        return tuple(int(v) for v in self.L)

    @property
    def convolution(self) -> str:
        """The resolved ``convolution`` option: ``"separable"`` or ``"fft"``."""
        return self._blur.name

    @property
    def summed_terms(self) -> int:
        """One axis after the other: ``sum(2 L_i + 1)`` (the blur's :attr:`~._blur.Blur.summed_terms`)."""
        return self._blur.summed_terms

    def expectation_shortfall(self) -> float:
        """The blur's :meth:`~._blur.Blur.shortfall` (an FFT blur subtracts its error bound)."""
        return self._blur.shortfall()

    @property
    def deviation(self) -> np.ndarray:
        """``h/2 + h/(2k)``: the snap error plus the quantisation of the successor."""
        return kernel_deviation(self.grid, "tensor", self.k)

    @property
    def blurred_shape(self) -> tuple[int, ...]:
        """The padded compact blur ``(R_1 + 1, ..., R_d + 1)`` (only the rows the means read)
        when the separable max runs on it, else the whole blurred lattice ``G``."""
        if self._compact is not None:
            return self._compact.compact_shape(pad=True)
        return tuple(int(v) for v in self.G)

    def snap_mean(self, mean: np.ndarray) -> np.ndarray:
        """The sub-lattice point of spacing ``h / k`` below-left-centred on ``mean``.

        ``lower + (floor((mean - lower) / (h / k)) + 0.5) h / k``: the centre of the cell of the
        infinite lattice for ``k = 1``; the same point :meth:`snap_axis` indexes.
        """
        return snap_to_sublattice(self.grid, self.k, mean)

    # --- kernels -----------------------------------------------------------------------------
    def kernel_for(self, r) -> np.ndarray:
        """The n-D kernel (``prod(2L_i+1)``) for the sub-lattice offsets ``r`` (:meth:`Blur.kernel`)."""
        return self._blur.kernel(r)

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

    def _build_gather_cache(self, bar=None):
        """The ``(M, N)`` gather indices, where they are stored; ``bar`` advances by the axes per input."""
        N, M = self.grid.n_cells, self.inputs.n_inputs
        if not self.stores_gather_cache(N, M, self.means.diagonal):
            return None
        dtype = np.int32 if int(np.prod(self.G, dtype=np.int64)) < 2**31 else np.int64
        cache = np.empty((M, N), dtype=dtype)
        for u in range(M):
            cache[u] = self._computed_gather_index(u)
            if bar is not None:
                bar.update(self.grid.dim)
        return cache

    def _read_rows(self, axis: int, bar=None) -> np.ndarray:
        """Sorted combined indices ``r S + e`` of axis ``axis`` that some gather reads; ``bar``
        advances by one per input read (means that are not diagonal)."""
        read = np.zeros(self.G[axis], dtype=bool)  # snap_axis indexes 0 .. k S_i - 1
        if self.means.diagonal:
            read[self._axis_gather_all(axis).ravel()] = True
        else:
            for u in range(self.inputs.n_inputs):
                if self.means.dynamics is None:
                    read[self._linear_axis_snap(axis, u).ravel()] = True
                else:
                    read[self.snap_axis(axis, self.means.of_input(u)[:, axis])] = True
                if bar is not None:
                    bar.update(1)
        rows = np.flatnonzero(read)
        S = self.S[axis]
        return rows[(rows % S) != S - 1]

    def _axis_gather_all(self, axis: int) -> np.ndarray:
        x = self.grid.axes[axis][:, None]
        u = np.unique(self.inputs.points[:, axis])[None, :]
        return self.snap_axis(axis, self.means.axis_mean(axis, x, u))

    # --- blur --------------------------------------------------------------------------------
    def blur(self, W: np.ndarray) -> np.ndarray:
        """Blurred values ``Wb`` of shape ``(..., k S_1, ..., k S_d)`` (see the class notes)."""
        return self._blur.blurred(W)

    def _gather_source(self, W: np.ndarray) -> np.ndarray:
        """The array the gathers index: the padded compact blur when the separable max reads it
        (:attr:`blurred_shape`), else the whole blurred lattice."""
        if self._compact is not None:
            return self._compact.compact(W, pad=True)
        return self._blur.blurred(W)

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
        if self._compact is not None:
            return self._compact_max_bytes(self._compact, batch, argmax)
        peak = self._blur.peak_bytes(batch)
        if peak is None:
            return None
        values = batch * int(np.prod(self.grid.cells, dtype=np.int64))
        full = batch * int(np.prod(self.G, dtype=np.int64))
        running = (4 if argmax else 1) * values * 8 + (values if argmax else 0)  # best, vals, new best, arg; mask
        return int(max(peak, full * 8 + running))

    def _compact_max_bytes(self, compact: SeparableBlur, batch: int, argmax: bool) -> int:
        """:meth:`max_expectation_bytes` of the separable max on the padded compact blur."""
        d = self.grid.dim
        cells = [int(c) for c in self.grid.cells]
        rows = list(compact.compact_shape(pad=True))
        peak = compact.compact_bytes(batch, pad=True)
        Z = batch * int(np.prod(rows, dtype=np.int64))
        kept = 0
        T = Z
        stages = 0
        for i in reversed(range(d)):
            out = batch * int(np.prod(rows[:i] + cells[i:], dtype=np.int64))
            alive = Z + (T if i < d - 1 else 0) + 2 * out  # the first stage reads Z itself
            if argmax:
                alive += out + (out + 7) // 8 + kept  # this stage's argmax (intp), the mask, earlier ones
                kept += out
            stages = max(stages, alive * 8)
            T = out
        chosen = (d + 2) * batch * int(np.prod(cells, dtype=np.int64)) * 8 if argmax else 0
        return int(max(peak, stages + chosen))

    def max_expectation(self, W: np.ndarray, *, return_argmax: bool = False):
        T = self._gather_source(W)
        if self._compact is not None:
            return self._separable_max(T, self._compact_gathers(self._compact), return_argmax)
        if self.separable_max:
            return self._separable_max(T, [self._axis_gather(i) for i in range(self.grid.dim)], return_argmax)
        flat = T.reshape(W.shape[:-1] + (-1,))
        return self._max_over_inputs(lambda u: flat[..., self.gather_index(u)], W.shape, return_argmax)

    def _axis_gather(self, axis: int) -> np.ndarray:
        """``(n_i, M_i)`` combined per-axis index ``g_i(x_i, u_i)`` for the separable max."""
        factors = self.inputs.factors
        assert factors is not None  # separable_max needs a product input grid
        x = self.grid.axes[axis][:, None]
        u = factors[axis][None, :]
        return self.snap_axis(axis, self.means.axis_mean(axis, x, u))

    def _compact_gathers(self, compact: SeparableBlur) -> list:
        """Per axis ``(n_i, M_i)`` positions of ``g_i(x_i, u_i)`` in the read rows (``R_i``: the 0 pad)."""
        if self._compact_idx is None:
            self._compact_idx = [compact.compact_position(i, self._axis_gather(i)) for i in range(self.grid.dim)]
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
        if kernel._compact is not None:
            self._gather = self._compact_gather_index(kernel, kernel._compact, inputs)
        else:
            idx = np.empty(inputs.shape, dtype=np.int64)
            for u in self._used:
                mask = inputs == u
                idx[mask] = np.broadcast_to(kernel.gather_index(u), inputs.shape)[mask]
            self._gather = idx

    @staticmethod
    def _compact_gather_index(kernel: TensorKernel, compact: SeparableBlur, inputs: np.ndarray) -> np.ndarray:
        """Flat index into the padded compact blur ``(R_1 + 1, ..., R_d + 1)`` per (cell, input).

        Diagonal A, B and a product input grid: the snapped mean of axis i depends on
        ``(x_i, u_i)`` only, so the index is ``sum_i g_i[x_i, u_i] * stride_i``.
        """
        gathers = kernel._compact_gathers(compact)
        strides = c_strides(compact.compact_shape(pad=True))
        x = np.unravel_index(np.arange(kernel.grid.n_cells), kernel.grid.cells)
        u = np.unravel_index(inputs, kernel._input_counts())
        flat = np.zeros(inputs.shape, dtype=np.int64)
        for i in range(kernel.grid.dim):
            flat += gathers[i][x[i], u[i]].astype(np.int64) * int(strides[i])
        return flat

    def _prepare(self, W: np.ndarray):
        return self.kernel._gather_source(W).reshape(W.shape[:-1] + (-1,))

    def finish(self, prepared) -> np.ndarray:
        return np.take_along_axis(prepared, self._gather, axis=-1)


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

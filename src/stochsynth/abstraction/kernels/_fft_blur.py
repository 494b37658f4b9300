"""The FFT blur of the tensor kernel (any noise covariance): n-D kernels and FFT correlation, each
result lowered by the correlation's error bound; and the choice of a blur for ``convolution``.

Derivations: ``docs/theory/kernels.md`` section 3.
"""

from __future__ import annotations

import math

import numpy as np

from ...errors import AbstractionSizeError, InvalidValueError
from .._grid import Grid
from .._noise import NoiseModel
from ._blur import Blur, Lattice, SeparableBlur

__all__ = ["FFTBlur", "blur_class", "ND_KERNEL_BUDGET"]

#: Largest n-D noise kernel (entries, all sub-lattice offsets together).
ND_KERNEL_BUDGET = 50_000_000
#: ``c`` of the FFT correlation's error bound (three transforms and the product).
_FFT_SAFETY = 32.0


class FFTBlur(Blur):
    """n-D blur by FFT correlation with the product of the noise blocks' masses; any covariance.

    Owns the n-D kernels of every sub-lattice offset.

    Parameters
    ----------
    lattice : Lattice
    noise : NoiseModel
    """

    name = "fft"

    def __init__(self, lattice: Lattice, noise: NoiseModel):
        super().__init__(lattice, noise)
        self.noise = noise
        self.nd_kernels = self._nd_kernels()

    @classmethod
    def check_size(cls, grid: Grid, noise: NoiseModel, sublattice: int) -> int:
        """Refuse n-D kernels beyond :data:`ND_KERNEL_BUDGET` entries (all offsets together); their bytes.

        Parameters
        ----------
        grid : Grid
        noise : NoiseModel
        sublattice : int
        """
        L = noise.halfwidths(grid.h)
        size = int(sublattice) ** grid.dim * int(np.prod([2 * v + 1 for v in L], dtype=np.int64))
        if size > ND_KERNEL_BUDGET:
            raise AbstractionSizeError(
                f"the n-D noise kernel would have {size} entries (budget {ND_KERNEL_BUDGET}); "
                "increase truncation, coarsen the grid or lower the sub-lattice factor"
            )
        return size * 8  # float64

    def _block_kernel(self, blk, offsets) -> np.ndarray:
        """Masses of one noise block around the sub-lattice point of the given offsets."""
        if len(blk) == 1:
            return self.axis_kernels[blk[0]][offsets[0]]
        lat = self.lattice
        edges = []
        for axis, r in zip(blk, offsets):
            L, h = lat.L[axis], float(lat.grid.h[axis])
            edges.append(((np.arange(-L, L + 2) - 0.5 - lat.delta[r]) * h)[None, :])
        return self.noise.block_masses(blk, edges)[0]

    def _nd_kernels(self) -> dict:
        lat = self.lattice
        d = lat.grid.dim
        kernels = {}
        for r in np.ndindex(*(lat.k,) * d):
            K = np.ones((1,) * d)
            for blk in self.noise.blocks:
                part = self._block_kernel(blk, [r[a] for a in blk])
                shape = [1] * d
                for a in blk:
                    shape[a] = 2 * lat.L[a] + 1
                K = K * part.reshape(shape)
            kernels[r] = K
        return kernels

    def kernel(self, r) -> np.ndarray:
        return self.nd_kernels[tuple(int(v) for v in r)]

    def shortfall(self) -> float:
        """How far below the exact correlation of values in [0, 1] a blurred value may lie: twice the
        largest margin (:meth:`blurred` subtracts one, the FFT errs by at most one), at the largest
        norms such values have (``||W||_2 = sqrt(N)``, ``||W||_1 = N``)."""
        n = self.lattice.grid.n_cells
        padded = self._padded(np.zeros((1, n))).shape[1:]
        return 2.0 * max(_fft_margin(K, padded, math.sqrt(n), float(n)) for K in self.nd_kernels.values())

    def blurred(self, W: np.ndarray) -> np.ndarray:
        """FFT correlation of the padded ``W`` with each offset's kernel, lowered by its error bound.

        Parameters
        ----------
        W : ndarray (..., N)
        """
        from scipy import signal  # lazy: scipy.signal, ~0.3 s of every start-up (docs/architecture.md)
        lat = self.lattice
        d, k = lat.grid.dim, lat.k
        X = self._padded(W)
        b = X.ndim - d
        out = np.zeros(X.shape[:b] + lat.G)
        axes = tuple(range(b, b + d))
        # The FFT convolution's error in the 2-norm, which bounds every entry (docs/theory/kernels.md
        # section 3): ||err||_2 <= c log2(n) u (2 ||x||_2 ||k||_1 + ||x||_1 ||k||_2) (Higham, Accuracy
        # and Stability, Thm. 24.2 for each transform; ||F x||_inf <= ||x||_1 for the products);
        # c = _FFT_SAFETY covers the three transforms and the product.
        flat = np.abs(W.reshape(-1, W.shape[-1])) if W.size else np.zeros((1, 1))
        norm2 = float(np.sqrt(np.max(np.einsum("bi,bi->b", flat, flat))))
        norm1 = float(np.max(np.sum(flat, axis=1)))
        nonneg = bool(np.all(W >= 0.0))
        for r in np.ndindex(*(k,) * d):
            K = self.nd_kernels[r]
            margin = _fft_margin(K, X.shape[b:], norm2, norm1)
            flipped = K[(slice(None, None, -1),) * d].reshape((1,) * b + K.shape)
            Y = signal.fftconvolve(X, flipped, mode="same", axes=axes) - margin
            if nonneg:
                np.maximum(Y, 0.0, out=Y)
            for i in range(d):  # the sentinel slices are exactly zero
                idx = [slice(None)] * Y.ndim
                idx[b + i] = -1
                Y[tuple(idx)] = 0.0
            target = tuple(slice(None) for _ in range(b)) + tuple(
                slice(r[i] * lat.S[i], (r[i] + 1) * lat.S[i]) for i in range(d)
            )
            out[target] = Y
        return out




def _fft_margin(K: np.ndarray, padded: tuple[int, ...], norm2: float, norm1: float) -> float:
    """The FFT correlation's error bound for a row of norms ``norm2``, ``norm1`` padded to ``padded``
    and the kernel ``K`` (docs/theory/kernels.md section 3)."""
    size = int(np.prod([p + s - 1 for p, s in zip(padded, K.shape)]))  # the transforms' length
    return _FFT_SAFETY * np.finfo(float).eps * math.log2(max(2, size)) * (
        2.0 * norm2 * float(np.sum(np.abs(K))) + norm1 * float(np.sqrt(np.sum(K * K))))




def blur_class(noise: NoiseModel, convolution: str) -> type[Blur]:
    """The blur of the ``convolution`` option: ``"auto"`` is separable for a diagonal covariance.

    Parameters
    ----------
    noise : NoiseModel
    convolution : {"auto", "separable", "fft"}
    """
    if convolution == "auto":
        return SeparableBlur if noise.is_diagonal else FFTBlur
    if convolution == "separable" and not noise.is_diagonal:
        raise InvalidValueError(
            "convolution='separable' needs a diagonal noise covariance Bw Bw^T; use 'fft'"
        )
    return {"separable": SeparableBlur, "fft": FFTBlur}[convolution]

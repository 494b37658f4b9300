"""The transition-kernel protocol of grid abstractions (docs/notes/method.md section 2).

A kernel gives ``P(cell' | cell, u)`` for every cell and input of a grid (plus an implicit
sink of value 0 that takes the mass leaving the grid or dropped); it never renormalises.
"""

from __future__ import annotations

import abc
from typing import ClassVar, Generic, TypeVar

import numpy as np
from scipy import sparse

from ..._numerics import c_strides
from ..._options import DEFAULT_SUBLATTICE, KERNELS
from ..._validation import as_int, require_finite
from ...errors import AbstractionSizeError, InvalidValueError, ShapeError
from .._grid import Grid, InputGrid
from .._noise import NoiseModel
from ._means import SuccessorMeans

__all__ = [
    "ExactKernel",
    "TransitionKernel",
    "FixedInputOperator",
    "MATRIX_BUDGET",
    "c_strides",
    "check_values",
    "check_matrix_budget",
    "kernel_deviation",
    "window_matrix",
]

#: Largest number of entries :meth:`TransitionKernel.matrix` builds for one call.
MATRIX_BUDGET = 20_000_000

_KernelT = TypeVar("_KernelT", bound="TransitionKernel")


def kernel_deviation(grid: Grid, kernel: str, sublattice: int = DEFAULT_SUBLATTICE) -> np.ndarray:
    """Per-axis bound on ``|x+ - xhat+|`` (the beta of Lemma A.1) of a kernel family on ``grid``.

    ``h/2`` (the quantisation of the successor) for ``"exact"``; ``h/2 + h/(2k)`` (plus the
    snap to the sub-lattice of spacing ``h / k``) for ``"tensor"``.  Needs no abstraction: the
    similarity can be quantified before one is built.

    Parameters
    ----------
    grid : Grid
    kernel : {"tensor", "exact"}
    sublattice : int
        ``k``, tensor kernel only.
    """
    h = np.asarray(grid.h, dtype=float)
    if kernel == "exact":
        return h / 2.0
    if kernel == "tensor":
        return h / 2.0 + h / (2.0 * as_int("sublattice", sublattice, minimum=1))
    raise InvalidValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")


def snap_to_sublattice(grid: Grid, sublattice: int, mean: np.ndarray) -> np.ndarray:
    """The point of the lattice of spacing ``h / k`` centred in the cell of ``mean``.

    ``lower + (floor((mean - lower) / (h / k)) + 0.5) h / k``: the tensor kernel's treatment of
    a successor mean (for ``k = 1`` the centre of the cell of the infinite lattice).

    Parameters
    ----------
    grid : Grid
    sublattice : int
        ``k``.
    mean : ndarray (..., d)
    """
    mean = np.asarray(mean, dtype=float)
    step = np.asarray(grid.h, dtype=float) / int(sublattice)
    lower = np.asarray(grid.lower, dtype=float)
    return lower + (np.floor((mean - lower) / step) + 0.5) * step


def check_values(W, n_cells: int) -> np.ndarray:
    """``W`` as a finite float array of shape ``(..., n_cells)``.

    Parameters
    ----------
    W : array_like
        Values on the cells (the sink's value 0 is implicit).
    n_cells : int
    """
    w = np.asarray(W, dtype=float)
    if w.ndim == 0 or w.shape[-1] != n_cells:
        raise ShapeError(
            f"W must have last dimension N = {n_cells} (one value per cell, sink excluded), "
            f"got shape {w.shape}"
        )
    require_finite("W", w)
    return w


class FixedInputOperator(abc.ABC, Generic[_KernelT]):
    """``W -> E_{u(c)}[W](c)`` with one input index per cell (policy evaluation).

    ``prepare(W)`` is the input-independent part of the expectation; its result may be shared
    by every operator of the same kernel (``finish`` of another operator accepts it).

    Parameters
    ----------
    kernel : TransitionKernel
    inputs : ndarray of int64 (..., N)
        Input index per cell (validated by the abstraction).
    """

    def __init__(self, kernel: _KernelT, inputs: np.ndarray):
        self.kernel = kernel
        self.inputs = inputs
        self._used = [int(u) for u in np.unique(inputs)]

    def __call__(self, W) -> np.ndarray:
        return self.finish(self.prepare(W))

    def prepare(self, W):
        """The input-independent part of ``E[W]`` (checked values, or their blur).

        Parameters
        ----------
        W : array_like (..., N)
        """
        return self._prepare(check_values(W, self.kernel.grid.n_cells))

    @abc.abstractmethod
    def _prepare(self, W: np.ndarray): ...

    @abc.abstractmethod
    def finish(self, prepared) -> np.ndarray:
        """``E_{u(c)}[W](c)`` from ``prepare(W)``, shape of ``inputs`` (broadcast with ``W``).

        Parameters
        ----------
        prepared
            The result of :meth:`prepare` of an operator of the same kernel.
        """


class TransitionKernel(abc.ABC):
    """``P(cell' | cell, u)`` of a grid abstraction.

    Parameters
    ----------
    means : SuccessorMeans
    grid : Grid
    inputs : InputGrid
    noise : NoiseModel
    bar : progress bar, optional
        What a kernel that builds before first use advances by its :meth:`build_work` (its
        :attr:`build_unit`); unused here.

    Attributes
    ----------
    name : str
        ``"tensor"``, ``"kronecker"`` or ``"sparse"``.
    family : str
        The ``kernel`` argument of the builder it implements: ``"tensor"`` or ``"exact"``.
    halfwidth : tuple of int
        Noise window half-width per axis (cells); the axis length where nothing is truncated.
    separable_max : bool
        Whether :meth:`max_expectation` takes the maximum over inputs axis by axis.
    """

    name: ClassVar[str]
    family: ClassVar[str]
    separable_max: bool = False
    #: What one unit of :meth:`build_work` is (the progress bar's unit).
    build_unit: ClassVar[str] = "step"

    def __init__(self, means: SuccessorMeans, grid: Grid, inputs: InputGrid, noise: NoiseModel, *, bar=None):
        self.means, self.grid, self.inputs, self.noise = means, grid, inputs, noise

    # --- sizes -------------------------------------------------------------------------------
    @classmethod
    @abc.abstractmethod
    def check_size(cls, grid: Grid, inputs: InputGrid, noise: NoiseModel, **options) -> int:
        """Raise :class:`AbstractionSizeError` beyond a budget; return the bytes to allocate.

        Called before anything large is allocated.

        Parameters
        ----------
        grid : Grid
        inputs : InputGrid
        noise : NoiseModel
        **options
            The builder's options of this kernel (e.g. ``sublattice``, ``convolution``,
            ``diagonal``); others are ignored.
        """

    @classmethod
    def build_work(cls, grid: Grid, inputs: InputGrid, noise: NoiseModel, **options) -> int:
        """Units of work (:attr:`build_unit`) the constructor reports to its progress bar, known
        before it runs; ``0``: nothing worth a bar is built before first use.

        Parameters
        ----------
        grid : Grid
        inputs : InputGrid
        noise : NoiseModel
        **options
            As for :meth:`check_size`.
        """
        return 0

    @property
    @abc.abstractmethod
    def halfwidth(self) -> tuple[int, ...]:
        """Noise window half-width per axis (cells)."""

    @property
    @abc.abstractmethod
    def deviation(self) -> np.ndarray:
        """Per-axis bound on ``|x+ - xhat+|`` (the beta of Lemma A.1) of this kernel."""

    @property
    def blurred_shape(self) -> tuple[int, ...]:
        """Shape of one array the expectation works on (memory estimates)."""
        return tuple(int(v) for v in self.grid.cells)

    def expectation_shortfall(self) -> float:
        """How far below the exact expectation of values in [0, 1] under this kernel's masses a computed
        one may lie, beyond the rounding of :attr:`summed_terms` (0 unless a kernel subtracts a bound
        of its own, as the FFT blur does)."""
        return 0.0

    @property
    def summed_terms(self) -> int:
        """Products summed one after another for one computed expectation value, at most.

        The rounding of one value of ``E[W]`` (``W`` in [0, 1]) is then below
        ``(summed_terms + 4) u`` (``u`` the unit round-off).  A kernel that keeps a whole window
        per row sums ``prod(2 L_i + 1)``; separable kernels sum ``sum`` of their axes' lengths.
        """
        return int(np.prod([2 * int(L) + 1 for L in self.halfwidth]))

    # --- the mean before the noise -----------------------------------------------------------
    @abc.abstractmethod
    def snap_mean(self, mean: np.ndarray) -> np.ndarray:
        """The kernel's treatment of the successor mean before the noise is added.

        Parameters
        ----------
        mean : ndarray (..., d)
        """

    # --- operators ---------------------------------------------------------------------------
    @abc.abstractmethod
    def expectation(self, W: np.ndarray) -> np.ndarray:
        """``E[W(x+) | cell, u]``, shape ``(..., N, M)``, for checked ``W`` of shape ``(..., N)``.

        Parameters
        ----------
        W : ndarray, shape (..., N)
            Finite values on the cells (the sink's value 0 is implicit).
        """

    @abc.abstractmethod
    def max_expectation(self, W: np.ndarray, *, return_argmax: bool = False):
        """``max_u E[W(x+) | cell, u]`` ``(..., N)`` [and the first maximising input index].

        Parameters
        ----------
        W : ndarray, shape (..., N)
            Finite values on the cells.
        return_argmax : bool
            Also return the smallest maximising input index (int64, shape ``(..., N)``).
        """

    @abc.abstractmethod
    def row(self, cell: int, u: int) -> tuple[np.ndarray, np.ndarray]:
        """Successor cells and probabilities of one row (any order, zeros allowed).

        Parameters
        ----------
        cell : int
            Flat cell index.
        u : int
            Input index.
        """

    @abc.abstractmethod
    def matrix(self, u: int, threshold: float, cells: np.ndarray | None = None) -> sparse.csr_matrix:
        """Rows of one input, entries ``<= threshold`` dropped: ``(len(cells) or N, N)``.

        Parameters
        ----------
        u : int
            Input index.
        threshold : float
            Entries ``<= threshold`` are dropped (their mass joins the sink).
        cells : ndarray of int, optional
            Flat indices of the rows (default: every cell, in order).
        """

    @abc.abstractmethod
    def fixed_input(self, inputs: np.ndarray) -> FixedInputOperator:
        """The operator ``W -> E_{u(c)}[W](c)`` for input indices ``inputs (..., N)``.

        Parameters
        ----------
        inputs : ndarray of int64, shape (..., N)
            Input index per cell (validated by the abstraction).
        """

    # --- shared helpers ----------------------------------------------------------------------
    def _max_over_inputs(self, values_of, shape, return_argmax: bool):
        """Running maximum of ``values_of(u)`` over the inputs (ties: smallest index).

        Without the argmax one in-place maximum per input (no comparison mask, no copy).
        """
        return max_over(((u, values_of(u)) for u in range(self.inputs.n_inputs)), shape, return_argmax)


def max_over(pairs, shape, return_argmax: bool):
    """Running maximum over ``(u, values)`` pairs in any order (ties: the smallest ``u``).

    Parameters
    ----------
    pairs : iterable of (int, ndarray)
        Input index and its values, each of ``shape``.
    shape : tuple of int
    return_argmax : bool
        Also return the maximising input per entry (int64).
    """
    best = np.full(shape, -np.inf)
    if not return_argmax:
        for _, vals in pairs:
            np.maximum(best, vals, out=best)
        return best
    arg = np.full(shape, np.iinfo(np.int64).max, dtype=np.int64)
    for u, vals in pairs:
        better = (vals > best) | ((vals == best) & (arg > u))
        np.copyto(arg, u, where=better)
        np.copyto(best, vals, where=better)
    return best, arg


class ExactKernel(TransitionKernel):
    """The exact kernels: Gaussian cell masses around the true mean (deviation ``h/2``).

    A subclass gives :meth:`input_expectation`; the expectation, its maximum and the
    fixed-input operator are built from it.
    """

    family = "exact"

    @property
    def deviation(self) -> np.ndarray:
        """``h/2``: the quantisation of the successor only."""
        return kernel_deviation(self.grid, "exact")

    def snap_mean(self, mean: np.ndarray) -> np.ndarray:
        """The identity: the exact kernel spreads the true mean."""
        return np.array(mean, dtype=float)

    @abc.abstractmethod
    def input_expectation(self, u: int, W: np.ndarray) -> np.ndarray:
        """``P_u W`` for values ``W (..., N)``, shape ``(..., N)``.

        Parameters
        ----------
        u : int
            Input index.
        W : ndarray (..., N)
        """

    def input_expectations(self, W: np.ndarray, inputs=None):
        """``(u, P_u W)`` for the inputs ``u`` (default all), each once, in an order of the kernel's.

        A subclass may share work between inputs (the Kronecker kernel shares its per-axis
        products).

        Parameters
        ----------
        W : ndarray (..., N)
        inputs : iterable of int, optional
        """
        for u in (range(self.inputs.n_inputs) if inputs is None else sorted(inputs)):
            yield u, self.input_expectation(u, W)

    def expectation(self, W: np.ndarray) -> np.ndarray:
        out = np.empty(W.shape + (self.inputs.n_inputs,))
        for u, vals in self.input_expectations(W):
            out[..., u] = vals
        return out

    def max_expectation(self, W: np.ndarray, *, return_argmax: bool = False):
        return max_over(self.input_expectations(W), W.shape, return_argmax)

    def fixed_input(self, inputs: np.ndarray) -> FixedInputOperator:
        return _ExactFixedInput(self, inputs)


class _ExactFixedInput(FixedInputOperator[ExactKernel]):
    """One expectation per input used by the policy, then a pick per cell."""

    def _prepare(self, W: np.ndarray):
        return W

    def finish(self, prepared) -> np.ndarray:
        W = np.broadcast_to(prepared, self.inputs.shape)
        out = np.zeros(W.shape)
        for u, vals in self.kernel.input_expectations(np.ascontiguousarray(W), self._used):
            np.copyto(out, vals, where=self.inputs == u)
        return out


def check_matrix_budget(entries: int) -> None:
    """Raise :class:`AbstractionSizeError` when one matrix would exceed :data:`MATRIX_BUDGET`."""
    if entries > MATRIX_BUDGET:
        raise AbstractionSizeError(
            f"the transition matrix of one input would hold {entries} entries "
            f"(budget {MATRIX_BUDGET}); export or inspect a smaller abstraction, or fewer cells at a time"
        )


def window_matrix(grid: Grid, j0: np.ndarray, shape: tuple, vals: np.ndarray,
                  threshold: float) -> sparse.csr_matrix:
    """Sparse matrix with ``vals[n, w]`` at cell ``j0[n] + w`` of a box window (in-grid only).

    Parameters
    ----------
    grid : Grid
    j0 : ndarray of int (R, d)
        Window origin (lowest cell) per row.
    shape : tuple of int
        Window cells per axis; ``w`` runs over them in C order.
    vals : ndarray (R, prod(shape))
    threshold : float
        Entries ``<= threshold`` are dropped.

    Returns
    -------
    csr_matrix (R, N)
        Sorted indices (the columns of a C-order window with a fixed origin increase).
    """
    R, d = j0.shape
    strides = c_strides(grid.cells)
    inside = np.ones((R,) + tuple(shape), dtype=bool)
    cols = np.zeros((R,) + tuple(shape), dtype=np.int64)
    for i in range(d):
        t = j0[:, i, None] + np.arange(shape[i])[None, :]
        axis_shape = [R] + [1] * d
        axis_shape[1 + i] = shape[i]
        inside &= ((t >= 0) & (t < grid.cells[i])).reshape(axis_shape)
        cols += (t * int(strides[i])).reshape(axis_shape)
    keep = inside.reshape(R, -1) & (vals > threshold)
    indptr = np.concatenate([[0], np.cumsum(keep.sum(axis=1))])
    return sparse.csr_matrix((vals[keep], cols.reshape(R, -1)[keep], indptr), shape=(R, grid.n_cells))

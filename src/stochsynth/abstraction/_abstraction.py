"""Grid abstractions ``xhat+ = Pi(A xhat + B uhat + Bw what)`` (eq:model_MLAbsLTI, docs/notes/method.md section 2).

:class:`GridAbstraction` is the facade the synthesis, the export and the controllers use; the
transition kernel behind it is chosen by :func:`~stochsynth.abstraction.kernels.select_kernel`.
Both kernel families are sound: mass is only dropped (it counts as failure, like the sink),
rows are never renormalised.  Derivations: ``docs/theory/kernels.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse

from .._memory import check_memory
from .._options import DEFAULT_KERNEL, KERNELS, Kernel
from .._progress import progress_bar, wants_progress
from .._threads import blas_threads
from .._validation import check_cells, check_index, check_index_range, check_threshold, readonly_array
from ..errors import InvalidValueError, ShapeError
from ..model import LinearStochasticSystem
from ._grid import Grid, InputGrid
from ._noise import NoiseModel
from ._settings import DEFAULT_TENSOR, TensorSettings, check_tensor
from .kernels import FixedInputOperator, SuccessorMeans, TransitionKernel, select_kernel
from .kernels._base import check_values, snap_to_sublattice
from .kernels._means import diagonal_structure

__all__ = ["GridAbstraction", "build_abstraction"]


@dataclass(frozen=True, eq=False)
class GridAbstraction:
    """A finite abstraction of a stochastic system on a grid (plus an implicit sink of value 0).

    Built by :func:`build_abstraction`; do not instantiate directly.

    Attributes
    ----------
    system : LinearStochasticSystem
    grid : Grid
    inputs : InputGrid
    kernel : {"tensor", "exact"}
    sublattice : int
    truncation : float
        Per-axis noise tail bound dropped by truncation.
    deviation : ndarray (n,)
        Per-axis bound on ``|x+ - xhat+|`` between concrete and abstract successors (the beta
        of Lemma A.1): ``h/2`` exact, ``h`` tensor, ``h/2 + h/(2k)`` tensor with sub-lattice k.
    halfwidth : tuple of int
        Noise window half-width per axis (cells); the exact Kronecker path does not truncate
        and reports the axis length.
    transition_kernel : TransitionKernel or None
        The kernel implementation (``kernels.TensorKernel``, ``KroneckerKernel`` or
        ``SparseKernel``); ``None`` for an abstraction restored from a controller file
        (:meth:`restored`), which can run a controller but not compute expectations.
    dynamics : callable or None
        The custom deterministic map ``f(x, u)`` of a tensor abstraction, else ``None``.
    """

    system: LinearStochasticSystem
    grid: Grid
    inputs: InputGrid
    kernel: Kernel
    sublattice: int
    truncation: float
    deviation: np.ndarray
    halfwidth: tuple[int, ...]
    transition_kernel: TransitionKernel | None = field(repr=False)
    dynamics: Callable | None = field(default=None, repr=False)

    @classmethod
    def restored(cls, system, grid: Grid, inputs: InputGrid, *, kernel: Kernel, sublattice: int, truncation: float,
                 deviation, halfwidth) -> GridAbstraction:
        """An abstraction without its transition kernel: what a controller needs (the grid, the
        inputs, the kernel's snap of the mean, its deviation), read back from a file.

        Parameters
        ----------
        system : LinearStochasticSystem
        grid : Grid
        inputs : InputGrid
        kernel : {"tensor", "exact"}
        sublattice : int
        truncation : float
        deviation : array_like, shape (n,)
        halfwidth : sequence of int
        """
        tensor = TensorSettings(sublattice=sublattice)
        _check_build_arguments(system, grid, inputs, kernel, tensor, truncation, None)
        return cls(system=system, grid=grid, inputs=inputs, kernel=kernel, sublattice=int(sublattice),
                   truncation=float(truncation), deviation=readonly_array(deviation),
                   halfwidth=tuple(int(h) for h in halfwidth), transition_kernel=None)

    @property
    def kernel_impl(self) -> TransitionKernel:
        """The transition kernel; refused for an abstraction restored without one."""
        if self.transition_kernel is None:
            raise InvalidValueError("this abstraction was restored from a controller file without its transition "
                                    "kernel: rebuild it with build_abstraction (stochsynth verify does) to compute "
                                    "expectations")
        return self.transition_kernel

    @property
    def n_cells(self) -> int:
        return self.grid.n_cells

    @property
    def n_inputs(self) -> int:
        return self.inputs.n_inputs

    @property
    def blurred_shape(self) -> tuple[int, ...]:
        """Shape of one blurred value array (tensor kernel), the grid cells otherwise.

        Used for memory estimates (:mod:`stochsynth._memory`).
        """
        return self.kernel_impl.blurred_shape

    def max_expectation_bytes(self, batch: int) -> int | None:
        """Peak bytes of one recording ``max_expectation`` on ``batch`` value arrays, when the
        kernel can count them (the tensor kernel's compact path), else ``None``.

        Parameters
        ----------
        batch : int
            Value arrays expected at once (the live DFA states).
        """
        count = getattr(self.kernel_impl, "max_expectation_bytes", None)
        return None if count is None else count(batch, argmax=True)

    @property
    def uses_separable_max(self) -> bool:
        """Whether :meth:`max_expectation` uses the separable max fast path."""
        return bool(self.kernel_impl.separable_max)

    def snap_mean(self, mean) -> np.ndarray:
        """The kernel's treatment of a successor mean before the noise is added.

        The identity for ``kernel="exact"``; the snap to the lattice of cell centres (spacing
        ``h / sublattice``) for ``kernel="tensor"``.

        Parameters
        ----------
        mean : array_like, shape (..., n)

        Returns
        -------
        ndarray, shape (..., n)
        """
        m = np.asarray(mean, dtype=float)
        if m.ndim == 0 or m.shape[-1] != self.grid.dim:
            raise ShapeError(f"mean must have last dimension {self.grid.dim}, got shape {m.shape}")
        if self.transition_kernel is None:  # restored: the kernel family's own rule
            return snap_to_sublattice(self.grid, self.sublattice, m) if self.kernel == "tensor" else np.array(m)
        return self.transition_kernel.snap_mean(m)

    def expectation(self, W) -> np.ndarray:
        """``E[W(x+) | cell, u]`` for every cell and input.

        Parameters
        ----------
        W : array_like, shape (..., N)
            Values on the cells (the sink's value 0 is implicit).

        Returns
        -------
        ndarray, shape (..., N, M)
        """
        return self.kernel_impl.expectation(check_values(W, self.n_cells))

    def max_expectation(self, W, *, return_argmax: bool = False):
        """``max_u E[W(x+) | cell, u]``, shape ``(..., N)`` [and the first maximising input index].

        Memory stays ``O(N)`` per batch entry beyond the blurred value array; ties are broken
        towards the smallest input index (the same as ``expectation(W).argmax(-1)``).

        Parameters
        ----------
        W : array_like, shape (..., N)
        return_argmax : bool
            Also return the maximising input indices (int64, shape ``(..., N)``).
        """
        return self.kernel_impl.max_expectation(check_values(W, self.n_cells),
                                                      return_argmax=bool(return_argmax))

    def transition_row(self, cell: int, input: int) -> tuple[np.ndarray, np.ndarray]:
        """Successor cells (sorted flat indices) and their probabilities (> 0) of one row.

        ``1 - probs.sum()`` is the mass of the sink (leaving the grid or dropped).

        Parameters
        ----------
        cell : int
        input : int
        """
        cell = check_index("cell", cell, self.n_cells)
        input = check_index("input", input, self.n_inputs)
        idx, p = self.kernel_impl.row(cell, input)
        keep = p > 0.0
        idx, p = idx[keep], p[keep]
        order = np.argsort(idx, kind="stable")
        return idx[order].astype(np.int64), p[order]

    def transition_matrix(self, input: int, *, threshold: float = 0.0, cells=None) -> sparse.csr_matrix:
        """Rows of one input as a sparse matrix (sorted indices).

        Entries ``<= threshold`` are dropped (their mass joins the sink; sound).  Meant for
        export and checks: it refuses to build more than ``kernels.MATRIX_BUDGET`` entries
        in one call (:class:`AbstractionSizeError`); pass ``cells`` to stream the rows.

        Parameters
        ----------
        input : int
        threshold : float
            In ``[0, 1)``.
        cells : array_like of int, optional
            Flat cell indices of the rows (default: every cell, in order).

        Returns
        -------
        csr_matrix, shape (len(cells), N) or (N, N)
        """
        input = check_index("input", input, self.n_inputs)
        threshold = check_threshold(threshold)
        if cells is not None:
            cells = check_cells(cells, self.n_cells)
        P = self.kernel_impl.matrix(input, threshold, cells).tocsr()
        P.eliminate_zeros()
        P.sort_indices()
        return P

    def fixed_input_operator(self, inputs) -> FixedInputOperator:
        """The linear map ``W -> E_{u(c)}[W](c)`` for a fixed input index per cell.

        Used to evaluate a stored policy (policy evaluation).  ``inputs`` has shape
        ``(..., N)``; the operator maps values of the same shape to expectations of that shape.
        For the tensor kernel it costs one blur plus one gather per call.

        Parameters
        ----------
        inputs : array_like of int, shape (..., N)
        """
        U = np.asarray(inputs)
        if U.dtype.kind not in "iu" or U.ndim == 0 or U.shape[-1] != self.n_cells:
            raise ShapeError(
                f"inputs must be integer indices of shape (..., {self.n_cells}), got {U.dtype} {U.shape}"
            )
        check_index_range("input", U, self.n_inputs)
        return self.kernel_impl.fixed_input(U.astype(np.int64))

    def __repr__(self):
        return (
            f"GridAbstraction(kernel={self.kernel!r}, sublattice={self.sublattice}, "
            f"grid={self.grid!r}, inputs={self.inputs!r}, halfwidth={self.halfwidth})"
        )




def build_abstraction(
    system,
    grid: Grid,
    inputs: InputGrid,
    *,
    kernel: Kernel = DEFAULT_KERNEL,
    tensor: TensorSettings = DEFAULT_TENSOR,
    truncation: float = 1e-12,
    dynamics: Callable | None = None,
    progress: bool | None = None,
) -> GridAbstraction:
    """Build the grid abstraction of ``system`` (eq:model_MLAbsLTI).

    Parameters
    ----------
    system : LinearStochasticSystem
        Supplies A, B, the offset (unless ``dynamics`` is given) and the noise covariance
        ``Bw Bw^T``.
    grid : Grid
        Grid of the state box or of a sub-box of it.
    inputs : InputGrid
        Finite input set (points of dimension ``system.m``).
    kernel : {"tensor", "exact"}
        ``"exact"``: Gaussian cell masses around the true mean (deviation ``h/2``);
        ``"tensor"``: around the mean snapped to the lattice (deviation ``h/2 + h/(2k)``).
    tensor : TensorSettings
        Tensor kernel only: its sub-lattice ``k`` and its convolution (default
        ``TensorSettings()``: ``k = 1``, the blur chosen by the covariance).  With
        ``kernel="exact"`` only the default is accepted.
    truncation : float
        Per-axis noise tail mass dropped by the kernel window, in (0, 0.5).
    dynamics : callable, optional
        Tensor kernel only: deterministic map ``f(x (N, n), u (N, m)) -> (N, n)`` replacing
        ``A x + B u + c``.
    progress : bool, optional
        A progress bar on stderr while the kernel is built (the exact kernel's stored rows, chunk
        by chunk; the tensor kernel's passes over the cells, one per input and axis, where it has
        them); default: when stderr is a terminal.  Kernels built when first used (the exact
        Kronecker kernel, rows recomputed at every sweep) and the tensor kernel of a diagonal
        A and B have nothing to show.

    Returns
    -------
    GridAbstraction

    Raises
    ------
    ShapeError, InvalidValueError, AbstractionSizeError, MemoryBudgetError
        Naming the offending argument, or the size needed; all before anything large is
        allocated.
    """
    _check_build_arguments(system, grid, inputs, kernel, tensor, truncation, dynamics)
    Bw = np.asarray(system.Bw, dtype=float)
    noise = NoiseModel.from_noise_matrix(Bw, float(truncation))
    diagonal_A, diagonal = diagonal_structure(system.A, system.B, dynamics)
    cls = select_kernel(kernel, diagonal_A=diagonal_A, diagonal_noise=noise.is_diagonal)
    options = {"sublattice": tensor.sublattice, "convolution": tensor.convolution} if kernel == "tensor" else {}
    needed = cls.check_size(grid, inputs, noise, diagonal=diagonal, **options)
    check_memory(needed, what=f"build_abstraction(kernel={kernel!r}) on {grid.n_cells} cells x {inputs.n_inputs} inputs")
    work = cls.build_work(grid, inputs, noise, diagonal=diagonal, **options)
    bar = progress_bar(work, enabled=work > 0 and wants_progress(progress), desc=f"{kernel} kernel", unit=cls.build_unit)
    try:
        with blas_threads():
            means = SuccessorMeans(system, grid, inputs, dynamics)
            impl = cls(means, grid, inputs, noise, bar=bar, **options)
    finally:
        if bar is not None:
            bar.close()
    return GridAbstraction(
        system=system,
        grid=grid,
        inputs=inputs,
        kernel=kernel,
        sublattice=tensor.sublattice,
        truncation=float(truncation),
        deviation=readonly_array(impl.deviation),
        halfwidth=impl.halfwidth,
        transition_kernel=impl,
        dynamics=dynamics,
    )


def _check_build_arguments(system, grid, inputs, kernel, tensor, truncation, dynamics):
    """The checks of :func:`build_abstraction`'s arguments, in this order (the first mistake is the one named)."""
    _check_argument_types(system, grid, inputs)
    _check_dimensions(system, grid, inputs)
    _check_kernel_options(kernel, tensor, truncation)
    _check_dynamics(kernel, dynamics)


def _check_argument_types(system, grid, inputs) -> None:
    """``grid`` is a Grid, ``inputs`` an InputGrid and ``system`` has what a linear system has."""
    if not isinstance(grid, Grid):
        raise InvalidValueError(f"grid must be a stochsynth.abstraction.Grid, got {type(grid).__name__}")
    if not isinstance(inputs, InputGrid):
        raise InvalidValueError(f"inputs must be a stochsynth.abstraction.InputGrid, got {type(inputs).__name__}")
    for attr in ("A", "B", "Bw", "states"):
        if not hasattr(system, attr):
            raise InvalidValueError(f"system must be a LinearStochasticSystem (missing {attr!r})")


def _check_dimensions(system, grid: Grid, inputs: InputGrid) -> None:
    """The grid and the inputs have the system's dimensions, and the grid lies inside its state space."""
    n, m = system.A.shape[0], system.B.shape[1]
    if grid.dim != n:
        raise ShapeError(f"grid has dimension {grid.dim} but the system state has dimension {n}")
    if inputs.dim != m:
        raise ShapeError(f"inputs have dimension {inputs.dim} but the system input has dimension {m}")
    if not grid.box.sub_box_of(system.states):
        raise InvalidValueError(f"grid box {grid.box!r} is not inside the state space {system.states!r}")


def _check_kernel_options(kernel, tensor, truncation) -> None:
    """A known kernel, tensor settings (other than the default with the tensor kernel only) and a
    truncation in (0, 0.5)."""
    if kernel not in KERNELS:
        raise InvalidValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
    tensor = check_tensor(tensor)
    if kernel == "exact" and tensor.sublattice != DEFAULT_TENSOR.sublattice:
        raise InvalidValueError(f"sublattice applies to kernel='tensor' only, got {tensor!r} with kernel='exact'")
    if kernel == "exact" and tensor.convolution != DEFAULT_TENSOR.convolution:
        raise InvalidValueError(f"convolution applies to kernel='tensor' only, got {tensor!r} with kernel='exact'")
    if not isinstance(truncation, (int, float, np.floating)) or not 0.0 < float(truncation) < 0.5:
        raise InvalidValueError(f"truncation must be a float in (0, 0.5), got {truncation!r}")


def _check_dynamics(kernel, dynamics) -> None:
    """A map ``f(x, u)`` replacing ``A x + B u + c``: callable, with the tensor kernel only."""
    if dynamics is None:
        return
    if kernel != "tensor":
        raise InvalidValueError("dynamics=f is only supported with kernel='tensor'")
    if not callable(dynamics):
        raise InvalidValueError(f"dynamics must be callable f(x, u), got {type(dynamics).__name__}")

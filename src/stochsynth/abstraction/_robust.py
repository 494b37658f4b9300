"""Robust grid abstractions of nonlinear systems ``x+ = f(x, u) + Bw w`` (docs/theory/nonlinear.md).

The abstract state is the cell that contains ``x``.  For a cell ``X_c`` and an input ``u`` the
mean ``f(x, u)`` lies in the enclosure ``R(c, u)`` of ``f`` on the cell, and the successor is
``N(m, Sigma)`` for some ``m`` in ``R``.  With ``g(m) = E[W(cell(m + Bw w))]`` (the sink counts
0) a lower bound of ``min_{m in R} g(m)`` is the minimum of ``g`` over the points of a mean
lattice covering ``R``, less the interpolation loss ``sum_i s_i^2 kappa / (8 sigma_i^2)`` and
the rounding of the computation: the abstraction never averages over ``m``, it takes the worst.

Here the data type, its operator and its builder (the enclosures, the step loss); the mean
lattice, its sparse tables and the queries' index boxes: ``_robust_lattice``; the worst-case
readings of a query: ``_robust_queries``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._memory import check_memory
from .._numerics import UNIT_ROUNDOFF
from .._options import DEFAULT_STEP_LOSS
from .._progress import progress_bar, wants_progress
from .._validation import readonly_array
from ..errors import InvalidValueError, ShapeError
from ..model import NonlinearStochasticSystem
from ._grid import Grid, InputGrid
from ._robust_lattice import _axis_masses, _lattice_axis, _queries, _query_chunks, lattice_table
from ._robust_queries import _covering_minimum, _interpolated_minimum, _Queries
from .kernels._base import FixedInputOperator, check_values

__all__ = ["CURVATURE", "RobustAbstraction", "build_robust_abstraction"]

#: ``sup |d^2/dm^2 E[W(m + sigma z)]| <= CURVATURE / sigma^2`` for values in [0, 1]:
#: ``int (phi'')^+ = 2 phi(sigma) / sigma`` of the density of N(0, sigma^2).
CURVATURE = 2.0 * math.exp(-0.5) / math.sqrt(2.0 * math.pi) * (1.0 + 1e-12)

_MEMORY_QUERIES = 200_000  # enclosures computed at once (cells x inputs)


@dataclass(frozen=True, eq=False)
class RobustAbstraction:
    """The robust abstraction of a nonlinear system on a grid (build with :func:`build_robust_abstraction`).

    Attributes
    ----------
    system : NonlinearStochasticSystem
    grid : Grid
    inputs : InputGrid
    reach_lower, reach_upper : ndarray, shape (N, M, n)
        The enclosure ``R(c, u)`` of the mean for every cell and input.
    lattice : tuple of ndarray
        The mean lattice per axis (increasing points).
    sigma : ndarray, shape (n,)
        Noise standard deviation per axis (the covariance is diagonal).
    step_loss : float
        What one step takes off every value: the interpolation loss of the lattice plus the
        rigorous bound on the rounding of one computed value.
    loss_target : float
        The ``step_loss`` asked of :func:`build_robust_abstraction` (it sets the lattice).
    """

    system: NonlinearStochasticSystem
    grid: Grid
    inputs: InputGrid
    reach_lower: np.ndarray = field(repr=False)
    reach_upper: np.ndarray = field(repr=False)
    lattice: tuple[np.ndarray, ...] = field(repr=False)
    sigma: np.ndarray = field(repr=False)
    step_loss: float
    loss_target: float
    _masses: tuple[np.ndarray, ...] = field(repr=False, init=False)
    _query: _Queries = field(repr=False, init=False)

    kernel = "robust"

    @classmethod
    def restored(cls, system: NonlinearStochasticSystem, grid: Grid, inputs: InputGrid, *,
                 step_loss: float) -> RobustAbstraction:
        """An abstraction without its operator: what a controller needs (the grid and the inputs),
        read back from a file.  :meth:`expectation` and the operators refuse to run on it.

        Parameters
        ----------
        system : NonlinearStochasticSystem
        grid : Grid
        inputs : InputGrid
        step_loss : float
            The ``step_loss`` it was built with (:attr:`loss_target`; a rebuilt one uses it).
        """
        empty = readonly_array(np.zeros((0, 0, grid.dim)))
        return cls(system=system, grid=grid, inputs=inputs, reach_lower=empty, reach_upper=empty, lattice=(),
                   sigma=readonly_array(_axis_deviations(system)), step_loss=float("nan"),
                   loss_target=float(step_loss))

    def _operator_query(self) -> _Queries:
        query = self.__dict__.get("_query")
        if query is None:
            raise InvalidValueError("this robust abstraction was restored from a controller file without its operator: "
                                    "rebuild it with build_robust_abstraction (stochsynth verify does) to compute bounds")
        return query

    @property
    def n_cells(self) -> int:
        return self.grid.n_cells

    @property
    def n_inputs(self) -> int:
        return self.inputs.n_inputs

    @property
    def kernel_impl(self) -> RobustAbstraction:
        """The operator itself (the synthesis asks a kernel for its rounding)."""
        return self

    @property
    def summed_terms(self) -> int:
        """Products summed for one lattice value (the operator subtracts its own rounding)."""
        return int(sum(int(n) for n in self.grid.cells))

    @property
    def blurred_shape(self) -> tuple[int, ...]:
        """Shape of the mean lattice (one blurred value array)."""
        return tuple(int(p.size) for p in self.lattice)

    @property
    def label_margin(self) -> np.ndarray:
        """Per output axis, how far ``C x`` may be from ``C`` of its cell centre: ``|C| h / 2``."""
        return np.abs(np.asarray(self.system.C, float)) @ (0.5 * np.asarray(self.grid.h, float))

    def max_expectation_bytes(self, batch: int) -> int:
        """Peak bytes of one ``max_expectation`` on ``batch`` value arrays.

        Parameters
        ----------
        batch : int
        """
        query = self._operator_query()
        lattice = int(np.prod(self.blurred_shape))
        tables = lattice * 8 * (int(np.prod(query.levels)) + 2)
        return tables + query.size * 8 * 4 + int(batch) * self.n_cells * 16

    # --- the operator ---------------------------------------------------------------------------
    def expectation(self, W) -> np.ndarray:
        """A lower bound of ``E[W(x+) | x, u]`` over the cell of ``x``, every cell and input.

        Parameters
        ----------
        W : array_like, shape (..., N)
            Values in [0, 1] on the cells (the sink's value 0 is implicit).

        Returns
        -------
        ndarray, shape (..., N, M)
        """
        query = self._operator_query()
        w = _check_unit_values(W, self.n_cells)
        out = np.empty(w.shape + (self.n_inputs,))
        for index in np.ndindex(*w.shape[:-1]):
            out[index] = self._bounds(self._table(w[index]), query).reshape(self.n_cells, self.n_inputs)
        return out

    def max_expectation(self, W, *, return_argmax: bool = False):
        """``max_u`` of :meth:`expectation`, shape ``(..., N)`` [and the first maximising input].

        Parameters
        ----------
        W : array_like, shape (..., N)
        return_argmax : bool
        """
        vals = self.expectation(W)
        best = vals.max(axis=-1)
        if not return_argmax:
            return best
        return best, vals.argmax(axis=-1).astype(np.int64)

    def fixed_input_operator(self, inputs) -> _FixedInput:
        """``W -> expectation(W)[c, u(c)]`` for a fixed input index per cell (policy evaluation).

        Parameters
        ----------
        inputs : array_like of int, shape (..., N)
        """
        U = np.asarray(inputs)
        if U.dtype.kind not in "iu" or U.ndim == 0 or U.shape[-1] != self.n_cells:
            raise ShapeError(f"inputs must be integer indices of shape (..., {self.n_cells}), got {U.dtype} {U.shape}")
        if U.size and (U.min() < 0 or U.max() >= self.n_inputs):
            raise InvalidValueError(f"input indices must lie in 0..{self.n_inputs - 1}")
        self._operator_query()
        return _FixedInput(self, U.astype(np.int64))

    def _table(self, w: np.ndarray) -> np.ndarray:
        """The sparse table of ``g`` on the lattice (:func:`lattice_table`)."""
        return lattice_table(w.reshape(self.grid.cells), self._masses, self._query.levels)

    def _bounds(self, table: np.ndarray, q: _Queries, rows: np.ndarray | None = None, *,
                tight: bool = False) -> np.ndarray:
        """``max(min over the covering lattice box - step_loss, 0)`` of the queries ``rows``.

        ``tight``: small covering boxes (at most 3 lattice points per axis) take the exact
        minimum of the multilinear interpolant over ``R`` instead (never lower; a few times the
        cost, so only the policy's evaluation, with one input per cell, asks for it).
        """
        flat = table.reshape(-1)
        if rows is None:  # every query (the optimal sweeps): no copies of the per-query arrays
            best = _covering_minimum(flat, q.large, None)
            valid = q.valid
        else:
            small = q.is_small[rows] if tight else np.zeros(rows.shape[0], dtype=bool)
            best = np.empty(rows.shape[0])
            best[small] = _interpolated_minimum(flat, q.small, q.slot[rows[small]])
            best[~small] = _covering_minimum(flat, q.large, rows[~small])
            valid = q.valid[rows]
        out = np.maximum(best - self.step_loss, 0.0)
        out[~valid] = 0.0
        return out


class _FixedInput(FixedInputOperator):
    """The policy-evaluation operator of a :class:`RobustAbstraction` (``prepare`` / ``finish``);
    ``prepare`` builds the lattice tables, which every operator of the abstraction shares."""

    def _prepare(self, W: np.ndarray):
        w = _require_unit(W)  # the base class has checked the shape and finiteness
        return w.shape, [self.kernel._table(w[i]) for i in np.ndindex(*w.shape[:-1])]

    def finish(self, prepared) -> np.ndarray:
        """The bounds under this operator's inputs from :meth:`prepare`.

        Parameters
        ----------
        prepared
        """
        shape, tables = prepared
        ab = self.kernel
        inputs = np.broadcast_to(self.inputs, shape)
        out = np.empty(shape)
        cells = np.arange(ab.n_cells, dtype=np.int64)
        for k, index in enumerate(np.ndindex(*shape[:-1])):
            rows = cells * ab.n_inputs + inputs[index]
            out[index] = ab._bounds(tables[k], ab._query, rows, tight=True)
        return out


def _check_unit_values(W, n_cells: int) -> np.ndarray:
    return _require_unit(check_values(W, n_cells))


def _require_unit(w: np.ndarray) -> np.ndarray:
    """``w`` (finite, checked) when its values lie in [0, 1], which the curvature term assumes."""
    if w.size and (w.min() < 0.0 or w.max() > 1.0):
        raise InvalidValueError("the robust abstraction bounds expectations of values in [0, 1] "
                                f"(its interpolation loss assumes it), got values in [{w.min():.3g}, {w.max():.3g}]")
    return w


def build_robust_abstraction(system: NonlinearStochasticSystem, grid: Grid, inputs: InputGrid, *,
                             step_loss: float = DEFAULT_STEP_LOSS, progress: bool | None = None) -> RobustAbstraction:
    """The robust abstraction of ``system`` on ``grid`` with the abstract inputs ``inputs``.

    Parameters
    ----------
    system : NonlinearStochasticSystem
        With a diagonal noise covariance ``Bw Bw^T``.
    grid : Grid
        Cells of the state space (leaving the grid is failure).
    inputs : InputGrid
        Abstract inputs, applied exactly by the controller; inside the input box.
    step_loss : float
        Target interpolation loss per step, in (0, 0.1]: the mean lattice spacing is
        ``s_i = sigma_i sqrt(8 step_loss / (n kappa))``.  Smaller is tighter and slower.
    progress : bool, optional
        A progress bar on stderr (the enclosures per input chunk, then the queries per chunk);
        default: when stderr is a terminal.

    Raises
    ------
    InvalidValueError, ShapeError
        Naming the argument: a correlated noise, inputs outside U, a map without enclosure.
    """
    if not isinstance(system, NonlinearStochasticSystem):
        raise InvalidValueError(f"system must be a NonlinearStochasticSystem, got {type(system).__name__}")
    if not isinstance(grid, Grid) or not isinstance(inputs, InputGrid):
        raise InvalidValueError("grid must be a Grid and inputs an InputGrid")
    n = system.n
    if grid.dim != n:
        raise ShapeError(f"the grid has dimension {grid.dim}, the system {n}")
    if inputs.dim != system.m:
        raise ShapeError(f"the inputs have dimension {inputs.dim}, the system {system.m}")
    if not np.all(system.inputs.contains(inputs.points)):
        raise InvalidValueError("every abstract input must lie in the input box U")
    loss = float(step_loss)
    if not 0.0 < loss <= 0.1:
        raise InvalidValueError(f"step_loss must lie in (0, 0.1], got {step_loss!r}")
    sigma = _axis_deviations(system)
    spacing = sigma * math.sqrt(8.0 * loss / (n * CURVATURE))
    chunk = max(1, _MEMORY_QUERIES // max(grid.n_cells, 1))
    work = len(range(0, inputs.n_inputs, chunk)) + 2 * len(_query_chunks(grid.n_cells * inputs.n_inputs))
    bar = progress_bar(work, enabled=wants_progress(progress), desc="robust abstraction", unit="chunk")
    try:
        lower, upper = _reach_boxes(system, grid, inputs, chunk, bar)
        lattice, masses, queries = _lattice_and_queries(lower, upper, grid, sigma, spacing, loss, bar)
    finally:
        if bar is not None:
            bar.close()
    used = np.array([float(np.max(np.diff(p), initial=0.0)) for p in lattice])
    interpolation = float(np.sum(used**2 * CURVATURE / (8.0 * sigma**2))) * (1.0 + 1e-12)
    out = RobustAbstraction(system=system, grid=grid, inputs=inputs, reach_lower=readonly_array(lower),
                            reach_upper=readonly_array(upper), lattice=lattice, sigma=readonly_array(sigma),
                            step_loss=interpolation + _rounding(grid, sigma), loss_target=loss)
    object.__setattr__(out, "_masses", masses)
    object.__setattr__(out, "_query", queries)
    return out


def _lattice_and_queries(lower, upper, grid: Grid, sigma, spacing, loss: float, bar):
    """The mean lattice (after its memory check), the masses per axis and the queries."""
    n = grid.dim
    lattice = tuple(_lattice_axis(lower[..., i], upper[..., i], grid, i, sigma[i], spacing[i]) for i in range(n))
    per_sigma = math.sqrt(n * CURVATURE / (8.0 * loss))
    check_memory(int(np.prod([p.size for p in lattice], dtype=float)) * 8 * 8,
                 what=f"the mean lattice of {tuple(p.size for p in lattice)} points ({per_sigma:.0f} per noise "
                      f"standard deviation and axis at step_loss {loss:g}; a larger step_loss makes it coarser)")
    masses = tuple(_axis_masses(lattice[i], grid, i, sigma[i]) for i in range(n))
    return lattice, masses, _queries(lower, upper, lattice, bar)


def _axis_deviations(system: NonlinearStochasticSystem) -> np.ndarray:
    cov = np.asarray(system.noise_cov, dtype=float)
    off = cov - np.diag(np.diag(cov))
    if np.any(off != 0.0):
        i, j = (int(v) for v in np.argwhere(off != 0.0)[0])
        raise InvalidValueError(f"the robust abstraction needs independent noise per axis (Bw Bw^T diagonal); "
                                f"the covariance has entry ({i}, {j}) = {cov[i, j]:.3g}")
    sigma = np.sqrt(np.diag(cov))
    if np.any(sigma <= 0.0):
        raise InvalidValueError(f"every state axis needs noise for the robust abstraction; axis "
                                f"{int(np.flatnonzero(sigma <= 0)[0]) + 1} has none")
    return sigma


def _reach_boxes(system, grid: Grid, inputs: InputGrid, chunk: int, bar=None) -> tuple[np.ndarray, np.ndarray]:
    """``R(c, u)`` for every cell and input, ``(N, M, n)``, in chunks of ``chunk`` inputs."""
    N, M, n = grid.n_cells, inputs.n_inputs, grid.dim
    cell_lo, cell_hi = grid.cell_bounds(np.arange(N, dtype=np.int64))
    # the points the grid locates in a cell (floor((x - lower) / h)) may miss its float edges by a
    # few ulps of the coordinates' scale; none lies below the lower face (fl(x - lower) keeps its sign)
    lower = np.asarray(grid.lower, dtype=float)
    pad = 8.0 * UNIT_ROUNDOFF * np.maximum(np.abs(lower), np.abs(np.asarray(grid.upper, dtype=float)))
    cell_lo = np.maximum(cell_lo - 2.0 * pad, lower)
    cell_hi = cell_hi + 2.0 * pad
    lower, upper = np.empty((N, M, n)), np.empty((N, M, n))
    for start in range(0, M, chunk):
        us = inputs.points[start:start + chunk]
        lo, hi = system.enclose(np.broadcast_to(cell_lo[:, None, :], (N, us.shape[0], n)),
                                np.broadcast_to(cell_hi[:, None, :], (N, us.shape[0], n)),
                                np.broadcast_to(us[None, :, :], (N, us.shape[0], us.shape[1])))
        lower[:, start:start + chunk], upper[:, start:start + chunk] = lo, hi
        if bar is not None:
            bar.update(1)
    return lower, upper


def _rounding(grid: Grid, sigma: np.ndarray) -> float:
    """A bound on the rounding of one computed lattice value (docs/theory/nonlinear.md section 3).

    Per axis: the masses (``ndtr`` and a difference, 16 u each, summed over the cells), the
    products of the tensor contraction (``2 (n_i + 2) u``), and the slivers between a cell as
    the grid locates points and its exact edges (4 ulps of the largest coordinate per edge, at
    the peak density ``1 / (sigma sqrt(2 pi))``); and the interpolation's arithmetic, 16 u per axis.
    """
    u = UNIT_ROUNDOFF
    total = 0.0
    for i, n_i in enumerate(grid.cells):
        scale = float(max(abs(grid.lower[i]), abs(grid.upper[i]), 1.0))
        sliver = (n_i + 1) * 8.0 * u * scale / (sigma[i] * math.sqrt(2.0 * math.pi))
        total += 16.0 * u * n_i + 2.0 * (n_i + 2) * u + sliver + 8.0 * u  # 8 u: sigma's sqrt and division
    interpolation = 16.0 * u * len(grid.cells)  # v0 + t (v1 - v0) per axis, nested
    return 2.0 * total + 8.0 * u + interpolation

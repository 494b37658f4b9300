"""Interval MDP export: cell-to-cell transition intervals valid for every state of a cell.

Exact kernel with diagonal A and diagonal noise: the successor mean ranges over a box as x
ranges over a cell, a box mass factorises over the axes, and the per-axis interval mass over
a mean interval is smallest at an end and largest at the mean nearest the interval's midpoint.
Derivation, rounding and what the intervals bound: ``docs/theory/export.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import sparse

from .._numerics import UNIT_ROUNDOFF
from .._options import FLAVOURS, Flavour
from .._validation import check_cells, check_index
from ..abstraction import GridAbstraction, normal_interval_mass, standard_normal_mass_upper
from ..abstraction.kernels import KroneckerKernel, row_kron_index
from ..errors import InvalidValueError
from ._export import count_transitions
from ._export_format import BLOCK, DECIMAL_WIDTH, LineBuilder, decimal_field, decimal_width
from ._files import (
    AtomicFiles,
    WritePlan,
    cell_progress,
    check_size,
    chunk_bytes,
    chunks,
    label_bytes,
    plan_chunk,
    state_bytes,
    write_lab,
    write_sta,
)
from ._limits import ExportLimits, check_limits, check_threshold
from ._product import Product
from ._rounding import one_minus_down, one_minus_up, sum_down, sum_up
from ._rows import ChunkRows, assemble_rows, product_lines

__all__ = ["IMDP_FLAVOURS", "ImdpExport", "TransitionIntervals", "transition_intervals", "export_imdp"]

#: ``"storm"``: Storm's DRN with ``@value_type: double-interval``; ``"prism"``: IntervalMDP.jl's
#: PRISM explicit files with ``[lo,hi]`` transitions.
IMDP_FLAVOURS = FLAVOURS  # the option's values (stochsynth._options)

_TINY = 2.0**-1022


@dataclass(frozen=True)
class TransitionIntervals:
    """Bounds of ``P(x+ in cell' | x, u)`` valid for every ``x`` of each source cell.

    Attributes
    ----------
    lower, upper : csr_matrix (R, N)
        Same sparsity: the listed successors (upper bound ``> threshold``).
    sink_lower, sink_upper : ndarray (R,)
        Bounds of the mass of the sink: leaving the grid plus every successor not listed.
    """

    lower: sparse.csr_matrix
    upper: sparse.csr_matrix
    sink_lower: np.ndarray
    sink_upper: np.ndarray


@dataclass(frozen=True)
class ImdpExport:
    """What :func:`export_imdp` wrote.

    Attributes
    ----------
    files : tuple of Path
        ``model.drn`` (Storm), or ``model.tra``, ``model.lab``, ``model.sta``, ``model.pctl``.
    flavour : str
    n_states, n_choices, n_transitions : int
        Counts of the product interval MDP (sink included).
    sink, n_dfa_states : int
    n_bytes, estimated_bytes : int
        Bytes written, and the upper bound estimated before writing.
    """

    files: tuple
    flavour: str
    n_states: int
    n_choices: int
    n_transitions: int
    sink: int
    n_dfa_states: int
    n_bytes: int
    estimated_bytes: int


# --------------------------------------------------------------------------------------------
# one axis
# --------------------------------------------------------------------------------------------
def _standardised(e: np.ndarray, m: np.ndarray, sigma: float, outward: float) -> np.ndarray:
    """``(e - m) / sigma`` moved by its rounding bound (``outward`` = +1 up, -1 down)."""
    z = (e - m) / sigma
    return z + outward * (4.0 * UNIT_ROUNDOFF * np.abs(z) + _TINY)


def axis_bounds(edges: np.ndarray, m_lo: np.ndarray, m_hi: np.ndarray, sigma: float):
    """Lower and upper bounds of ``P(edges[j] <= m + w < edges[j+1])`` over ``m in [m_lo, m_hi]``.

    Parameters
    ----------
    edges : ndarray (n + 1,)
        Target intervals.
    m_lo, m_hi : ndarray (k,)
        Mean intervals (already widened by their rounding).
    sigma : float
        Noise standard deviation of the axis (``0``: a point mass at the mean).

    Returns
    -------
    lo, hi : ndarray (k, n)
    """
    e0, e1 = edges[None, :-1], edges[None, 1:]
    a, b = m_lo[:, None], m_hi[:, None]
    if sigma == 0.0:
        lo = ((a >= e0) & (b < e1)).astype(float)
        hi = ((b >= e0) & (a <= e1)).astype(float)
        return lo, hi

    def lower_at(m):
        return normal_interval_mass(_standardised(e0, m, sigma, +1.0), _standardised(e1, m, sigma, -1.0), 1.0)

    lo = np.minimum(lower_at(a), lower_at(b))  # unimodal in m: the minimum is at an end
    star = np.clip(0.5 * (e0 + e1), a, b)  # the maximum: the mean nearest the midpoint
    hi = standard_normal_mass_upper(_standardised(e0, star, sigma, -1.0), _standardised(e1, star, sigma, +1.0))
    return lo, hi


class _AxisTables:
    """Per-axis bound tables of a Kronecker abstraction, one per distinct shift ``(B u + c)_i``."""

    def __init__(self, abstraction: GridAbstraction):
        kernel = abstraction.kernel_impl
        if not isinstance(kernel, KroneckerKernel) or abstraction.dynamics is not None:
            reason = (f"kernel={abstraction.kernel!r}" if abstraction.kernel != "exact"
                      else "a non-diagonal A or noise covariance")
            raise InvalidValueError(
                "export_imdp needs kernel='exact' with a diagonal A, a diagonal noise covariance and "
                f"the linear dynamics (the per-axis interval bounds need them); got {reason}"
            )
        self.grid = abstraction.grid
        self.kernel = kernel
        self.sigma = np.asarray(kernel.sigma, dtype=float)
        self.a = np.diag(np.asarray(kernel.means.A, dtype=float)).copy()
        self._cache: dict = {}

    @staticmethod
    def nbytes(abstraction: GridAbstraction) -> int:
        """Bytes of all tables."""
        k = abstraction.kernel_impl
        shifts = k.shifts  # pyright: ignore[reportAttributeAccessIssue]  (only the Kronecker kernel is accepted)
        return int(sum(len(s) * (2 * n * n + 6 * n) * 8 for s, n in zip(shifts, abstraction.grid.cells)))

    def row_entries(self, threshold: float) -> int:
        """Most listed successors of one row: the product over axes of the most per-axis
        upper bounds above ``threshold`` in one row."""
        total = 1
        for i in range(self.grid.dim):
            total *= max(int((self.get(i, key)[1] > threshold).sum(axis=1).max())
                         for key in range(len(self.kernel.shifts[i])))
        return int(min(total, self.grid.n_cells))

    def get(self, axis: int, key: int):
        """``(lo (n, n), hi (n, n), grid_lo (n,), grid_hi (n,), hi_row_sum (n,))`` of one axis.

        Parameters
        ----------
        axis, key : int
            The axis and the index of the distinct shift.
        """
        if (axis, key) in self._cache:
            return self._cache[(axis, key)]
        g = self.grid
        n = g.cells[axis]
        edges = g.lower[axis] + np.arange(n + 1) * g.h[axis]
        a, shift, sigma = float(self.a[axis]), float(self.kernel.shifts[axis][key]), float(self.sigma[axis])
        m1, m2 = a * edges[:-1] + shift, a * edges[1:] + shift
        slack = 4.0 * UNIT_ROUNDOFF * (np.abs(a) * np.maximum(np.abs(edges[:-1]), np.abs(edges[1:])) + abs(shift)) + _TINY
        m_lo, m_hi = np.minimum(m1, m2) - slack, np.maximum(m1, m2) + slack
        lo, hi = axis_bounds(edges, m_lo, m_hi, sigma)
        box = np.array([edges[0], edges[-1]])
        glo, ghi = axis_bounds(box, m_lo, m_hi, sigma)
        row_hi = sum_up(hi.sum(axis=1), np.full(n, n))
        out = (lo, hi, glo[:, 0], ghi[:, 0], row_hi)
        self._cache[(axis, key)] = out
        return out


def _row_kron(parts_a, parts_b):
    """Row-wise Kronecker product of two CSR-like ``(indptr, indices, lo, hi)`` with equal rows."""
    ia_ptr, ia_idx, a_lo, a_hi, a_cols = parts_a
    ib_ptr, ib_idx, b_lo, b_hi, b_cols = parts_b
    indptr, ia, ib = row_kron_index(ia_ptr, ib_ptr)
    cols = ia_idx[ia] * b_cols + ib_idx[ib]
    return indptr, cols, a_lo[ia] * b_lo[ib], a_hi[ia] * b_hi[ib], a_cols * b_cols


def _intervals(tables: _AxisTables, u: int, cells: np.ndarray, threshold: float) -> TransitionIntervals:
    g, kernel = tables.grid, tables.kernel
    d, R = g.dim, cells.size
    multi = np.unravel_index(cells, g.cells)
    acc = None
    grid_lo = np.ones(R)
    grid_hi = np.ones(R)
    all_hi = np.ones(R)
    for i in range(d):
        lo, hi, glo, ghi, row_hi = tables.get(i, int(kernel.keys[i][u]))
        x = multi[i]
        H = hi[x]
        keep = H > threshold  # a product of factors <= 1 is at most each factor
        counts = keep.sum(axis=1)
        indptr = np.zeros(R + 1, dtype=np.int64)
        np.cumsum(counts, out=indptr[1:])
        rows, cols = np.nonzero(keep)
        part = (indptr, cols.astype(np.int64), lo[x][rows, cols], H[rows, cols], g.cells[i])
        acc = part if acc is None else _row_kron(acc, part)
        grid_lo *= glo[x]
        grid_hi *= ghi[x]
        all_hi *= row_hi[x]
    assert acc is not None  # the grid has at least one axis
    indptr, cols, plo, phi, _ = acc
    rel = 2.0 * d * UNIT_ROUNDOFF
    lo_b = np.maximum(plo * (1.0 - rel), 0.0)
    hi_b = np.minimum(phi * (1.0 + rel) + d * _TINY, 1.0)
    listed = hi_b > threshold
    row_of = np.repeat(np.arange(R), np.diff(indptr))
    n_listed = np.bincount(row_of[listed], minlength=R)
    new_ptr = np.zeros(R + 1, dtype=np.int64)
    np.cumsum(n_listed, out=new_ptr[1:])
    shape = (R, g.n_cells)
    lower = sparse.csr_matrix((lo_b[listed], cols[listed], new_ptr), shape=shape)
    upper = sparse.csr_matrix((hi_b[listed], cols[listed], new_ptr), shape=shape)
    # the sink: leaving the grid, plus every successor not listed
    out_lo = np.maximum(one_minus_down(np.minimum(grid_hi * (1.0 + rel), 1.0)), 0.0)
    out_hi = np.minimum(one_minus_up(np.maximum(grid_lo * (1.0 - rel), 0.0)), 1.0)
    hi_down = np.bincount(row_of[listed], weights=np.maximum(phi[listed] * (1.0 - rel), 0.0), minlength=R)
    dropped = np.maximum(np.nextafter(all_hi * (1.0 + rel) - sum_down(hi_down, n_listed), np.inf), 0.0)
    via_dropped = np.nextafter(out_hi + dropped, np.inf)
    lo_sum = np.bincount(row_of[listed], weights=lo_b[listed], minlength=R)
    via_lower = one_minus_up(np.minimum(sum_down(lo_sum, n_listed), 1.0))
    sink_hi = np.minimum(np.minimum(via_dropped, via_lower), 1.0)
    return TransitionIntervals(lower, upper, out_lo, sink_hi)


def transition_intervals(abstraction: GridAbstraction, input: int, *, cells=None,
                         threshold: float = 0.0) -> TransitionIntervals:
    """Intervals ``[lo, hi]`` of ``P(x+ in cell' | x, u)`` valid for every ``x`` of each cell.

    Parameters
    ----------
    abstraction : GridAbstraction
        ``kernel="exact"`` with a diagonal A and a diagonal noise covariance.
    input : int
        Input index.
    cells : array_like of int, optional
        Source cells (default: all).
    threshold : float
        Successors whose upper bound is ``<= threshold`` are merged into the sink.

    Returns
    -------
    TransitionIntervals
    """
    tables = _AxisTables(abstraction)
    input = check_index("input", input, abstraction.n_inputs)
    threshold = check_threshold(threshold)
    c = np.arange(abstraction.n_cells, dtype=np.int64) if cells is None else check_cells(cells, abstraction.n_cells)
    return _intervals(tables, input, c, threshold)


def _interval_rows(tables: _AxisTables, abstraction: GridAbstraction, cells: np.ndarray,
                   threshold: float) -> ChunkRows:
    parts = []
    for u in range(abstraction.n_inputs):
        iv = _intervals(tables, u, cells, threshold)
        parts.append((iv.lower.data, iv.upper.data, iv.lower.indptr, iv.lower.indices, iv.sink_lower, iv.sink_upper))
    return assemble_rows(cells, abstraction.n_cells, parts)


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------
def _write_interval_chunk(fh, product: Product, rows: ChunkRows, flavour: str) -> int:
    """Write the interval lines of a chunk, a block of lines at a time; returns the count."""
    entry, src, choice, dst, first_state, first_choice = product_lines(product, rows)
    lbuf, lmask = decimal_field(rows.values)
    hbuf, hmask = decimal_field(rows.upper, up=True)
    sink, M = product.sink, product.n_inputs
    wide_s, wide_c = LineBuilder.int_width(sink), LineBuilder.int_width(M - 1)
    if flavour == "storm":
        init = np.isin(src, product.init_states) & first_state
        acc = np.isin(src, product.accept_states) & first_state
        width = 6 + wide_s + 5 + 7 + 1 + 8 + wide_c + 1 + 2 + wide_s + 4 + 2 * DECIMAL_WIDTH + 2 + 2
    else:
        width = 2 * wide_s + wide_c + 4 + 2 * DECIMAL_WIDTH + 1 + 2
    lb = LineBuilder(min(BLOCK, entry.size), width)
    for start in range(0, entry.size, BLOCK):
        b = slice(start, start + BLOCK)
        e = entry[b]
        lb.reset(e.size)
        if flavour == "storm":
            first, head = first_state[b], first_choice[b]
            lb.const(b"state ", where=first)
            lb.integer(src[b], sink, where=first)
            lb.const(b" init", where=init[b])
            lb.const(b" accept", where=acc[b])
            lb.const(b"\n", where=first)
            lb.const(b"\taction ", where=head)
            lb.integer(choice[b], M - 1, where=head)
            lb.const(b"\n", where=head)
            lb.const(b"\t\t")
            lb.integer(dst[b], sink)
            lb.const(b" : [")
            lb.field(lbuf[e], lmask[e])
            lb.const(b", ")
        else:
            lb.integer(src[b], sink)
            lb.const(b" ")
            lb.integer(choice[b], M - 1)
            lb.const(b" ")
            lb.integer(dst[b], sink)
            lb.const(b" [")
            lb.field(lbuf[e], lmask[e])
            lb.const(b",")
        lb.field(hbuf[e], hmask[e])
        lb.const(b"]\n")
        fh.write(lb.tobytes())
    return int(entry.size)


def _interval_entries(tables: _AxisTables, u: int, cells: np.ndarray, threshold: float) -> int:
    iv = _intervals(tables, u, cells, threshold)
    return int(iv.lower.nnz + np.count_nonzero(iv.sink_upper > 0.0))


def export_imdp(
    abstraction: GridAbstraction,
    dfa,
    regions,
    directory,
    *,
    flavour: Flavour = "storm",
    initial=None,
    limits: ExportLimits | None = None,
    progress: bool | None = None,
) -> ImdpExport:
    """Write the product interval MDP of ``abstraction`` and ``dfa`` (see ``docs/theory/export.md``).

    States, choices, labels and the DFA product are those of :func:`export_prism`; each
    transition carries an interval ``[lo, hi]`` (lo rounded down, hi rounded up) that holds for
    every state of the source cell; the sink's interval also covers every successor whose upper
    bound is ``<= limits.threshold`` (not listed).

    Parameters
    ----------
    abstraction : GridAbstraction
        ``kernel="exact"`` with a diagonal A, a diagonal noise covariance and linear dynamics.
    dfa : DFA
    regions : RegionSet
    directory : str or Path
        Created if missing.
    flavour : {"storm", "prism"}
        ``"storm"``: ``model.drn`` (``@value_type: double-interval``;
        ``stormpy.build_model_from_drn[stormpy.Interval]``).  ``"prism"``: IntervalMDP.jl's
        ``read_prism_file`` set ``model.tra`` (``s c s' [lo,hi]``), ``model.lab`` (labels
        ``init`` and ``reach``), ``model.sta``, ``model.pctl``.
    initial : array_like of int, optional
        Flat indices of the initial cells (default: all cells).
    limits : ExportLimits, optional
        The threshold: successors with upper bound at or below it are merged into the sink; the
        largest size of the files and the cells per chunk (default: ``ExportLimits()``).
    progress : bool, optional
        A progress bar on stderr over the cells, counted once and written once; default: when
        stderr is a terminal.

    Returns
    -------
    ImdpExport

    Raises
    ------
    InvalidValueError
        For another kernel, A or noise structure, or custom dynamics.
    ExportSizeError, MemoryBudgetError
        As :func:`export_prism`, before anything is written.
    """
    if flavour not in IMDP_FLAVOURS:
        raise InvalidValueError(f"flavour must be one of {IMDP_FLAVOURS}, got {flavour!r}")
    if not isinstance(abstraction, GridAbstraction):
        raise InvalidValueError(f"abstraction must be a GridAbstraction, got {type(abstraction).__name__}")
    tables = _AxisTables(abstraction)
    limits = check_limits(limits)
    product = Product.build(abstraction, dfa, regions, initial)
    nq, M = product.n_dfa_states, product.n_inputs
    row_entries = tables.row_entries(limits.threshold)
    persistent = _AxisTables.nbytes(abstraction) + product.successor.nbytes
    what = f"export_imdp on {abstraction.n_cells} cells x {M} inputs x {nq} DFA states"
    chunk = plan_chunk(abstraction.n_cells,
                       lambda k: chunk_bytes(k, M, nq, row_entries, entry_bytes=2 * 260, line_bytes=2 * 340),
                       what=what, chunk_cells=limits.chunk_cells, persistent=persistent)

    with cell_progress(abstraction.n_cells, progress) as bar:
        plan = WritePlan(Path(directory), flavour, limits.threshold, limits.max_bytes, chunk, what, bar)
        return _write_interval_mdp(tables, abstraction, product, plan)


def _write_interval_mdp(tables: _AxisTables, abstraction: GridAbstraction, product: Product,
                        plan: WritePlan) -> ImdpExport:
    """Count, check the size, then write: the body of :func:`export_imdp`."""
    nq, M, sink = product.n_dfa_states, product.n_inputs, product.sink
    flavour, threshold, chunk, bar = plan.flavour, plan.threshold, plan.chunk, plan.bar
    n_transitions = count_transitions(lambda u, cells: _interval_entries(tables, u, cells, threshold),
                                      abstraction.n_cells, M, nq, chunk, bar)
    digits = LineBuilder.int_width
    prob = decimal_width(threshold)
    line = digits(sink) + 2 * prob + 12 + (0 if flavour == "storm" else digits(sink) + digits(M) + 2)
    headers = (product.n_states * (digits(sink) + 20) + product.n_choices * (digits(M) + 9)
               if flavour == "storm" else 0)
    estimate = 512 + n_transitions * line + headers
    if flavour == "prism":
        estimate += label_bytes(product) + state_bytes(abstraction.grid, nq)
    out = plan.out_dir
    check_size(estimate, out, plan.limit, what=plan.what)

    names = ("model.drn",) if flavour == "storm" else ("model.tra", "model.lab", "model.sta", "model.pctl")
    with AtomicFiles(out, names) as files:
        if flavour == "storm":
            fh = files["model.drn"]
            fh.write(("// stochsynth: product interval MDP (grid abstraction x DFA)\n@type: MDP\n"
                      "@value_type: double-interval\n@parameters\n\n@reward_models\n\n"
                      f"@nr_states\n{product.n_states}\n@nr_choices\n{product.n_choices}\n@model\n").encode())
        else:
            fh = files["model.tra"]
            fh.write(f"{product.n_states} {product.n_choices} {n_transitions}\n".encode())
        written = 0
        for cells in chunks(abstraction.n_cells, chunk):
            written += _write_interval_chunk(fh, product, _interval_rows(tables, abstraction, cells, threshold),
                                             flavour)
            if bar is not None:
                bar.update(int(cells.size))
        if flavour == "storm":
            fh.write(f"state {sink}\n\taction 0\n\t\t{sink} : [1, 1]\n".encode())
        else:
            fh.write(f"{sink} 0 {sink} [1,1]\n".encode())
        written += 1
        if written != n_transitions:
            raise RuntimeError(f"export_imdp: counted {n_transitions} transitions but wrote {written}")
        if flavour == "prism":
            write_lab(files["model.lab"], product, "prism", names=("init", "reach"))
            write_sta(files["model.sta"], abstraction.grid, nq)
            files["model.pctl"].write(b'Pmaxmin=? [ F "reach" ]\n')
    return ImdpExport(tuple(files.final[n] for n in names), flavour, product.n_states, product.n_choices,
                      n_transitions, sink, nq, files.written(), int(estimate))

"""Streaming explicit export of the product of a grid abstraction with a DFA (PRISM and Storm).

The rows of the kernel are read a chunk of cells at a time (``transition_matrix(u, cells=...)``)
and written as they come; memory stays bounded by the chunk, the size of the files is
estimated before anything is written.  Format and rounding: ``docs/theory/export.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._options import FLAVOURS, Flavour
from ..abstraction import GridAbstraction
from ..errors import InvalidValueError
from ._export_format import BLOCK, DECIMAL_WIDTH, LineBuilder, decimal_field, decimal_width
from ._files import (
    CHUNK_BYTES,
    AtomicFiles,
    WritePlan,
    cell_progress,
    check_size,
    chunk_bytes,
    chunks,
    label_bytes,
    plan_chunk,
    row_entry_bound,
    state_bytes,
    write_lab,
    write_sta,
)
from ._limits import ExportLimits, check_limits
from ._product import Product
from ._rows import ChunkRows, point_input_rows, point_rows, product_lines

__all__ = [
    "FLAVOURS",
    "CHUNK_BYTES",
    "PrismExport",
    "export_prism",
]

@dataclass(frozen=True)
class PrismExport:
    """What :func:`export_prism` wrote.

    Attributes
    ----------
    tra, lab, sta : Path
        The files.
    n_states, n_choices, n_transitions : int
        Counts of the product MDP (sink included).
    sink : int
        Index of the sink state (``N * n_q``).
    n_dfa_states : int
        ``n_q``; state ``s < sink`` is ``(s // n_q, s % n_q)``.
    n_bytes : int
        Bytes written (all files).
    estimated_bytes : int
        The size estimated (an upper bound) before writing.
    """

    tra: Path
    lab: Path
    sta: Path
    n_states: int
    n_choices: int
    n_transitions: int
    sink: int
    n_dfa_states: int
    n_bytes: int = 0
    estimated_bytes: int = 0


# --------------------------------------------------------------------------------------------
# the point MDP
# --------------------------------------------------------------------------------------------
def _write_tra_chunk(fh, product: Product, rows: ChunkRows) -> int:
    """Write the ``s c s' p`` lines of a chunk, a block of lines at a time; returns the count."""
    entry, src, choice, dst, _, _ = product_lines(product, rows)
    pbuf, pmask = decimal_field(rows.values)
    sink, M = product.sink, product.n_inputs
    width = 2 * LineBuilder.int_width(sink) + LineBuilder.int_width(M - 1) + 3 + DECIMAL_WIDTH + 1
    lb = LineBuilder(min(BLOCK, entry.size), width)
    for s in range(0, entry.size, BLOCK):
        b = slice(s, s + BLOCK)
        e = entry[b]
        lb.reset(e.size)
        lb.integer(src[b], sink)
        lb.const(b" ")
        lb.integer(choice[b], M - 1)
        lb.const(b" ")
        lb.integer(dst[b], sink)
        lb.const(b" ")
        lb.field(pbuf[e], pmask[e])
        lb.const(b"\n")
        fh.write(lb.tobytes())
    return int(entry.size)


def count_transitions(row_entries: Callable[[int, np.ndarray], int], n_cells: int, n_inputs: int, nq: int,
                      chunk: int, bar=None) -> int:
    """Transitions of the product, sink included, counted chunk by chunk (nothing formatted).

    Backs the size check made before anything is written.

    Parameters
    ----------
    row_entries : callable ``(u, cells) -> int``
        Entries (sink entry included) of the rows of input ``u`` from ``cells``.
    n_cells, n_inputs, nq : int
        Grid cells, inputs and DFA states.
    chunk : int
        Cells per chunk.
    bar : progress bar, optional
        Advanced by the cells of every chunk counted.
    """
    total = 0
    for cells in chunks(n_cells, chunk):
        for u in range(n_inputs):
            total += row_entries(u, cells)
        if bar is not None:
            bar.update(int(cells.size))
    return total * nq + 1  # every DFA state of a row, and the sink's self-loop


def _point_entries(abstraction: GridAbstraction, u: int, cells: np.ndarray, threshold: float) -> int:
    P, rest = point_input_rows(abstraction, u, cells, threshold)
    return int(P.nnz + np.count_nonzero(rest > 0.0))


def export_prism(
    abstraction: GridAbstraction,
    dfa,
    regions,
    directory,
    *,
    flavour: Flavour = "prism",
    initial=None,
    limits: ExportLimits | None = None,
    progress: bool | None = None,
) -> PrismExport:
    """Write the product of ``abstraction`` and ``dfa`` as explicit files (see the module notes).

    The files are streamed a chunk of cells at a time; their size is estimated (an upper
    bound) and checked against ``limits.max_size`` and the free disk space, and the memory of a
    chunk against the available memory, before anything is written.  Files are written under
    temporary names and renamed when complete.

    Parameters
    ----------
    abstraction : GridAbstraction
    dfa : DFA
        Uses ``states``, ``initial_index``, ``table``, ``accepting_mask`` and ``atoms``.
    regions : RegionSet
        Labels the cell centres' outputs; must define every atom of ``dfa``.
    directory : str or Path
        Created if missing; receives ``model.tra``, ``model.lab`` and ``model.sta``.
    flavour : {"prism", "storm"}
    initial : array_like of int, optional
        Flat indices of the initial cells (default: all cells).
    limits : ExportLimits, optional
        The threshold at or below which transitions are not written (their mass goes to the
        sink), the largest size of the files and the cells per chunk (default: ``ExportLimits()``).
    progress : bool, optional
        A progress bar on stderr over the cells, counted once and written once; default: when
        stderr is a terminal.

    Returns
    -------
    PrismExport

    Raises
    ------
    ExportSizeError
        The estimated size exceeds ``limits.max_size`` or the free disk space (nothing is written).
    MemoryBudgetError
        One chunk would not fit the available memory (the message gives the bytes needed).
    """
    if flavour not in FLAVOURS:
        raise InvalidValueError(f"flavour must be one of {FLAVOURS}, got {flavour!r}")
    limits = check_limits(limits)
    product = Product.build(abstraction, dfa, regions, initial)
    nq, M = product.n_dfa_states, product.n_inputs
    row_entries = row_entry_bound(abstraction)
    persistent = product.successor.nbytes + 2 * abstraction.n_cells * 8 * nq
    what = f"export_prism on {abstraction.n_cells} cells x {M} inputs x {nq} DFA states"
    chunk = plan_chunk(abstraction.n_cells, lambda k: chunk_bytes(k, M, nq, row_entries), what=what,
                       chunk_cells=limits.chunk_cells, persistent=persistent)

    with cell_progress(abstraction.n_cells, progress) as bar:
        plan = WritePlan(Path(directory), flavour, limits.threshold, limits.max_bytes, chunk, what, bar)
        return _write_point_mdp(abstraction, product, plan)


def _write_point_mdp(abstraction, product: Product, plan: WritePlan) -> PrismExport:
    """Count, check the size, then write: the body of :func:`export_prism`."""
    nq, M, sink = product.n_dfa_states, product.n_inputs, product.sink
    flavour, threshold, chunk, bar = plan.flavour, plan.threshold, plan.chunk, plan.bar
    n_transitions = count_transitions(lambda u, cells: _point_entries(abstraction, u, cells, threshold),
                                      abstraction.n_cells, M, nq, chunk, bar)
    line = 2 * LineBuilder.int_width(sink) + LineBuilder.int_width(M - 1) + 4 + decimal_width(threshold)
    estimate = 64 + n_transitions * line + label_bytes(product) + state_bytes(abstraction.grid, nq)
    out = plan.out_dir
    check_size(estimate, out, plan.limit, what=plan.what)

    names = ("model.tra", "model.lab", "model.sta")
    with AtomicFiles(out, names) as files:
        fh = files["model.tra"]
        header = f"{product.n_states} {product.n_choices} {n_transitions}" if flavour == "prism" else "mdp"
        fh.write((header + "\n").encode())
        written = 0
        for cells in chunks(abstraction.n_cells, chunk):
            written += _write_tra_chunk(fh, product, point_rows(abstraction, cells, threshold))
            if bar is not None:
                bar.update(int(cells.size))
        fh.write(f"{sink} 0 {sink} 1\n".encode())
        written += 1
        if written != n_transitions:  # the two passes read the same deterministic rows
            raise RuntimeError(f"export_prism: counted {n_transitions} transitions but wrote {written}")
        write_lab(files["model.lab"], product, flavour)
        write_sta(files["model.sta"], abstraction.grid, nq)
    tra, lab, sta = (files.final[n] for n in names)
    return PrismExport(tra, lab, sta, product.n_states, product.n_choices, n_transitions, sink, nq,
                       n_bytes=files.written(), estimated_bytes=int(estimate))

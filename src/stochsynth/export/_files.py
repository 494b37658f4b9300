"""Chunk plans, size and memory checks before writing, atomic files, the label and state files."""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._memory import MB, available_memory_bytes, check_memory
from .._progress import progress_bar, wants_progress
from ..abstraction import GridAbstraction
from ..errors import ExportSizeError
from ._export_format import DECIMAL_WIDTH, LineBuilder
from ._product import Product

__all__ = ["CHUNK_BYTES", "AtomicFiles", "WritePlan", "check_size", "chunk_bytes", "chunks", "label_bytes", "plan_chunk",
           "row_entry_bound", "state_bytes", "write_lab", "write_sta"]

#: Target working memory of one chunk of rows (the chunk shrinks to a quarter of the free memory).
CHUNK_BYTES = 192 * MB

# bytes of working memory per row entry / per written line (upper-bound style, see export.md)
_KERNEL_ENTRY_BYTES = 96
_ENTRY_BYTES = 2 * DECIMAL_WIDTH + 200
_LINE_BYTES = 2 * (2 * DECIMAL_WIDTH + 32) + 160
_STATE_CHUNK = 1 << 20


# --------------------------------------------------------------------------------------------
# chunk plan, size and memory checks
# --------------------------------------------------------------------------------------------
def row_entry_bound(abstraction: GridAbstraction) -> int:
    """Most successors of one kernel row: ``prod_i min(n_i, 2 L_i + 1)`` (at most ``N``).

    Parameters
    ----------
    abstraction : GridAbstraction
    """
    per_axis = [min(int(n), 2 * int(L) + 1) for n, L in zip(abstraction.grid.cells, abstraction.halfwidth)]
    return int(min(abstraction.n_cells, math.prod(per_axis)))


def chunk_bytes(n_cells: int, n_inputs: int, n_dfa_states: int, row_entries: int, *,
                kernel_entry_bytes: int = _KERNEL_ENTRY_BYTES, entry_bytes: int = _ENTRY_BYTES,
                line_bytes: int = _LINE_BYTES) -> int:
    """Working memory of one chunk of ``n_cells`` cells (upper-bound style).

    Parameters
    ----------
    n_cells, n_inputs, n_dfa_states, row_entries : int
        Cells of the chunk, M, n_q, successors per row (bound).
    kernel_entry_bytes, entry_bytes, line_bytes : int
        Bytes per candidate kernel entry (of one input), per stored row entry (of all inputs)
        and per written line.
    """
    entries = n_cells * n_inputs * (row_entries + 1)
    return int(n_cells * (row_entries + 1) * kernel_entry_bytes + entries * entry_bytes
               + entries * n_dfa_states * line_bytes)


def plan_chunk(n_cells_total: int, per_cell: Callable[[int], int], *, what: str,
               chunk_cells: int | None = None, persistent: int = 0) -> int:
    """Cells per chunk: as many as fit :data:`CHUNK_BYTES` (and a quarter of the free memory).

    Raises :class:`MemoryBudgetError` (with the bytes needed) when even one cell does not fit.

    Parameters
    ----------
    n_cells_total : int
    per_cell : callable
        ``per_cell(k)``: bytes of a chunk of ``k`` cells.
    what : str
        For the message.
    chunk_cells : int, optional
        Forced chunk size (still checked against the memory).
    persistent : int
        Bytes alive for the whole export besides the chunk.
    """
    avail = available_memory_bytes()
    if chunk_cells is None:
        budget = max(1, min(CHUNK_BYTES, avail // 4))
        one = max(1, per_cell(1))
        k = int(max(1, min(n_cells_total, budget // one)))
    else:
        k = int(min(chunk_cells, n_cells_total))
    check_memory(persistent + per_cell(k), what=f"{what} ({k} cells per chunk)", available=avail)
    return k


def _existing_parent(path: Path) -> Path:
    p = path.resolve()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_size(estimate: int, directory: Path, max_size: int | None, *, what: str) -> None:
    """Refuse an export above ``max_size`` or above the free disk space, before writing.

    Parameters
    ----------
    estimate : int
        Bytes of all files (an upper bound).
    directory : Path
        Where the files go (need not exist yet).
    max_size : int or None
    what : str
        For the message.
    """
    if max_size is not None and estimate > max_size:
        raise ExportSizeError(
            f"{what} would write an estimated {estimate / MB:,.1f} MB ({estimate} bytes), above "
            f"max_size = {max_size / MB:,.1f} MB ({max_size} bytes); nothing was written "
            "(raise max_size, coarsen the grid or raise the threshold)"
        )
    free = shutil.disk_usage(_existing_parent(directory)).free
    if estimate > free:
        raise ExportSizeError(
            f"{what} would write an estimated {estimate / MB:,.1f} MB but only {free / MB:,.1f} MB "
            f"are free on the disk of {directory}; nothing was written"
        )


def chunks(n: int, size: int) -> Iterator[np.ndarray]:
    """Consecutive index ranges ``[s, s + size)`` covering ``0..n-1``.

    Parameters
    ----------
    n, size : int
    """
    for s in range(0, n, size):
        yield np.arange(s, min(n, s + size), dtype=np.int64)


@dataclass(frozen=True)
class WritePlan:
    """How an export writes its files, settled (checked, chunk planned) before anything is written.

    Attributes
    ----------
    out_dir : Path
        Directory of the files (created if missing).
    flavour : str
        ``"prism"`` or ``"storm"``.
    threshold : float
        Probabilities (upper bounds) ``<= threshold`` are not written (their mass goes to the sink).
    limit : int or None
        Largest total size of the files in bytes (``None``: no limit).
    chunk : int
        Cells per chunk.
    what : str
        The export, for the messages.
    bar : progress bar or None
        Advanced by the cells of every chunk counted and written.
    """

    out_dir: Path
    flavour: str
    threshold: float
    limit: int | None
    chunk: int
    what: str
    bar: Any


@contextmanager
def cell_progress(n_cells: int, progress: bool | None) -> Iterator:
    """The bar of an export over its cells, counted once and written once (total ``2 n_cells``,
    known before the work), closed however the export ends; ``None`` when not shown.

    Parameters
    ----------
    n_cells : int
    progress : bool or None
        As :func:`stochsynth._progress.wants_progress` reads it.
    """
    bar = progress_bar(2 * n_cells, enabled=wants_progress(progress), desc="export", unit="cell")
    try:
        yield bar
    finally:
        if bar is not None:
            bar.close()


class AtomicFiles:
    """Files written under temporary names and renamed at the end (removed on failure).

    Parameters
    ----------
    directory : Path
    names : sequence of str
    """

    def __init__(self, directory: Path, names):
        self.directory = Path(directory)
        self.final = {n: self.directory / n for n in names}
        self.temp = {n: self.directory / f".{n}.partial" for n in names}
        self.handles = {}

    def __enter__(self) -> AtomicFiles:
        os.makedirs(self.directory, exist_ok=True)
        try:
            for n, p in self.temp.items():
                self.handles[n] = open(p, "wb")
        except BaseException:
            self._cleanup()
            raise
        return self

    def __getitem__(self, name: str):
        return self.handles[name]

    def _cleanup(self) -> None:
        for fh in self.handles.values():
            fh.close()
        for p in self.temp.values():
            try:
                p.unlink()
            except FileNotFoundError:
                pass

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self._cleanup()
            return
        for fh in self.handles.values():
            fh.close()
        for n in self.final:
            os.replace(self.temp[n], self.final[n])

    def written(self) -> int:
        """Bytes of the final files."""
        return sum(p.stat().st_size for p in self.final.values())


# --------------------------------------------------------------------------------------------
# label and state files
# --------------------------------------------------------------------------------------------
def label_lines(product: Product, flavour: str, names=("init", "accept")) -> Iterator[bytes]:
    """The labelled states' lines of the label file (no header), chunk after chunk.

    Parameters
    ----------
    product : Product
    flavour : {"prism", "storm"}
        ``s: 0 1`` (PRISM, label indices) or ``s init accept`` (Storm, names).
    names : (str, str)
        Names of the two labels (Storm flavour).
    """
    states = np.union1d(product.init_states, product.accept_states)
    if flavour == "prism":
        sep, a, b = b":", b" 0", b" 1"
    else:
        sep, a, b = b"", f" {names[0]}".encode(), f" {names[1]}".encode()
    width = LineBuilder.int_width(product.sink) + len(sep) + len(a) + len(b) + 1
    for idx in chunks(states.size, _STATE_CHUNK):
        s = states[idx]
        lb = LineBuilder(s.size, width)
        lb.integer(s, product.sink)
        lb.const(sep)
        lb.const(a, where=np.isin(s, product.init_states))
        lb.const(b, where=np.isin(s, product.accept_states))
        lb.const(b"\n")
        yield lb.tobytes()


def label_bytes(product: Product) -> int:
    """Upper bound of the bytes of :func:`write_lab`'s file (either flavour, the default names).

    Parameters
    ----------
    product : Product
    """
    n = np.union1d(product.init_states, product.accept_states).size
    return 64 + n * (LineBuilder.int_width(product.sink) + 1 + 14)


def write_lab(fh, product: Product, flavour: str, names=("init", "accept")) -> None:
    """The label file: PRISM ``0="init" 1="accept"`` or Storm's ``#DECLARATION`` block.

    Parameters
    ----------
    fh : binary file
    product : Product
    flavour : {"prism", "storm"}
    names : (str, str)
        Names of the labels of the initial and the accepting states.
    """
    n0, n1 = names
    fh.write((f'0="{n0}" 1="{n1}"\n' if flavour == "prism" else f"#DECLARATION\n{n0} {n1}\n#END\n").encode())
    for chunk in label_lines(product, flavour, names):
        fh.write(chunk)


def state_bytes(grid, nq: int) -> int:
    """Upper bound of the bytes of the state file (:func:`write_sta`).

    Parameters
    ----------
    grid : Grid
    nq : int
    """
    sink = grid.n_cells * nq
    sink_line = LineBuilder.int_width(sink) + 4 + 3 * (grid.dim + 1)  # "s:(-1,...,-1)\n"
    return 8 * grid.dim + 16 + (sink + 1) * max(_sta_line_width(grid, nq), sink_line)


def _sta_line_width(grid, nq: int) -> int:
    """Columns of one state line ``s:(c0,...,q)\n`` of :func:`write_sta` (the widest values)."""
    width = LineBuilder.int_width(grid.n_cells * nq) + 2 + LineBuilder.int_width(nq) + 2
    return width + sum(LineBuilder.int_width(n) + 1 for n in grid.cells)


def write_sta(fh, grid, nq: int) -> None:
    """The state file: ``(c0,...,c{d-1},q)`` then ``s:(c..., qi)``; the sink is all ``-1``.

    Parameters
    ----------
    fh : binary file
    grid : Grid
    nq : int
    """
    d, N = grid.dim, grid.n_cells
    sink = N * nq
    fh.write(("(" + ",".join([f"c{i}" for i in range(d)] + ["q"]) + ")\n").encode())
    width = _sta_line_width(grid, nq)
    for idx in chunks(sink, _STATE_CHUNK):
        multi = np.stack(np.unravel_index(idx // nq, grid.cells), axis=-1)
        lb = LineBuilder(idx.size, width)
        lb.integer(idx, sink)
        lb.const(b":(")
        for i in range(d):
            lb.integer(multi[:, i], grid.cells[i])
            lb.const(b",")
        lb.integer(idx % nq, nq)
        lb.const(b")\n")
        fh.write(lb.tobytes())
    fh.write(f"{sink}:(".encode() + ",".join(["-1"] * (d + 1)).encode() + b")\n")

"""Streaming explicit export of the product of a grid abstraction with a DFA (PRISM and Storm).

The rows of the kernel are read a chunk of cells at a time (``transition_matrix(u, cells=...)``)
and written as they come; memory stays bounded by the chunk, the size of the files is
estimated before anything is written.  Format and rounding: ``docs/theory/export.md``.
"""

from __future__ import annotations

import math
import os
import re
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._numerics import UNIT_ROUNDOFF
from .._options import Flavour
from .._validation import as_int
from ..abstraction import GridAbstraction
from ..abstraction._memory import MB, available_memory_bytes, check_memory
from ..errors import ExportSizeError, InvalidValueError, ShapeError, SpecificationError
from ._export_format import BLOCK, DECIMAL_WIDTH, LineBuilder, decimal_field, decimal_width

__all__ = [
    "FLAVOURS",
    "DEFAULT_THRESHOLD",
    "CHUNK_BYTES",
    "PrismExport",
    "export_prism",
    "cell_letters",
    "parse_size",
]

FLAVOURS = ("prism", "storm")
#: Transition probabilities at or below this are not written; their mass goes to the sink.
DEFAULT_THRESHOLD = 1e-15
#: Target working memory of one chunk of rows (the chunk shrinks to a quarter of the free memory).
CHUNK_BYTES = 192 * MB

# bytes of working memory per row entry / per written line (upper-bound style, see export.md)
_KERNEL_ENTRY_BYTES = 96
_ENTRY_BYTES = 2 * DECIMAL_WIDTH + 200
_LINE_BYTES = 2 * (2 * DECIMAL_WIDTH + 32) + 160
_STATE_CHUNK = 1 << 20
_SIZE_UNITS = {"": 1, "B": 1, "K": 10**3, "KB": 10**3, "M": 10**6, "MB": 10**6, "G": 10**9, "GB": 10**9,
               "T": 10**12, "TB": 10**12, "KIB": 2**10, "MIB": 2**20, "GIB": 2**30, "TIB": 2**40}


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


def parse_size(value) -> int | None:
    """Bytes of a size given as an int or a string like ``"2GB"``, ``"500 MB"``, ``"1.5GiB"``.

    ``K``/``KB``, ``M``/``MB``, ``G``/``GB``, ``T``/``TB`` are powers of 1000, ``KiB`` ...
    ``TiB`` powers of 1024 (case-insensitive).  ``None`` stays ``None`` (no limit).

    Parameters
    ----------
    value : int, str or None
    """
    if value is None:
        return None
    if isinstance(value, bool):
        raise InvalidValueError(f"max_size must be a size like 2GB or a number of bytes, got {value!r}")
    if isinstance(value, (int, np.integer)):
        if value <= 0:
            raise InvalidValueError(f"max_size must be positive, got {value!r}")
        return int(value)
    match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([A-Za-z]*)\s*", str(value))
    unit = match.group(2).upper() if match else None
    if match is None or unit not in _SIZE_UNITS:
        raise InvalidValueError(
            f"max_size must be a size like 2GB, 500MB or 1.5GiB (units B, KB, MB, GB, TB, KiB, MiB, "
            f"GiB, TiB) or a number of bytes, got {value!r}"
        )
    size = int(float(match.group(1)) * _SIZE_UNITS[unit])
    if size <= 0:
        raise InvalidValueError(f"max_size must be positive, got {value!r}")
    return size


def cell_letters(abstraction: GridAbstraction, dfa, regions) -> np.ndarray:
    """Letter mask over ``dfa.atoms`` of each cell centre's output ``C x`` (shape ``(N,)``).

    Parameters
    ----------
    abstraction : GridAbstraction
    dfa : DFA
    regions : RegionSet
    """
    missing = [a for a in dfa.atoms if a not in regions.atoms]
    if missing:
        raise SpecificationError(
            f"the DFA uses atoms {missing} that have no region; regions are {list(regions.atoms)}"
        )
    centres = abstraction.grid.centers()
    C = getattr(abstraction.system, "C", None)
    y = centres if C is None else centres @ np.asarray(C).T
    region_mask = np.asarray(regions.label(y), dtype=np.int64)
    mask = np.zeros_like(region_mask)
    for i, atom in enumerate(dfa.atoms):
        mask |= ((region_mask >> regions.atoms.index(atom)) & 1) << i
    return mask


def _initial_cells(initial, n_cells: int) -> np.ndarray:
    if initial is None:
        return np.arange(n_cells)
    cells = np.unique(np.asarray(initial).ravel())
    if cells.size == 0:
        raise InvalidValueError("initial must name at least one cell")
    if cells.dtype.kind not in "iu":
        raise InvalidValueError(f"initial must be flat cell indices (ints), got dtype {cells.dtype}")
    if cells.min() < 0 or cells.max() >= n_cells:
        bad = int(cells[(cells < 0) | (cells >= n_cells)][0])
        raise InvalidValueError(f"initial cell {bad} is outside 0..{n_cells - 1}")
    return cells.astype(np.int64)


def check_threshold(threshold) -> float:
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float, np.floating, np.integer)):
        raise InvalidValueError(f"threshold must be a float in [0, 1), got {threshold!r}")
    t = float(threshold)
    if not (0.0 <= t < 1.0):
        raise InvalidValueError(f"threshold must be a float in [0, 1), got {threshold!r}")
    return t


def check_chunk_cells(chunk_cells) -> int | None:
    if chunk_cells is None:
        return None
    return as_int("chunk_cells", chunk_cells, minimum=1)


@dataclass(frozen=True)
class Product:
    """Static data of the product of an abstraction with a DFA (shared by the exporters).

    Attributes
    ----------
    n_cells, n_inputs, n_dfa_states : int
        ``N``, ``M``, ``n_q``.
    sink : int
        ``N * n_q``.
    successor : ndarray of int64 (n_q, N + 1)
        Product state entered from DFA state ``qi`` by moving to cell ``c`` (column ``N``: the sink).
    init_states, accept_states : ndarray of int64
        Sorted product states labelled ``init`` / ``accept``.
    """

    n_cells: int
    n_inputs: int
    n_dfa_states: int
    sink: int
    successor: np.ndarray
    init_states: np.ndarray
    accept_states: np.ndarray

    @property
    def n_states(self) -> int:
        return self.sink + 1

    @property
    def n_choices(self) -> int:
        return self.sink * self.n_inputs + 1

    @classmethod
    def build(cls, abstraction: GridAbstraction, dfa, regions, initial) -> Product:
        """Validate the arguments and compute the product's tables.

        Parameters
        ----------
        abstraction : GridAbstraction
        dfa : DFA
        regions : RegionSet
        initial : array_like of int or None
        """
        if not isinstance(abstraction, GridAbstraction):
            raise InvalidValueError(f"abstraction must be a GridAbstraction, got {type(abstraction).__name__}")
        nq = len(dfa.states)
        table = np.asarray(dfa.table, dtype=np.int64)
        if table.shape != (nq, 1 << len(dfa.atoms)):
            raise ShapeError(f"dfa.table must have shape ({nq}, {1 << len(dfa.atoms)}), got {table.shape}")
        N = abstraction.n_cells
        letters = cell_letters(abstraction, dfa, regions)
        cells = _initial_cells(initial, N)
        sink = N * nq
        successor = np.empty((nq, N + 1), dtype=np.int64)
        successor[:, :N] = np.arange(N)[None, :] * nq + table[:, letters]
        successor[:, N] = sink
        init_states = np.unique(cells * nq + table[int(dfa.initial_index), letters[cells]])
        accepting = np.flatnonzero(np.asarray(dfa.accepting_mask, dtype=bool))
        accept_states = np.sort((np.arange(N)[:, None] * nq + accepting[None, :]).ravel())
        return cls(N, abstraction.n_inputs, nq, sink, successor, init_states, accept_states)


# --------------------------------------------------------------------------------------------
# rows of a chunk of cells
# --------------------------------------------------------------------------------------------
def one_minus_down(s: np.ndarray) -> np.ndarray:
    """A float ``<= 1 - s`` (exactly) for floats ``s in [0, 1]``, at most one ulp below.

    ``1 - s`` is exact for ``s >= 1/2`` (Sterbenz) and within half an ulp of ``1 - s`` below.

    Parameters
    ----------
    s : ndarray
    """
    r = 1.0 - s
    return np.where(s < 0.5, np.nextafter(r, -np.inf), r)


def one_minus_up(s: np.ndarray) -> np.ndarray:
    """A float ``>= 1 - s`` (exactly) for floats ``s in [0, 1]`` (see :func:`one_minus_down`).

    Parameters
    ----------
    s : ndarray
    """
    r = 1.0 - s
    return np.where(s < 0.5, np.nextafter(r, np.inf), r)


def sum_up(total: np.ndarray, terms: np.ndarray) -> np.ndarray:
    """An upper bound of the exact sum of ``terms`` non-negative floats summed to ``total``.

    Any summation order errs by at most ``(n - 1) u`` times the sum (``u = 2^-53``).

    Parameters
    ----------
    total : ndarray
        Float sums.
    terms : ndarray of int
        Number of terms of each sum.
    """
    return np.nextafter(total * (1.0 + 2.0 * (terms + 1) * UNIT_ROUNDOFF), np.inf)


def sum_down(total: np.ndarray, terms: np.ndarray) -> np.ndarray:
    """A lower bound of the exact sum of ``terms`` non-negative floats summed to ``total``.

    Parameters
    ----------
    total : ndarray
    terms : ndarray of int
    """
    return np.maximum(np.nextafter(total * (1.0 - 2.0 * (terms + 1) * UNIT_ROUNDOFF), -np.inf), 0.0)


@dataclass(frozen=True)
class ChunkRows:
    """The rows ``(cell, u)`` of a chunk of cells, sink entry appended, in cell-major order.

    Attributes
    ----------
    cells : ndarray of int64 (R,)
    offsets : ndarray of int64 (R * M + 1,)
        Row ``r = local_cell * M + u`` holds entries ``offsets[r]:offsets[r + 1]``.
    cols : ndarray of int64 (E,)
        Successor cell (``N`` for the sink), increasing within a row.
    values : ndarray of float64 (E,)
        Probabilities (first column of interval bounds).
    upper : ndarray of float64 (E,) or None
        Upper bounds (interval models).
    """

    cells: np.ndarray
    offsets: np.ndarray
    cols: np.ndarray
    values: np.ndarray
    upper: np.ndarray | None = None

    @property
    def counts(self) -> np.ndarray:
        return np.diff(self.offsets)


def assemble_rows(cells: np.ndarray, n_cells: int, parts: list) -> ChunkRows:
    """Interleave per-input CSR rows (and sink entries) into cell-major rows.

    Parameters
    ----------
    cells : ndarray of int64 (R,)
    n_cells : int
        ``N``: the column of the sink entries.
    parts : list of (csr_values, csr_upper or None, indptr, indices, sink_values, sink_upper or None)
        One per input; the sink entry of a row is written where ``sink_values > 0`` (or, for
        interval rows, ``sink_upper > 0``).
    """
    R, M = cells.size, len(parts)
    interval = parts[0][1] is not None
    nnz = np.empty((R, M), dtype=np.int64)
    has_sink = np.empty((R, M), dtype=bool)
    for u, (_, _, indptr, _, sv, su) in enumerate(parts):
        nnz[:, u] = np.diff(indptr)
        has_sink[:, u] = (su if interval else sv) > 0.0
    counts = (nnz + has_sink).ravel()
    offsets = np.zeros(R * M + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    E = int(offsets[-1])
    cols = np.empty(E, dtype=np.int64)
    values = np.empty(E)
    upper = np.empty(E) if interval else None
    start = offsets[:-1].reshape(R, M)
    for u, (data, dup, indptr, indices, sv, su) in enumerate(parts):
        n = nnz[:, u]
        pos = np.repeat(start[:, u] - indptr[:-1], n) + np.arange(int(indptr[-1]))
        cols[pos] = indices
        values[pos] = data
        if upper is not None:
            upper[pos] = dup
        rows = np.flatnonzero(has_sink[:, u])
        spos = start[rows, u] + n[rows]
        cols[spos] = n_cells
        values[spos] = sv[rows]
        if upper is not None:
            upper[spos] = su[rows]
    return ChunkRows(cells, offsets, cols, values, upper)


def point_input_rows(abstraction: GridAbstraction, u: int, cells: np.ndarray, threshold: float):
    """Kernel rows of ``cells`` under input ``u`` and the sink's rounded-down remainder.

    The remainder is at most ``1 - sum`` of the row's entries in exact arithmetic, so no
    written row sums above 1; a row without entries sends everything to the sink.

    Parameters
    ----------
    abstraction : GridAbstraction
    u : int
    cells : ndarray of int64
    threshold : float
    """
    P = abstraction.transition_matrix(u, threshold=threshold, cells=cells)
    n = np.diff(P.indptr)
    total = np.asarray(P.sum(axis=1)).ravel()
    rest = np.where(n > 0, one_minus_down(np.minimum(sum_up(total, n), 1.0)), 1.0)
    return P, np.maximum(rest, 0.0)


def point_rows(abstraction: GridAbstraction, cells: np.ndarray, threshold: float) -> ChunkRows:
    """Kernel rows of ``cells`` for every input, with the sink entries (:func:`point_input_rows`).

    Parameters
    ----------
    abstraction : GridAbstraction
    cells : ndarray of int64
    threshold : float
    """
    parts = []
    for u in range(abstraction.n_inputs):
        P, rest = point_input_rows(abstraction, u, cells, threshold)
        parts.append((P.data, None, P.indptr, P.indices, rest, None))
    return assemble_rows(cells, abstraction.n_cells, parts)


def product_lines(product: Product, rows: ChunkRows):
    """Line data of the product rows of a chunk: ``(entry, src, choice, dst, first_of_state, first_of_choice)``.

    Lines run over ``(cell, q, u, successor)`` in that order: sorted by source and choice.

    Parameters
    ----------
    product : Product
    rows : ChunkRows
    """
    R, M, nq = rows.cells.size, product.n_inputs, product.n_dfa_states
    cell_start = rows.offsets[0:R * M:M]
    cell_len = rows.offsets[M:R * M + 1:M] - cell_start
    lens = np.repeat(cell_len, nq)
    L = int(lens.sum())
    out_start = np.zeros(lens.size, dtype=np.int64)
    np.cumsum(lens[:-1], out=out_start[1:])
    entry = np.repeat(np.repeat(cell_start, nq) - out_start, lens) + np.arange(L)
    pair_q = np.tile(np.arange(nq, dtype=np.int64), R)
    qi = np.repeat(pair_q, lens)
    src = np.repeat(np.repeat(rows.cells * nq, nq) + pair_q, lens)
    choice = np.repeat(np.tile(np.arange(M, dtype=np.int64), R), rows.counts)[entry]
    dst = product.successor[qi, rows.cols[entry]]
    first_state = np.zeros(L, dtype=bool)
    first_state[out_start] = True
    row_first = np.zeros(int(rows.offsets[-1]), dtype=bool)
    row_first[rows.offsets[:-1]] = True
    return entry, src, choice, dst, first_state, row_first[entry]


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
                      chunk: int) -> int:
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
    """
    total = 0
    for cells in chunks(n_cells, chunk):
        for u in range(n_inputs):
            total += row_entries(u, cells)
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
    threshold: float = DEFAULT_THRESHOLD,
    max_size=None,
    chunk_cells: int | None = None,
) -> PrismExport:
    """Write the product of ``abstraction`` and ``dfa`` as explicit files (see the module notes).

    The files are streamed a chunk of cells at a time; their size is estimated (an upper
    bound) and checked against ``max_size`` and the free disk space, and the memory of a chunk
    against the available memory, before anything is written.  Files are written under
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
    threshold : float
        Transition probabilities ``<= threshold`` are not written (their mass goes to the sink).
    max_size : int or str, optional
        Largest total size of the files (bytes, or a size like ``"2GB"``; see :func:`parse_size`).
    chunk_cells : int, optional
        Cells per chunk (default: as many as fit :data:`CHUNK_BYTES`).

    Returns
    -------
    PrismExport

    Raises
    ------
    ExportSizeError
        The estimated size exceeds ``max_size`` or the free disk space (nothing is written).
    MemoryBudgetError
        One chunk would not fit the available memory (the message gives the bytes needed).
    """
    if flavour not in FLAVOURS:
        raise InvalidValueError(f"flavour must be one of {FLAVOURS}, got {flavour!r}")
    threshold = check_threshold(threshold)
    limit = parse_size(max_size)
    chunk_cells = check_chunk_cells(chunk_cells)
    product = Product.build(abstraction, dfa, regions, initial)
    nq, M, sink = product.n_dfa_states, product.n_inputs, product.sink
    row_entries = row_entry_bound(abstraction)
    persistent = product.successor.nbytes + 2 * abstraction.n_cells * 8 * nq
    what = f"export_prism on {abstraction.n_cells} cells x {M} inputs x {nq} DFA states"
    chunk = plan_chunk(abstraction.n_cells, lambda k: chunk_bytes(k, M, nq, row_entries), what=what,
                       chunk_cells=chunk_cells, persistent=persistent)

    n_transitions = count_transitions(lambda u, cells: _point_entries(abstraction, u, cells, threshold),
                                      abstraction.n_cells, M, nq, chunk)
    line = 2 * LineBuilder.int_width(sink) + LineBuilder.int_width(M - 1) + 4 + decimal_width(threshold)
    estimate = 64 + n_transitions * line + label_bytes(product) + state_bytes(abstraction.grid, nq)
    out = Path(directory)
    check_size(estimate, out, limit, what=what)

    names = ("model.tra", "model.lab", "model.sta")
    with AtomicFiles(out, names) as files:
        fh = files["model.tra"]
        header = f"{product.n_states} {product.n_choices} {n_transitions}" if flavour == "prism" else "mdp"
        fh.write((header + "\n").encode())
        written = 0
        for cells in chunks(abstraction.n_cells, chunk):
            written += _write_tra_chunk(fh, product, point_rows(abstraction, cells, threshold))
        fh.write(f"{sink} 0 {sink} 1\n".encode())
        written += 1
        if written != n_transitions:  # the two passes read the same deterministic rows
            raise RuntimeError(f"export_prism: counted {n_transitions} transitions but wrote {written}")
        write_lab(files["model.lab"], product, flavour)
        write_sta(files["model.sta"], abstraction.grid, nq)
    tra, lab, sta = (files.final[n] for n in names)
    return PrismExport(tra, lab, sta, product.n_states, product.n_choices, n_transitions, sink, nq,
                       n_bytes=files.written(), estimated_bytes=int(estimate))

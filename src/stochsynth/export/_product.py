"""The product of a grid abstraction with a DFA, numbered for the export files: its states, the
sink, the initial and accepting states, the letters of the cells."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..abstraction import GridAbstraction
from ..errors import InvalidValueError, ShapeError, SpecificationError

__all__ = ["Product", "cell_letters"]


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

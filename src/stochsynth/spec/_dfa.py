"""The :class:`DFA` data type: a complete deterministic automaton over letter bit masks.

A letter is a set of true atomic propositions, or its int mask over ``atoms`` (bit ``i`` set
iff ``atoms[i]`` holds).  The first letter read is the label of ``y_0`` (paper,
eq:Qplus-orig): ``qbar_0 = tau(q0, L(y_0))``, ``q_{t+1} = tau(q_t, L(y_{t+1}))``.  The
tables of :meth:`DFA.from_transitions` are read in ``_transitions``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from ..errors import SpecificationError
from ._atoms import MAX_ATOMS
from ._atoms import check_atom_names as _check_atom_names
from ._minimisation import cannot_reach as _cannot_reach
from ._transitions import check_state_names, letter_to_mask, table_from_transitions

__all__ = ["DFA", "MAX_ATOMS"]


# =========================================================================== the DFA type


def _readonly_table(table, n_states: int, n_letters: int) -> np.ndarray:
    t = np.array(table, dtype=np.int64, copy=True)
    if t.shape != (n_states, n_letters):
        raise SpecificationError(
            f"DFA table must have shape (n_states, 2**n_atoms) = ({n_states}, {n_letters}), "
            f"got {t.shape}"
        )
    if t.size and (t.min() < 0 or t.max() >= n_states):
        bad = tuple(int(i) for i in np.argwhere((t < 0) | (t >= n_states))[0])
        raise SpecificationError(
            f"DFA table entry {bad} = {t[bad]} is not a state index in [0, {n_states})"
        )
    t.setflags(write=False)
    return t


def _bool_mask(states: tuple[str, ...], members: frozenset[str]) -> np.ndarray:
    m = np.array([s in members for s in states], dtype=bool)
    m.setflags(write=False)
    return m


def _check_subset(what: str, members: frozenset, states: tuple) -> None:
    unknown = sorted(members - set(states))
    if unknown:
        raise SpecificationError(f"{what} states {unknown} are not among {list(states)}")


@dataclass(frozen=True, eq=False, init=False)
class DFA:
    """A complete deterministic finite automaton over letters ``2**atoms``.

    Parameters
    ----------
    states : tuple of str
        State names; the index of a state is its position.
    initial : str
        Initial state ``q0`` (before the label of ``y_0`` is read).
    accepting : frozenset of str
        Accepting states ``Qf``.
    atoms : tuple of str
        Atomic propositions; bit ``i`` of a letter mask is ``atoms[i]``.
    table : int array, shape (n_states, 2**n_atoms)
        ``table[qi, mask]`` is the index of ``tau(states[qi], mask)``.
    traps : frozenset of str, optional
        Non-accepting states from which no accepting state is reachable.  Computed when
        omitted; checked when given.
    labels : tuple of str, optional
        What each state stands for (for scLTL automata, the remaining formula);
        defaults to the state names.

    Notes
    -----
    The automaton must be complete; use :meth:`from_transitions` to build one from a
    transition mapping with validation, or :func:`scltl_to_dfa` from a formula.
    """

    states: tuple[str, ...]
    initial: str
    accepting: frozenset[str]
    atoms: tuple[str, ...]
    table: np.ndarray
    traps: frozenset[str]
    labels: tuple[str, ...]
    _index: dict[str, int] = field(repr=False, compare=False)
    _accepting_mask: np.ndarray = field(repr=False, compare=False)
    _trap_mask: np.ndarray = field(repr=False, compare=False)

    def __init__(self, *, states: Iterable[str], initial: str, accepting: Iterable[str], atoms: Iterable[str],
                 table, traps: Iterable[str] | None = None, labels: Iterable[str] | None = None):
        states = tuple(states)
        check_state_names(states)
        atoms = _check_atom_names(tuple(atoms))
        if initial not in states:
            raise SpecificationError(f"initial state {initial!r} is not among {list(states)}")
        accepting = frozenset(accepting)
        _check_subset("accepting", accepting, states)
        table = _readonly_table(table, len(states), 1 << len(atoms))
        accepting_mask = _bool_mask(states, accepting)
        trap_mask = _cannot_reach(table, accepting_mask)
        computed_traps = frozenset(s for s, t in zip(states, trap_mask) if t)
        if traps is not None and frozenset(traps) != computed_traps:
            raise SpecificationError(
                f"traps {sorted(traps)} differ from the non-accepting states that cannot "
                f"reach an accepting state, {sorted(computed_traps)}"
            )
        labels = states if labels is None else tuple(str(x) for x in labels)
        if len(labels) != len(states):
            raise SpecificationError(f"labels must have one entry per state ({len(states)})")
        trap_mask.setflags(write=False)
        for name, value in (
            ("states", states),
            ("initial", initial),
            ("atoms", atoms),
            ("accepting", accepting),
            ("table", table),
            ("traps", computed_traps),
            ("labels", labels),
            ("_index", {s: i for i, s in enumerate(states)}),
            ("_accepting_mask", accepting_mask),
            ("_trap_mask", trap_mask),
        ):
            object.__setattr__(self, name, value)

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_transitions(
        cls,
        states: Iterable[str],
        initial: str,
        accepting: Iterable[str],
        transitions,
        atoms: Iterable[str],
        *,
        labels: Iterable[str] | None = None,
    ) -> DFA:
        """Build a DFA from explicitly given transitions, checking it is complete and deterministic.

        Parameters
        ----------
        states : iterable of str
            State names, in index order.
        initial : str
            The initial state.
        accepting : iterable of str
            The accepting states.
        transitions : mapping, iterable of triples, callable or table
            * a mapping ``(state, letter) -> state``;
            * an iterable of triples ``(state, letter, next_state)``;
            * a callable ``f(state, frozenset_letter) -> state``;
            * an array of shape ``(n_states, 2**n_atoms)`` of state names or indices.

            A letter is an iterable of atom names (a single name may be given as a str) or
            an int mask.
        atoms : iterable of str
            The order of the letter bits.
        labels : iterable of str, optional
            What each state stands for (defaults to the names).

        Raises
        ------
        SpecificationError
            A transition is missing (names the state and letter), two transitions for the same
            state and letter disagree (nondeterministic), or a name is unknown.
        """
        states = tuple(states)
        atoms = _check_atom_names(tuple(atoms))
        check_state_names(states)
        table = table_from_transitions(transitions, states, atoms)
        return cls(
            states=states,
            initial=initial,
            accepting=frozenset(accepting),
            atoms=atoms,
            table=table,
            labels=None if labels is None else tuple(labels),
        )

    # ------------------------------------------------------------------ queries

    @property
    def n_states(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def n_letters(self) -> int:
        """Number of letters, ``2**len(atoms)``."""
        return 1 << len(self.atoms)

    @property
    def initial_index(self) -> int:
        """Index of the initial state."""
        return self._index[self.initial]

    @property
    def accepting_mask(self) -> np.ndarray:
        """Bool array (n_states,): state is accepting."""
        return self._accepting_mask

    @property
    def trap_mask(self) -> np.ndarray:
        """Bool array (n_states,): state is a trap (cannot reach acceptance)."""
        return self._trap_mask

    @property
    def live_indices(self) -> np.ndarray:
        """Indices of the states that are neither accepting nor traps (sorted, int64)."""
        return np.flatnonzero(~(self._accepting_mask | self._trap_mask)).astype(np.int64)

    def live_components(self) -> list[np.ndarray]:
        """The live states grouped into strongly connected components of the transition graph.

        In reverse topological order: every state a component's states reach by one letter lies
        in that component, in an earlier one, or is accepting or a trap.  So the values of a
        product can be computed one component at a time, in this order.

        Returns
        -------
        list of ndarray of int64
            Each component's state indices (sorted).
        """
        live = self.live_indices
        if not live.size:
            return []
        position = np.full(self.n_states, -1, dtype=np.int64)
        position[live] = np.arange(live.size)
        src = np.repeat(np.arange(live.size), self.table.shape[1])
        dst = position[self.table[live].ravel()]
        keep = dst >= 0
        graph = csr_matrix((np.ones(int(keep.sum())), (src[keep], dst[keep])), shape=(live.size, live.size))
        n_comp, labels = connected_components(graph, directed=True, connection="strong")
        # the condensation (component a -> b when a state of a moves to one of b), acyclic; its
        # depth-first post-order puts every component after those it reaches
        succ: list[set[int]] = [set() for _ in range(n_comp)]
        for a, b in zip(labels[src[keep]], labels[dst[keep]], strict=True):
            if a != b:
                succ[int(a)].add(int(b))
        order: list[int] = []
        visited = [False] * n_comp
        for root in range(n_comp):
            stack = [(root, iter(sorted(succ[root])))] if not visited[root] else []
            visited[root] = True
            while stack:
                node, children = stack[-1]
                child = next(children, None)
                if child is None:
                    order.append(node)
                    stack.pop()
                elif not visited[child]:
                    visited[child] = True
                    stack.append((child, iter(sorted(succ[child]))))
        return [live[labels == c] for c in order]

    def states_at_steps(self, steps: int) -> np.ndarray:
        """The states the DFA can be in at steps ``0..steps-1`` from its initial state.

        Step ``t`` is after reading ``t + 1`` letters (the labels of ``y_0 .. y_t``), whatever
        they are, so row 0 holds ``qbar0 = tau(q0, l)`` for every letter ``l``.

        Parameters
        ----------
        steps : int
            Number of rows (a non-negative integer).

        Returns
        -------
        ndarray of bool, shape (steps, n_states)
        """
        if isinstance(steps, (bool, np.bool_)) or not isinstance(steps, (int, np.integer)) or steps < 0:
            raise SpecificationError(f"steps must be a non-negative integer, got {steps!r}")
        out = np.zeros((int(steps), self.n_states), dtype=bool)
        before = np.zeros(self.n_states, dtype=bool)
        before[self.initial_index] = True
        for t in range(int(steps)):
            out[t] = before = self._one_letter(before)
        return out

    def _one_letter(self, states: np.ndarray) -> np.ndarray:
        """Bool ``(n_states,)``: the states ``tau(q, l)`` for ``q`` in ``states`` and every letter ``l``."""
        out = np.zeros(self.n_states, dtype=bool)
        out[self.table[states].ravel()] = True
        return out

    def states_after(self, states) -> np.ndarray:
        """The states reachable from ``states`` by one letter or more (bool, ``(n_states,)``).

        Parameters
        ----------
        states : array_like of bool, shape (n_states,)
        """
        current = np.asarray(states, dtype=bool)
        if current.shape != (self.n_states,):
            raise SpecificationError(f"states must be a bool mask of shape ({self.n_states},), got shape {current.shape}")
        reached = np.zeros(self.n_states, dtype=bool)
        while current.any():
            step = self._one_letter(current)
            current = step & ~reached
            reached |= step
        return reached

    def state_index(self, q) -> int:
        """Index of a state given by name or by index (checked).

        Parameters
        ----------
        q : str or int
            A state name or a state index.
        """
        if isinstance(q, str):
            return self.index(q)
        if isinstance(q, (bool, np.bool_)) or not isinstance(q, (int, np.integer)):
            raise SpecificationError(f"a DFA state must be a name or an index, got {q!r}")
        if not 0 <= int(q) < len(self.states):
            raise SpecificationError(
                f"DFA state index {int(q)} is outside 0..{len(self.states) - 1} (states {list(self.states)})"
            )
        return int(q)

    def rerooted(self, state) -> DFA:
        """The same automaton with ``state`` as its initial state.

        States, atoms, table, accepting states, traps and labels are kept, so state indices
        mean the same in both automata.  Reading a word from the new initial state is reading
        it from ``state`` here: the sub-problem of an exact first step (a point start) uses the
        state after the first label as its initial state.

        Parameters
        ----------
        state : str or int
            The new initial state, by name or index.

        Returns
        -------
        DFA

        Raises
        ------
        SpecificationError
            ``state`` is not a state of this automaton.

        Examples
        --------
        >>> from stochsynth import scltl_to_dfa
        >>> dfa = scltl_to_dfa("G<=1 a", atoms=("a",))
        >>> q1 = int(dfa.table[dfa.initial_index, 1])
        >>> sub = dfa.rerooted(q1)
        >>> sub.initial_index == q1 and sub.states == dfa.states
        True
        """
        q = self.state_index(state)
        return DFA(states=self.states, initial=self.states[q], accepting=self.accepting, atoms=self.atoms,
                   table=self.table, traps=self.traps, labels=self.labels)

    def index(self, q: str) -> int:
        """Index of state ``q`` in :attr:`states` (and in the rows of :attr:`table`).

        Parameters
        ----------
        q : str
            A state name.
        """
        try:
            return self._index[q]
        except (KeyError, TypeError):
            raise SpecificationError(
                f"unknown DFA state {q!r}; states are {list(self.states)}"
            ) from None

    def letter_mask(self, letter) -> int:
        """Int mask of a letter.

        Parameters
        ----------
        letter : iterable of str, str or int
            Atom names, a single atom name, or a mask (checked to be in range).
        """
        return letter_to_mask(letter, self.atoms)

    def letter_set(self, mask: int) -> frozenset[str]:
        """The set of atom names of a letter mask.

        Parameters
        ----------
        mask : int
            Letter bit mask over :attr:`atoms`.
        """
        return frozenset(a for i, a in enumerate(self.atoms) if (int(mask) >> i) & 1)

    def step(self, q: str, letter) -> str:
        """``tau(q, letter)``: the successor state name.

        Parameters
        ----------
        q : str
            The current state.
        letter : iterable of str, str or int
            The letter read (see :meth:`letter_mask`).
        """
        return self.states[self.table[self.index(q), self.letter_mask(letter)]]

    def run(self, word: Iterable) -> list[str]:
        """The states visited on a finite word, starting with :attr:`initial`.

        Parameters
        ----------
        word : iterable of letters
            ``word[0]`` is the label of ``y_0``.
        """
        visited = [self.initial]
        qi = self.initial_index
        for letter in word:
            qi = int(self.table[qi, self.letter_mask(letter)])
            visited.append(self.states[qi])
        return visited

    def accepts(self, word: Iterable) -> bool:
        """True iff some prefix of the finite word (the empty one included) reaches ``Qf``.

        Parameters
        ----------
        word : iterable of letters
            ``word[0]`` is the label of ``y_0``.
        """
        qi = self.initial_index
        if self._accepting_mask[qi]:
            return True
        for letter in word:
            qi = int(self.table[qi, self.letter_mask(letter)])
            if self._accepting_mask[qi]:
                return True
        return False

    def describe(self, q: str) -> str:
        """What state ``q`` stands for (the remaining formula for scLTL automata).

        Parameters
        ----------
        q : str or int
            A state name or index.
        """
        return self.labels[self.state_index(q)]

    def __reduce__(self):
        # rebuild through the constructor so the table stays read-only after unpickling
        return (_rebuild_dfa, (self.states, self.initial, self.accepting, self.atoms,
                               np.array(self.table), self.labels))

    def __repr__(self) -> str:
        return (
            f"DFA(states={list(self.states)}, initial={self.initial!r}, "
            f"accepting={sorted(self.accepting)}, traps={sorted(self.traps)}, "
            f"atoms={list(self.atoms)})"
        )


def _rebuild_dfa(states, initial, accepting, atoms, table, labels) -> DFA:
    return DFA(states=states, initial=initial, accepting=accepting, atoms=atoms, table=table,
               labels=labels)

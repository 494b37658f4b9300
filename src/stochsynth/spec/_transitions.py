"""A DFA's transition table read from a mapping, triples, a callable or an array.

Checked complete (every state and letter has a successor) and deterministic (no two
successors), with errors that name the state and the letter.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from ..errors import SpecificationError

__all__ = ["check_state_names", "letter_to_mask", "table_from_transitions"]


def table_from_transitions(transitions, states: tuple[str, ...], atoms: tuple[str, ...]) -> np.ndarray:
    """The int table ``(n_states, 2**n_atoms)`` of the transitions of :meth:`DFA.from_transitions`.

    Parameters
    ----------
    transitions : mapping, iterable of triples, callable or table
        As for :meth:`DFA.from_transitions`.
    states : tuple of str
        State names, in index order (checked).
    atoms : tuple of str
        The order of the letter bits (checked).

    Raises
    ------
    SpecificationError
        A transition is missing, two disagree, or a name is unknown.
    """
    index = {s: i for i, s in enumerate(states)}
    n_letters = 1 << len(atoms)
    if callable(transitions) and not isinstance(transitions, Mapping):
        return _table_from_callable(transitions, states, index, atoms)
    if isinstance(transitions, Mapping):
        return _table_from_triples(
            ((s, a, t) for (s, a), t in _mapping_items(transitions)), states, index, atoms
        )
    if _looks_like_table(transitions, n_letters):
        return _table_from_array(np.asarray(transitions, dtype=object), states, index, n_letters)
    return _table_from_triples(transitions, states, index, atoms)


def check_state_names(states: tuple) -> None:
    """Check a DFA's state names: at least one, each a str, no two the same.

    Parameters
    ----------
    states : tuple
        The state names, in index order.

    Raises
    ------
    SpecificationError
        Naming the offending state(s).
    """
    if not states:
        raise SpecificationError("a DFA needs at least one state")
    for s in states:
        if not isinstance(s, str):
            raise SpecificationError(f"DFA state names must be str, got {s!r}")
    if len(set(states)) != len(states):
        dup = sorted({s for s in states if states.count(s) > 1})
        raise SpecificationError(f"duplicate DFA state names: {dup}")


def letter_to_mask(letter, atoms: tuple) -> int:
    """The int mask of a letter over ``atoms`` (bit ``i`` set iff ``atoms[i]`` holds).

    Parameters
    ----------
    letter : iterable of str, str or int
        Atom names, a single atom name, or a mask (checked to be in range).
    atoms : tuple of str
        The order of the letter bits.

    Raises
    ------
    SpecificationError
        An unknown atom, a mask out of range, or neither names nor a mask.
    """
    n_letters = 1 << len(atoms)
    if isinstance(letter, (int, np.integer)) and not isinstance(letter, bool):
        mask = int(letter)
        if not 0 <= mask < n_letters:
            raise SpecificationError(
                f"letter mask {mask} is out of range [0, {n_letters}) for atoms {list(atoms)}"
            )
        return mask
    if isinstance(letter, bool):
        raise SpecificationError(f"a letter must be an iterable of atom names or an int mask, got {letter!r}")
    names = (letter,) if isinstance(letter, str) else letter
    mask = 0
    try:
        iterator = iter(names)
    except TypeError:
        raise SpecificationError(
            f"a letter must be an iterable of atom names or an int mask, got {letter!r}"
        ) from None
    for a in iterator:
        try:
            mask |= 1 << atoms.index(a)
        except ValueError:
            raise SpecificationError(
                f"unknown atomic proposition {a!r} in letter {letter!r}; atoms are {list(atoms)}"
            ) from None
    return mask


def _describe_letter(mask: int, atoms: tuple) -> str:
    names = [a for i, a in enumerate(atoms) if (mask >> i) & 1]
    return "{" + ", ".join(names) + "}" + f" (mask {mask})"


def _mapping_items(transitions: Mapping):
    for key, target in transitions.items():
        if not (isinstance(key, tuple) and len(key) == 2):
            raise SpecificationError(
                f"transition keys must be (state, letter) pairs, got {key!r}"
            )
        yield key, target


def _state_index(name, index: dict, what: str) -> int:
    try:
        return index[name]
    except (KeyError, TypeError):
        raise SpecificationError(
            f"{what} {name!r} is not a DFA state; states are {list(index)}"
        ) from None


def _table_from_triples(triples, states, index, atoms) -> np.ndarray:
    n_letters = 1 << len(atoms)
    table = np.full((len(states), n_letters), -1, dtype=np.int64)
    for item in triples:
        try:
            source, letter, target = item
        except (TypeError, ValueError):
            raise SpecificationError(
                f"transitions must be (state, letter, next_state) triples, got {item!r}"
            ) from None
        si = _state_index(source, index, "transition source")
        ti = _state_index(target, index, f"target of transition from {source!r}")
        mask = letter_to_mask(letter, atoms)
        previous = table[si, mask]
        if previous >= 0 and previous != ti:
            raise SpecificationError(
                f"nondeterministic DFA: duplicate transition from {source!r} on letter "
                f"{_describe_letter(mask, atoms)} goes to both {states[previous]!r} and {target!r}"
            )
        table[si, mask] = ti
    _check_complete(table, states, atoms)
    return table


def _looks_like_table(transitions, n_letters: int) -> bool:
    """An ndarray, or a sequence of rows of ``n_letters`` state names / indices.

    Triples ``(state, letter, next)`` have 3 entries, never a power of two.
    """
    if isinstance(transitions, np.ndarray):
        return True
    if not isinstance(transitions, (list, tuple)) or not transitions:
        return False
    return all(
        isinstance(row, (list, tuple))
        and len(row) == n_letters
        and all(isinstance(x, (str, int, np.integer)) for x in row)
        for row in transitions
    )


def _table_from_callable(fn: Callable, states, index, atoms) -> np.ndarray:
    n_letters = 1 << len(atoms)
    table = np.empty((len(states), n_letters), dtype=np.int64)
    for si, s in enumerate(states):
        for mask in range(n_letters):
            letter = frozenset(a for i, a in enumerate(atoms) if (mask >> i) & 1)
            target = fn(s, letter)
            if target is None:
                raise SpecificationError(
                    f"incomplete DFA: missing transition from {s!r} on letter "
                    f"{_describe_letter(mask, atoms)} (the transition function returned None)"
                )
            table[si, mask] = _state_index(target, index, f"target of transition from {s!r}")
    return table


def _table_from_array(arr: np.ndarray, states, index, n_letters: int) -> np.ndarray:
    if arr.shape != (len(states), n_letters):
        raise SpecificationError(
            f"transition table must have shape (n_states, 2**n_atoms) = "
            f"({len(states)}, {n_letters}), got {arr.shape}"
        )
    table = np.empty(arr.shape, dtype=np.int64)
    for (si, mask), target in np.ndenumerate(arr):
        if isinstance(target, (int, np.integer)) and not isinstance(target, bool):
            if not 0 <= int(target) < len(states):
                raise SpecificationError(
                    f"transition table entry ({si}, {mask}) = {target} is not a state index"
                )
            table[si, mask] = int(target)
        else:
            table[si, mask] = _state_index(target, index, f"table entry ({si}, {mask})")
    return table


def _check_complete(table: np.ndarray, states, atoms) -> None:
    missing = np.argwhere(table < 0)
    if missing.size:
        si, mask = (int(v) for v in missing[0])
        raise SpecificationError(
            f"incomplete DFA: missing transition from {states[si]!r} on letter "
            f"{_describe_letter(mask, atoms)} ({len(missing)} transitions missing in all)"
        )

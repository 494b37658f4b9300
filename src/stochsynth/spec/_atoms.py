"""Atom lists: reading them from regions, roadmaps or names, and checking two agree."""

from __future__ import annotations

from ..errors import SpecificationError
from ..model import MAX_ATOMS

__all__ = ["MAX_ATOMS", "atom_names", "check_atom_names", "check_same_atoms"]


def atom_names(atoms, *, what: str = "atoms") -> tuple[str, ...]:
    """The tuple of atom names carried by ``atoms``.

    Parameters
    ----------
    atoms : RegionSet, DFA, roadmap, or iterable of str
        Any object with an ``atoms`` attribute, or the names themselves.
    what : str
        How to call the argument in an error message.

    Raises
    ------
    SpecificationError
        ``atoms`` is a single string, is not iterable, or holds a non-string.
    """
    names = getattr(atoms, "atoms", atoms)
    if isinstance(names, str):
        raise SpecificationError(
            f"{what} must be an iterable of atom names (or carry .atoms), got the string {names!r}"
        )
    try:
        names = tuple(names)
    except TypeError:
        raise SpecificationError(
            f"{what} must be an iterable of atom names or an object with .atoms "
            f"(RegionSet, roadmap, DFA), got {type(atoms).__name__}"
        ) from None
    for a in names:
        if not isinstance(a, str):
            raise SpecificationError(f"atom names must be str, got {a!r} in {what}")
    return names


def check_atom_names(atoms: tuple) -> tuple:
    """Check atom names are distinct strings, at most :data:`MAX_ATOMS` of them."""
    for a in atoms:
        if not isinstance(a, str):
            raise SpecificationError(f"atom names must be str, got {a!r}")
    if len(set(atoms)) != len(atoms):
        dup = sorted({a for a in atoms if atoms.count(a) > 1})
        raise SpecificationError(f"duplicate atom names: {dup}")
    if len(atoms) > MAX_ATOMS:
        raise SpecificationError(f"at most {MAX_ATOMS} atoms are supported, got {len(atoms)}")
    return atoms


def _possessive(what: str) -> str:
    return f"{what}'" if what.endswith("s") else f"{what}'s"


def check_same_atoms(dfa, atoms, *, what: str = "regions") -> None:
    """Raise :class:`SpecificationError` unless the DFA's letter bits match ``atoms``.

    The letter masks of a DFA and of a region set (or a roadmap built on one) are only
    compatible when both list the same atoms in the same order.

    Parameters
    ----------
    dfa : DFA
        The automaton (anything with ``.atoms``).
    atoms : RegionSet, roadmap, or tuple of str
        The other side: an object with ``.atoms`` or the atom names themselves.
    what : str
        What ``atoms`` is, for the message (``"regions"``, ``"roadmap"``, ...).

    Raises
    ------
    SpecificationError
        The atom lists differ (in content or order); the message names both and the fix.
    """
    mine = atom_names(dfa, what="dfa")
    other = atom_names(atoms, what=what)
    if mine != other:
        raise SpecificationError(
            f"the DFA's atoms {list(mine)} differ from the {_possessive(what)} atoms "
            f"{list(other)} (letter bits must agree, in the same order); build the DFA with "
            "scltl_to_dfa(formula, atoms=regions.atoms)"
        )

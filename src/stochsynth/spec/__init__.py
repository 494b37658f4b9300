"""stochsynth.spec: scLTL formulas (bounded operators included), their DFAs, and labels
under a precision eps.  Theory: ``docs/theory/scltl.md``; grammar: ``docs/case_files.md``."""

from ..errors import NotCoSafeError, ScLTLSyntaxError, SpecificationError, UnknownAtomError
from ._ast import (
    FALSE,
    TRUE,
    And,
    Atom,
    BoundedAlways,
    BoundedEventually,
    BoundedUntil,
    Const,
    Eventually,
    Formula,
    Next,
    Not,
    Or,
    Until,
    expand_bounded,
)
from ._atoms import MAX_ATOMS, check_same_atoms
from ._dfa import DFA
from ._labelling import (
    possible_letters,
    possible_letters_of_boxes,
    possible_letters_on_lattice,
    successor_sets,
    successor_sets_at,
    true_letters,
)
from ._parser import check_atoms, parse_scltl
from ._translation import scltl_to_dfa

__all__ = [
    # formulas
    "Formula",
    "Const",
    "Atom",
    "Not",
    "And",
    "Or",
    "Next",
    "Until",
    "Eventually",
    "BoundedEventually",
    "BoundedAlways",
    "BoundedUntil",
    "TRUE",
    "FALSE",
    "parse_scltl",
    "check_atoms",
    "expand_bounded",
    # automata
    "DFA",
    "MAX_ATOMS",
    "scltl_to_dfa",
    "check_same_atoms",
    # labels under a precision
    "possible_letters",
    "possible_letters_of_boxes",
    "possible_letters_on_lattice",
    "true_letters",
    "successor_sets",
    "successor_sets_at",
    # errors
    "SpecificationError",
    "ScLTLSyntaxError",
    "NotCoSafeError",
    "UnknownAtomError",
]

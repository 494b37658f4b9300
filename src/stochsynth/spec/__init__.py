"""stochsynth.spec: scLTL formulas, their DFAs, and labels under a precision eps."""

from .dfa import DFA, scltl_to_dfa
from .labelling import (
    check_same_atoms,
    possible_letters,
    successor_sets,
    successor_sets_at,
    true_letters,
)
from .scltl import (
    FALSE,
    TRUE,
    And,
    Atom,
    Const,
    Eventually,
    Formula,
    Next,
    Not,
    Or,
    UnknownAtomError,
    Until,
    check_atoms,
    is_propositional,
    negate,
    parse_scltl,
)

__all__ = [
    "DFA",
    "scltl_to_dfa",
    "possible_letters",
    "true_letters",
    "successor_sets",
    "successor_sets_at",
    "check_same_atoms",
    "parse_scltl",
    "check_atoms",
    "is_propositional",
    "negate",
    "Formula",
    "Const",
    "Atom",
    "Not",
    "And",
    "Or",
    "Next",
    "Until",
    "Eventually",
    "TRUE",
    "FALSE",
    "UnknownAtomError",
]

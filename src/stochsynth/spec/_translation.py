"""scLTL -> minimal early-deciding DFA by formula progression (:func:`scltl_to_dfa`).

A state is the obligation left after a prefix, kept as a canonical DNF over elementary
subformulas; the progression rules, bounded operators included, are in
``docs/theory/scltl.md``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from itertools import product

import numpy as np

from ..errors import SpecificationError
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
)
from ._atoms import atom_names, check_atom_names
from ._dfa import DFA
from ._minimisation import canonical_table
from ._parser import check_atoms, parse_scltl

__all__ = ["scltl_to_dfa"]

# A state formula is a DNF: frozenset of clauses, each a frozenset of elementary formulas
# (literals, X, F, U and the bounded operators).  DNF_TRUE = {{}}, DNF_FALSE = {}.
_DNF_TRUE: frozenset = frozenset({frozenset()})
_DNF_FALSE: frozenset = frozenset()

_Bounded = BoundedEventually | BoundedAlways | BoundedUntil


def _clause_is_contradictory(clause: frozenset) -> bool:
    return any(isinstance(e, Not) and e.operand in clause for e in clause)


def _simplify(clauses: Iterable[frozenset]) -> frozenset:
    """Drop contradictory clauses and clauses absorbed by a smaller one (A | A&B = A)."""
    kept: list[frozenset] = []
    for clause in sorted(set(clauses), key=len):
        if _clause_is_contradictory(clause):
            continue
        if any(k <= clause for k in kept):
            continue
        kept.append(clause)
    return frozenset(kept)


def _dnf_or(a: frozenset, b: frozenset) -> frozenset:
    return _simplify(a | b)


def _dnf_and(a: frozenset, b: frozenset) -> frozenset:
    return _simplify(x | y for x, y in product(a, b))


def _to_dnf(formula: Formula) -> frozenset:
    if isinstance(formula, Const):
        return _DNF_TRUE if formula.value else _DNF_FALSE
    if isinstance(formula, And):
        return _dnf_and(_to_dnf(formula.left), _to_dnf(formula.right))
    if isinstance(formula, Or):
        return _dnf_or(_to_dnf(formula.left), _to_dnf(formula.right))
    return frozenset({frozenset({formula})})


def _dnf_to_formula(dnf: frozenset) -> Formula:
    """A readable formula for a DNF state (clauses and literals in a stable order)."""
    if not dnf:
        return FALSE
    terms = []
    for clause in sorted(dnf, key=lambda c: (len(c), sorted(map(str, c)))):
        parts = sorted(clause, key=str)
        if not parts:
            return TRUE
        term = parts[0]
        for p in parts[1:]:
            term = And(term, p)
        terms.append(term)
    result = terms[0]
    for t in terms[1:]:
        result = Or(result, t)
    return result


def _one_step_later(element: _Bounded) -> Formula:
    """The bounded operator with both bounds lowered by one, ``F[0,0] f`` read as ``f``."""
    lo, hi = max(element.lo - 1, 0), element.hi - 1
    if isinstance(element, BoundedUntil):
        if lo == hi == 0:
            return element.right
        return BoundedUntil(element.left, element.right, lo, hi)
    if lo == hi == 0:
        return element.operand
    return type(element)(element.operand, lo, hi)


class _Progression:
    """Formula progression over letters (int masks over ``atoms``), memoised."""

    def __init__(self, atoms: tuple[str, ...]):
        self.bit = {a: i for i, a in enumerate(atoms)}
        self._elementary: dict = {}
        self._dnf: dict = {}

    def dnf(self, formula: Formula) -> frozenset:
        if formula not in self._dnf:
            self._dnf[formula] = _to_dnf(formula)
        return self._dnf[formula]

    def holds(self, atom: Atom, mask: int) -> bool:
        return bool((mask >> self.bit[atom.name]) & 1)

    def of_formula(self, formula: Formula, mask: int) -> frozenset:
        return self.of_dnf(self.dnf(formula), mask)

    def of_dnf(self, dnf: frozenset, mask: int) -> frozenset:
        result = _DNF_FALSE
        for clause in dnf:
            term = _DNF_TRUE
            for element in clause:
                term = _dnf_and(term, self.of_elementary(element, mask))
                if not term:
                    break
            result = _dnf_or(result, term)
            if result == _DNF_TRUE:
                break
        return result

    def of_elementary(self, element: Formula, mask: int) -> frozenset:
        key = (element, mask)
        if key not in self._elementary:
            self._elementary[key] = self._progress(element, mask)
        return self._elementary[key]

    def _progress(self, element: Formula, mask: int) -> frozenset:
        if isinstance(element, Atom):
            return _DNF_TRUE if self.holds(element, mask) else _DNF_FALSE
        if isinstance(element, Not):
            return _DNF_FALSE if self.holds(element.operand, mask) else _DNF_TRUE
        if isinstance(element, Next):
            return self.dnf(element.operand)
        itself = frozenset({frozenset({element})})
        if isinstance(element, Eventually):
            return _dnf_or(self.of_formula(element.operand, mask), itself)
        if isinstance(element, Until):
            stay = _dnf_and(self.of_formula(element.left, mask), itself)
            return _dnf_or(self.of_formula(element.right, mask), stay)
        if isinstance(element, (BoundedEventually, BoundedAlways, BoundedUntil)):
            return self._progress_bounded(element, mask)
        raise SpecificationError(f"unsupported formula node {element!r}")  # pragma: no cover

    def _progress_bounded(self, element: _Bounded, mask: int) -> frozenset:
        if element.lo > 0:  # 0 < lo <= hi: the one-step-later formula exists
            later = self.dnf(_one_step_later(element))
            if isinstance(element, BoundedUntil):  # f U[a,b] g = f & X (f U[a-1,b-1] g)
                return _dnf_and(self.of_formula(element.left, mask), later)
            return later  # F[a,b] f = X F[a-1,b-1] f, the same for G
        later = None if element.hi == 0 else self.dnf(_one_step_later(element))
        if isinstance(element, BoundedUntil):
            left = self.of_formula(element.left, mask)
            now = self.of_formula(element.right, mask)
            return now if later is None else _dnf_or(now, _dnf_and(left, later))
        now = self.of_formula(element.operand, mask)
        if later is None:
            return now
        join = _dnf_or if isinstance(element, BoundedEventually) else _dnf_and
        return join(now, later)


def _explore(formula: Formula, formula_atoms: tuple[str, ...]):
    """Breadth-first exploration of the progression graph over the formula's own atoms.

    Returns the list of DNF states (index 0 = the formula) and the successor table.
    """
    prog = _Progression(formula_atoms)
    n_letters = 1 << len(formula_atoms)
    start = prog.dnf(formula)
    found = {start: 0}
    order = [start]
    rows: list[list[int]] = []
    queue = deque([start])
    while queue:
        dnf = queue.popleft()
        row = []
        for mask in range(n_letters):
            succ = prog.of_dnf(dnf, mask)
            if succ not in found:
                found[succ] = len(order)
                order.append(succ)
                queue.append(succ)
            row.append(found[succ])
        rows.append(row)
    return order, np.array(rows, dtype=np.int64).reshape(len(order), n_letters)


def _expand_letters(table: np.ndarray, formula_atoms: tuple, atoms: tuple) -> np.ndarray:
    """Re-index the letter axis from the formula's atoms to the full atom order."""
    full = np.arange(1 << len(atoms))
    projected = np.zeros_like(full)
    for j, a in enumerate(formula_atoms):
        i = atoms.index(a)
        projected |= ((full >> i) & 1) << j
    return table[:, projected]


def scltl_to_dfa(formula: str | Formula, *, atoms=None) -> DFA:
    """Translate an scLTL formula into a minimal, early-deciding DFA.

    Parameters
    ----------
    formula : str or Formula
        The specification (bounded operators ``F<=k``, ``G<=k``, ``U<=k``, ``F[a,b]``,
        ``G[a,b]``, ``U[a,b]`` included).
    atoms : RegionSet, roadmap or iterable of str, optional
        Order of the letter bits (pass the :class:`RegionSet` or ``regions.atoms`` to match
        it).  Defaults to the sorted atoms of the formula; the formula's atoms must be among
        them.

    Returns
    -------
    DFA
        Accepting states are absorbing and a prefix is accepted as soon as every continuation
        satisfies the formula; all states that cannot reach acceptance are one absorbing trap.
        The first letter read is the label of ``y_0``.

    Raises
    ------
    ScLTLSyntaxError, NotCoSafeError, UnknownAtomError
        From parsing / binding the formula.
    """
    text = formula if isinstance(formula, str) else None
    formula = parse_scltl(formula)
    used = formula.atoms()
    if atoms is None:
        atoms = tuple(sorted(used))
    else:
        atoms = check_atom_names(atom_names(atoms))
        check_atoms(formula, atoms, text=text)
    formula_atoms = tuple(a for a in atoms if a in used)

    dnf_states, table = _explore(formula, formula_atoms)
    canon = canonical_table(table, np.array([d == _DNF_TRUE for d in dnf_states]))
    labels = []
    for representative in canon.representatives:
        if canon.decided[representative]:
            labels.append("true")
        elif canon.trap[representative]:
            labels.append("false")
        else:
            labels.append(str(_dnf_to_formula(dnf_states[representative])))
    names = tuple(f"q{i}" for i in range(len(labels)))
    return DFA(
        states=names,
        initial=names[0],
        accepting=frozenset(n for n, a in zip(names, canon.accepting) if a),
        atoms=atoms,
        table=_expand_letters(canon.table, formula_atoms, atoms),
        labels=tuple(labels),
    )

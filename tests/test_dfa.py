"""scLTL -> DFA: known automata, the DFA type, and property tests against LTL semantics.

The property tests evaluate random formulas (bounded operators included) on ultimately
periodic words ``u v^omega`` with an evaluator written here from the LTL semantics
(independent of the progression used by ``scltl_to_dfa``), and check that the DFA decides as
early as possible: after every finite prefix the DFA is accepting iff the prefix is good
(every continuation satisfies the formula).  Minimality is checked by a product-automaton
search and, for bounded formulas, against a brute-force count of residual languages.
"""

from functools import cache
from itertools import product

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from stochsynth.errors import NotCoSafeError, ScLTLSyntaxError, SpecificationError
from stochsynth.spec import (
    DFA,
    UnknownAtomError,
    expand_bounded,
    parse_scltl,
    scltl_to_dfa,
)
from support import PHI_PD as PD


def word(*letters):
    return [set(a.split()) if a else set() for a in letters]


# ----------------------------------------------------------------------------- known automata


def test_package_delivery_dfa_is_the_papers_cyclic_four_state_dfa():
    dfa = scltl_to_dfa(PD)
    assert dfa.states == ("q0", "q1", "q2", "q3")
    assert dfa.atoms == ("p1", "p2", "p3", "p4")
    assert dfa.initial == "q0" and dfa.initial_index == 0
    assert dfa.accepting == {"q2"} and dfa.traps == {"q3"}
    assert dfa.accepting_mask.tolist() == [False, False, True, False]
    assert dfa.trap_mask.tolist() == [False, False, False, True]
    # initial: wait (nothing, or p2, or p3 alone), pick up at p1, die at p4
    assert dfa.step("q0", set()) == "q0"
    assert dfa.step("q0", {"p2"}) == "q0"
    assert dfa.step("q0", {"p3"}) == "q0"
    assert dfa.step("q0", {"p1"}) == "q1"
    assert dfa.step("q0", {"p4"}) == "q3"
    # carrying: keep going, deliver at p3, lose the package at p2 (back to initial), die at p4
    assert dfa.step("q1", set()) == "q1"
    assert dfa.step("q1", {"p1"}) == "q1"
    assert dfa.step("q1", {"p3"}) == "q2"
    assert dfa.step("q1", {"p2"}) == "q0"
    assert dfa.step("q1", {"p4"}) == "q3"
    # accepting and trap absorb
    assert set(dfa.table[2]) == {2} and set(dfa.table[3]) == {3}
    assert "p3" in dfa.describe("q1") and dfa.describe("q2") == "true"
    assert dfa.describe("q3") == "false"
    assert dfa.describe("q0") == str(parse_scltl(PD))


def test_package_delivery_words():
    dfa = scltl_to_dfa(PD)
    assert dfa.accepts(word("", "p1", "", "p3"))
    assert not dfa.accepts(word("", "p1", "p2", "p3"))  # package lost, then p3 is no delivery
    assert dfa.accepts(word("p1", "p2", "p1", "p3"))  # picked up again
    assert not dfa.accepts(word("p4", "p1", "p3"))
    assert dfa.run(word("p1", "p2", "p4")) == ["q0", "q1", "q0", "q3"]


def test_package_delivery_with_region_atom_order():
    atoms = ("p1", "p3", "p4", "p2")  # order of the paper's region list
    dfa = scltl_to_dfa(PD, atoms=atoms)
    assert dfa.atoms == atoms
    assert dfa.step("q1", 0b1000) == "q0"  # bit 3 = p2
    assert dfa.step("q1", 0b0010) == "q2"  # bit 1 = p3


def test_eventually():
    dfa = scltl_to_dfa("F p")
    assert dfa.n_states == 2 and dfa.traps == frozenset()
    assert dfa.table.tolist() == [[0, 1], [1, 1]]
    assert dfa.accepting == {"q1"}
    assert not dfa.accepts(word("", "", ""))
    assert dfa.accepts(word("", "", "p"))


def test_until():
    dfa = scltl_to_dfa("p U q")
    assert dfa.n_states == 3
    assert dfa.step("q0", {"p"}) == "q0"
    acc = dfa.step("q0", {"q"})
    trap = dfa.step("q0", set())
    assert dfa.accepting == {acc} and dfa.traps == {trap}
    assert dfa.step("q0", {"p", "q"}) == acc


def test_next_next():
    dfa = scltl_to_dfa("X X p")
    assert dfa.n_states == 5  # two waiting steps, the test step, accepting, trap
    assert not dfa.accepts(word("p", "p"))
    assert dfa.accepts(word("", "", "p"))
    assert not dfa.accepts(word("", "", "", "p"))
    assert len(dfa.traps) == 1 and len(dfa.accepting) == 1


def test_nested_until():
    dfa = scltl_to_dfa("a U (b U c)")
    assert dfa.n_states == 4
    assert dfa.accepts(word("a", "a", "b", "b", "c"))
    assert dfa.accepts(word("b", "c"))
    assert not dfa.accepts(word("a", "b", "a", "c"))
    assert dfa.step(dfa.step("q0", {"b"}), {"a"}) in dfa.traps


def test_next_of_a_trivial_until_accepts_after_one_letter():
    dfa = scltl_to_dfa("X (p U true)")
    assert dfa.accepts(word(""))
    assert dfa.step("q0", set()) in dfa.accepting
    # every infinite word satisfies X true, so the DFA decides it before reading anything
    assert dfa.initial in dfa.accepting


def test_early_decision_merges_equivalent_states():
    dfa = scltl_to_dfa("(X p) | (X !p)")
    assert dfa.n_states == 1 and dfa.accepting == {"q0"}
    dfa = scltl_to_dfa("F p & F q")
    assert dfa.n_states == 4 and dfa.traps == frozenset()
    dfa = scltl_to_dfa("X (p & !p)")
    assert dfa.n_states == 1 and dfa.traps == {"q0"} and dfa.accepting == frozenset()


def test_extra_atoms_do_not_change_the_language():
    dfa = scltl_to_dfa("F p", atoms=("z", "p", "y"))
    assert dfa.n_states == 2 and dfa.table.shape == (2, 8)
    for mask in range(8):
        assert dfa.step("q0", mask) == ("q1" if mask & 0b010 else "q0")


def test_scltl_to_dfa_errors():
    with pytest.raises(UnknownAtomError, match=r"'q'.*known atoms are \['p'\]"):
        scltl_to_dfa("p U q", atoms=["p"])
    with pytest.raises(ScLTLSyntaxError, match="at position 4"):
        scltl_to_dfa("p U ")
    with pytest.raises(NotCoSafeError, match="outside scLTL"):
        scltl_to_dfa("G p")
    with pytest.raises(SpecificationError, match="duplicate atom names"):
        scltl_to_dfa("p", atoms=["p", "p"])


# ----------------------------------------------------------------------------- the DFA type


def small_dfa(**kw):
    transitions = {
        ("a", frozenset()): "a",
        ("a", frozenset({"p"})): "b",
        ("b", frozenset()): "b",
        ("b", frozenset({"p"})): "b",
    }
    return DFA.from_transitions(["a", "b"], "a", ["b"], transitions, ["p"], **kw)


def test_table_is_read_only_and_dataclass_frozen():
    dfa = small_dfa()
    with pytest.raises(ValueError):
        dfa.table[0, 0] = 1
    with pytest.raises(AttributeError):
        dfa.initial = "b"
    with pytest.raises(ValueError):
        dfa.accepting_mask[0] = True


def test_from_transitions_variants_agree():
    ref = small_dfa()
    by_triples = DFA.from_transitions(
        ["a", "b"], "a", ["b"], [("a", 0, "a"), ("a", "p", "b"), ("b", 0, "b"), ("b", 1, "b")], ["p"]
    )
    by_callable = DFA.from_transitions(
        ["a", "b"], "a", ["b"], lambda s, letter: "b" if s == "b" or "p" in letter else "a", ["p"]
    )
    by_table = DFA.from_transitions(["a", "b"], "a", ["b"], [["a", "b"], [1, 1]], ["p"])
    by_array = DFA.from_transitions(["a", "b"], "a", ["b"], np.array([[0, 1], [1, 1]]), ["p"])
    for other in (by_triples, by_callable, by_table, by_array):
        assert np.array_equal(other.table, ref.table)
    assert ref.traps == frozenset()


def test_step_accepts_masks_sets_and_names():
    dfa = small_dfa()
    assert dfa.step("a", 1) == dfa.step("a", {"p"}) == dfa.step("a", "p") == "b"
    assert dfa.step("a", []) == "a"
    assert dfa.index("b") == 1
    with pytest.raises(SpecificationError, match=r"unknown atomic proposition 'q'.*\['p'\]"):
        dfa.step("a", {"q"})
    with pytest.raises(SpecificationError, match=r"letter mask 2 is out of range \[0, 2\)"):
        dfa.step("a", 2)
    with pytest.raises(SpecificationError, match=r"unknown DFA state 'c'"):
        dfa.step("c", 0)


def test_accepts_checks_every_prefix_including_the_empty_one():
    dfa = small_dfa()
    assert not dfa.accepts([])
    assert dfa.accepts([set(), {"p"}, set()])
    starts_accepting = DFA.from_transitions(["a"], "a", ["a"], {("a", 0): "a"}, [])
    assert starts_accepting.accepts([])
    # a non-absorbing hand-given accepting state still counts once visited
    leaves = DFA.from_transitions(
        ["a", "b"], "a", ["b"], [["b", "b"], ["a", "a"]], ["p"]
    )
    assert leaves.accepts([set(), set()]) and leaves.accepting_mask.tolist() == [False, True]


def test_traps_are_the_states_that_cannot_reach_acceptance():
    dfa = DFA.from_transitions(
        ["i", "x", "y", "f"], "i", ["f"],
        [["x", "f"], ["y", "y"], ["x", "x"], ["f", "f"]], ["p"],
    )
    assert dfa.traps == {"x", "y"}
    assert dfa.trap_mask.tolist() == [False, True, True, False]


def test_incomplete_dfa_names_the_missing_transition():
    transitions = {("a", frozenset()): "a", ("a", frozenset({"p"})): "b", ("b", frozenset()): "b"}
    with pytest.raises(
        SpecificationError, match=r"incomplete DFA: missing transition from 'b' on letter \{p\}"
    ):
        DFA.from_transitions(["a", "b"], "a", ["b"], transitions, ["p"])
    with pytest.raises(SpecificationError, match=r"missing transition from 'a' on letter \{\}"):
        DFA.from_transitions(["a"], "a", [], lambda s, letter: None, ["p"])


def test_nondeterministic_dfa_names_the_duplicate_transition():
    transitions = {
        ("a", frozenset()): "a",
        ("a", 0): "b",  # the same letter as frozenset()
        ("a", 1): "b",
        ("b", 0): "b",
        ("b", 1): "b",
    }
    with pytest.raises(
        SpecificationError,
        match=r"nondeterministic DFA: duplicate transition from 'a' on letter \{\} \(mask 0\) "
        r"goes to both 'a' and 'b'",
    ):
        DFA.from_transitions(["a", "b"], "a", ["b"], transitions, ["p"])


def test_from_transitions_rejects_unknown_names():
    with pytest.raises(SpecificationError, match=r"target of transition from 'a' 'z' is not a DFA state"):
        DFA.from_transitions(["a"], "a", [], [("a", 0, "z"), ("a", 1, "a")], ["p"])
    with pytest.raises(SpecificationError, match=r"initial state 'z' is not among \['a'\]"):
        DFA.from_transitions(["a"], "a", [], [["a", "a"]], ["p"]).__class__(
            states=("a",), initial="z", accepting=frozenset(), atoms=("p",), table=[[0, 0]]
        )
    with pytest.raises(SpecificationError, match=r"accepting states \['z'\] are not among"):
        DFA.from_transitions(["a"], "a", ["z"], [["a", "a"]], ["p"])
    with pytest.raises(SpecificationError, match=r"duplicate DFA state names: \['a'\]"):
        DFA.from_transitions(["a", "a"], "a", [], [["a", "a"], ["a", "a"]], ["p"])
    with pytest.raises(SpecificationError, match=r"shape \(n_states, 2\*\*n_atoms\) = \(1, 2\), got \(1, 4\)"):
        DFA.from_transitions(["a"], "a", [], np.zeros((1, 4), dtype=int), ["p"])


# ----------------------------------------------------------------------------- property tests
#
# Formulas are trees of tuples, rendered to text for the parser and evaluated here directly
# from the LTL semantics (bounded operators included, each by its own definition: no
# unfolding into X).  A word is a lasso u v^omega of letter masks.

ATOMS = ("a", "b", "c")


@cache
def _leaves(atoms=ATOMS):
    literals = [("atom", x) for x in atoms] + [("not", ("atom", x)) for x in atoms]
    return st.sampled_from(literals * 4 + [("true",), ("false",)])  # constants are rare


@cache
def propositional(depth, atoms=ATOMS):
    if depth == 0:
        return _leaves(atoms)
    sub = propositional(depth - 1, atoms)
    return st.one_of(
        _leaves(atoms),
        st.tuples(st.sampled_from(["and", "or"]), sub, sub),
        st.tuples(st.just("not"), sub),
    )


def formulas(depth):
    if depth == 0:
        return _leaves()
    sub = formulas(depth - 1)
    binary = st.tuples(st.sampled_from(["U", "and", "or", "U"]), sub, sub)
    unary = st.tuples(st.sampled_from(["X", "F"]), sub)
    # operators listed several times so that deep formulas are common (leaves end the recursion)
    return st.one_of(
        binary,
        unary,
        binary,
        st.tuples(st.just("not"), propositional(depth - 1)),
        _leaves(),
    )


# a bound: (lo, hi, prism) with 0 <= lo <= hi <= 3; prism: print lo = 0 as '<=hi'
bounds = st.tuples(st.integers(0, 3), st.integers(0, 3), st.booleans()).map(
    lambda t: (min(t[0], t[1]), max(t[0], t[1]), t[2])
)


@cache
def bounded_formulas(depth, atoms, *, unbounded=True):
    """Trees with ('Fb'|'Gb', lo, hi, prism, f) and ('Ub', lo, hi, prism, f, g) nodes."""
    if depth == 0:
        return _leaves(atoms)
    sub = bounded_formulas(depth - 1, atoms, unbounded=unbounded)
    unary_bounded = st.builds(
        lambda k, b, f: (k, *b, f), st.sampled_from(["Fb", "Gb"]), bounds, sub
    )
    until_bounded = st.builds(lambda b, f, g: ("Ub", *b, f, g), bounds, sub, sub)
    plain = [
        st.tuples(st.sampled_from(["and", "or"]), sub, sub),
        st.tuples(st.just("X"), sub),
        st.tuples(st.just("not"), propositional(depth - 1, atoms)),
    ]
    if unbounded:
        plain += [st.tuples(st.just("U"), sub, sub), st.tuples(st.just("F"), sub)]
    bounded = [unary_bounded, until_bounded] * 2  # listed twice: bounded nodes are common
    return st.one_of(*bounded, *plain, _leaves(atoms))


def _bound_text(lo, hi, prism):
    return f"<={hi}" if prism and lo == 0 else f"[{lo},{hi}]"


def render(tree):
    kind = tree[0]
    if kind == "atom":
        return tree[1]
    if kind in ("true", "false"):
        return kind
    if kind == "not":
        return f"!({render(tree[1])})"
    if kind in ("X", "F"):
        return f"{kind} ({render(tree[1])})"
    if kind in ("Fb", "Gb"):
        return f"{kind[0]}{_bound_text(*tree[1:4])} ({render(tree[4])})"
    if kind == "Ub":
        return f"({render(tree[4])}) U{_bound_text(*tree[1:4])} ({render(tree[5])})"
    op = {"and": "&", "or": "|", "U": "U"}[kind]
    return f"({render(tree[1])}) {op} ({render(tree[2])})"


def sat_on_lassos(tree, masks, succ, atoms=ATOMS):
    """Truth of ``tree`` at every position of lassos, shape ``masks.shape`` (batch, n).

    ``masks[..., i]`` is the letter at position i; ``succ[i]`` the next position.
    """
    masks = np.asarray(masks, dtype=np.int64)
    n = masks.shape[-1]
    ones = np.ones(masks.shape, dtype=bool)

    def sat(t):
        kind = t[0]
        if kind == "atom":
            return ((masks >> atoms.index(t[1])) & 1).astype(bool)
        if kind == "true":
            return ones.copy()
        if kind == "false":
            return ~ones
        if kind == "not":
            return ~sat(t[1])
        if kind == "and":
            return sat(t[1]) & sat(t[2])
        if kind == "or":
            return sat(t[1]) | sat(t[2])
        if kind == "X":
            return sat(t[1])[..., succ]
        if kind in ("Fb", "Gb", "Ub"):
            lo, hi = t[1], t[2]
            later = np.arange(n)  # later[i] = the position j steps after i
            if kind == "Ub":  # right at some i+j, lo <= j <= hi, left at i .. i+j-1
                left, right = sat(t[4]), sat(t[5])
                result, left_so_far = ~ones, ones.copy()
                for j in range(hi + 1):
                    if j >= lo:
                        result |= left_so_far & right[..., later]
                    left_so_far &= left[..., later]
                    later = succ[later]
                return result
            f = sat(t[4])
            result = ~ones if kind == "Fb" else ones.copy()
            for j in range(hi + 1):
                if j >= lo:
                    result = result | f[..., later] if kind == "Fb" else result & f[..., later]
                later = succ[later]
            return result
        left = ones if kind == "F" else sat(t[1])
        right = sat(t[-1])
        result = ~ones  # least fixed point of  right | (left & X result)
        for _ in range(n + 1):
            result = right | (left & result[..., succ])
        return result

    return sat(tree)


def lasso_successors(u, v):
    n = len(u) + len(v)
    return np.array([i + 1 if i + 1 < n else len(u) for i in range(n)])


def holds_on_lasso(tree, u, v, atoms=ATOMS):
    """LTL semantics at position 0 of u v^omega (letters: masks over ``atoms``)."""
    masks = np.array(list(u) + list(v), dtype=np.int64)
    return bool(sat_on_lassos(tree, masks, lasso_successors(u, v), atoms)[0])


def horizon(tree):
    """Last position (from 0) whose letter matters, for trees without unbounded F / U."""
    kind = tree[0]
    if kind in ("atom", "true", "false", "not"):
        return 0
    if kind == "X":
        return 1 + horizon(tree[1])
    if kind in ("and", "or"):
        return max(horizon(tree[1]), horizon(tree[2]))
    if kind in ("Fb", "Gb"):
        return tree[2] + horizon(tree[4])
    if kind == "Ub":
        return tree[2] + max(horizon(tree[4]), horizon(tree[5]))
    raise ValueError(f"{kind} is unbounded")


def is_bounded(tree):
    return tree[0] not in ("F", "U") and all(
        is_bounded(c) for c in tree[1:] if isinstance(c, tuple)
    )


def minimal_state_count(tree, atoms):
    """Number of residual languages of a bounded formula, by enumeration (Myhill-Nerode).

    The formula is decided by the first H = horizon + 1 letters, so the set of continuations
    z with ``w z |= formula`` is, for a prefix w of length l <= H, a truth table t_w over
    the next H - l letters; longer prefixes give ``t_{w[:H]}``.  Two prefixes have the same
    residual (in the language of words with a good prefix) iff their continuation sets are
    equal, i.e. iff their tables agree once padded to H letters by ignoring the extra ones.
    The minimal complete DFA has one state per distinct table.
    """
    n_letters, H = 2 ** len(atoms), horizon(tree) + 1
    words = np.array(list(product(range(n_letters), repeat=H)), dtype=np.int64).reshape(-1, H)
    masks = np.concatenate([words, np.zeros((len(words), 1), dtype=np.int64)], axis=1)
    truth = sat_on_lassos(tree, masks, lasso_successors(range(H), [0]), atoms)[:, 0]
    truth = truth.reshape((n_letters,) * H)
    tables = set()
    for length in range(H + 1):
        for w in product(range(n_letters), repeat=length):
            t = truth[w]
            padded = np.broadcast_to(t.reshape(t.shape + (1,) * length), (n_letters,) * H)
            tables.add(padded.tobytes())
    return len(tables)


def dfa_verdict_on_lasso(dfa, u, v):
    # the loop-entry states repeat within n_states rounds of v
    return dfa.accepts(list(u) + list(v) * (dfa.n_states + 1))


def avoiding_states(dfa):
    """States with an infinite path that never visits an accepting state (greatest fixed point)."""
    avoid = ~dfa.accepting_mask
    while True:
        shrunk = avoid & avoid[dfa.table].any(axis=1)
        if (shrunk == avoid).all():
            return avoid
        avoid = shrunk


def lasso_staying_in(dfa, start, allowed):
    """A lasso (u, v) of letters whose run from ``start`` stays in ``allowed`` forever."""
    path, letters, q = [start], [], start
    while True:
        mask = next(m for m in range(dfa.n_letters) if allowed[dfa.table[q, m]])
        q = int(dfa.table[q, mask])
        letters.append(mask)
        if q in path:
            j = path.index(q)
            return letters[:j], letters[j:]
        path.append(q)


def lasso_reaching_acceptance(dfa, start):
    """A lasso (u, v) whose run from ``start`` reaches an accepting state, or None."""
    frontier, seen = [(start, [])], {start}
    while frontier:
        q, letters = frontier.pop(0)
        if dfa.accepting_mask[q]:
            return letters, [0]
        for m in range(dfa.n_letters):
            t = int(dfa.table[q, m])
            if t not in seen:
                seen.add(t)
                frontier.append((t, letters + [m]))
    return None


def states_are_pairwise_distinguishable(dfa):
    """Product reachability: every pair of distinct states differs on some word."""
    acc = dfa.accepting_mask
    for i in range(dfa.n_states):
        for j in range(i + 1, dfa.n_states):
            seen, frontier, distinguished = {(i, j)}, [(i, j)], False
            while frontier and not distinguished:
                a, b = frontier.pop()
                if acc[a] != acc[b]:
                    distinguished = True
                    break
                for m in range(dfa.n_letters):
                    pair = (int(dfa.table[a, m]), int(dfa.table[b, m]))
                    if pair not in seen:
                        seen.add(pair)
                        frontier.append(pair)
            if not distinguished:
                return False
    return True


def all_states_reachable(dfa):
    seen, frontier = {dfa.initial_index}, [dfa.initial_index]
    while frontier:
        q = frontier.pop()
        for t in dfa.table[q]:
            if int(t) not in seen:
                seen.add(int(t))
                frontier.append(int(t))
    return len(seen) == dfa.n_states


def check_dfa_against_semantics(tree, words, atoms=ATOMS):
    """Structure, minimality, language on lassos and early decision of the formula's DFA."""
    dfa = scltl_to_dfa(render(tree), atoms=atoms)
    table = dfa.table

    # structure: accepting and trap states absorb, at most one of each, minimal
    assert len(dfa.accepting) <= 1 and len(dfa.traps) <= 1
    for mask_name in ("accepting_mask", "trap_mask"):
        for q in np.flatnonzero(getattr(dfa, mask_name)):
            assert (table[q] == q).all()
    assert states_are_pairwise_distinguishable(dfa) and all_states_reachable(dfa)

    def holds(u, v):
        return holds_on_lasso(tree, u, v, atoms)

    # language: verdict on u v^omega equals the LTL semantics
    for u, v in words:
        assert dfa_verdict_on_lasso(dfa, u, v) == holds(u, v), (render(tree), u, v)

    # early decision: after each prefix, accepting iff every continuation satisfies the formula
    avoid = avoiding_states(dfa)
    u, v = words[0]
    probe = list(u) + list(v) * 2
    for cut in range(len(probe) + 1):
        prefix = probe[:cut]
        q = dfa.index(dfa.run(prefix)[-1])
        if dfa.accepting_mask[q]:
            for cu, cv in words:  # good prefix: the tested continuations all satisfy
                assert holds(prefix + cu, cv)
            continue
        # not accepting: some continuation must violate the formula (else it is decided)
        assert avoid[q], f"{render(tree)}: prefix {prefix} is good but its state is not accepting"
        cu, cv = lasso_staying_in(dfa, q, avoid)
        assert not holds(prefix + cu, cv)
        witness = lasso_reaching_acceptance(dfa, q)
        if dfa.trap_mask[q]:
            assert witness is None
            for cu, cv in words:
                assert not holds(prefix + cu, cv)
        else:
            assert witness is not None
            assert holds(prefix + witness[0], witness[1])
    return dfa


@cache
def lassos_over(n_atoms):
    letter = st.integers(0, 2**n_atoms - 1)
    return st.tuples(st.lists(letter, max_size=4), st.lists(letter, min_size=1, max_size=4))


lassos = lassos_over(len(ATOMS))


@settings(max_examples=500, deadline=None)
@given(tree=formulas(4), words=st.lists(lassos, min_size=1, max_size=4))
def test_dfa_agrees_with_ltl_semantics_and_decides_early(tree, words):
    check_dfa_against_semantics(tree, words)


@st.composite
def bounded_cases(draw):
    atoms = draw(st.sampled_from([ATOMS[:2], ATOMS]))
    tree = draw(bounded_formulas(3, atoms))
    words = draw(st.lists(lassos_over(len(atoms)), min_size=1, max_size=4))
    return atoms, tree, words


@settings(max_examples=400, deadline=None)
@given(case=bounded_cases())
def test_bounded_operators_agree_with_their_semantics_and_decide_early(case):
    atoms, tree, words = case
    dfa = check_dfa_against_semantics(tree, words, atoms)
    if is_bounded(tree):
        # decided after H = horizon + 1 letters, whatever follows
        H = horizon(tree) + 1
        for u, v in words:
            word = (list(u) + list(v) * H)[:H]
            q = dfa.index(dfa.run(word)[-1])
            assert dfa.accepting_mask[q] or dfa.trap_mask[q], (render(tree), word)
            verdict = holds_on_lasso(tree, word, [0], atoms)
            assert verdict == holds_on_lasso(tree, word, [2 ** len(atoms) - 1], atoms)
            assert dfa.accepts(word) == verdict


@settings(max_examples=150, deadline=None)
@given(tree=bounded_formulas(3, ("a", "b"), unbounded=False))
def test_bounded_dfa_has_the_brute_force_minimal_size(tree):
    assume(4 ** (horizon(tree) + 1) <= 1024)
    dfa = scltl_to_dfa(render(tree), atoms=("a", "b"))
    assert dfa.n_states == minimal_state_count(tree, ("a", "b")), render(tree)


@settings(max_examples=200, deadline=None)
@given(case=bounded_cases())
def test_native_bounded_progression_equals_the_unfolded_formula(case):
    # two routes to the same language: progression of the bounded nodes, and plain X after
    # expand_bounded; minimal DFAs numbered breadth-first must coincide table for table
    atoms, tree, _ = case
    native = scltl_to_dfa(render(tree), atoms=atoms)
    unfolded = scltl_to_dfa(expand_bounded(parse_scltl(render(tree))), atoms=atoms)
    assert np.array_equal(native.table, unfolded.table)
    assert native.accepting == unfolded.accepting


# ----------------------------------------------------------------------------- bounded operators


SAFE, TARGET = ("safe",), ("safe", "target")


def run_of(dfa, letters):
    return [dfa.index(q) for q in dfa.run(letters)]


@pytest.mark.parametrize(
    "text, tree, atoms",
    [
        ("G<=6 safe", ("Gb", 0, 6, True, ("atom", "safe")), SAFE),
        ("F<=3 safe", ("Fb", 0, 3, True, ("atom", "safe")), SAFE),
        ("X G<=5 safe", ("X", ("Gb", 0, 5, True, ("atom", "safe"))), SAFE),
        ("F[2,4] safe", ("Fb", 2, 4, False, ("atom", "safe")), SAFE),
        ("safe U<=3 target", ("Ub", 0, 3, True, ("atom", "safe"), ("atom", "target")), TARGET),
        ("safe U[1,3] target", ("Ub", 1, 3, False, ("atom", "safe"), ("atom", "target")), TARGET),
        ("G[1,3] safe & F<=2 target",
         ("and", ("Gb", 1, 3, False, ("atom", "safe")), ("Fb", 0, 2, True, ("atom", "target"))),
         TARGET),
        ("G<=4 safe & X X X X X target",
         ("and", ("Gb", 0, 4, True, ("atom", "safe")),
          ("X", ("X", ("X", ("X", ("X", ("atom", "target"))))))), TARGET),
        ("G<=2 F<=1 safe", ("Gb", 0, 2, True, ("Fb", 0, 1, True, ("atom", "safe"))), SAFE),
    ],
)
def test_bounded_dfa_sizes_equal_the_brute_force_minimum(text, tree, atoms):
    assert parse_scltl(text) == parse_scltl(render(tree))
    dfa = scltl_to_dfa(text, atoms=atoms)
    assert dfa.n_states == minimal_state_count(tree, atoms)
    assert states_are_pairwise_distinguishable(dfa)


def test_bounded_always_counts_positions_zero_to_k():
    # G<=6 safe: safe at y_0, ..., y_6 (7 positions, 6 steps): 7 live states + accept + trap
    dfa = scltl_to_dfa("G<=6 safe")
    assert dfa.n_states == 9 and len(dfa.live_indices) == 7
    assert len(dfa.accepting) == 1 and len(dfa.traps) == 1
    safe, unsafe = {"safe"}, set()
    assert not dfa.accepts([safe] * 6) and dfa.accepts([safe] * 7)
    assert dfa.run([safe] * 7)[-1] in dfa.accepting  # decided after the 7th letter, y_6
    # the first letter read is the label of y_0: unsafe there is fatal at once
    assert dfa.step(dfa.initial, unsafe) in dfa.traps
    assert dfa.run([safe] * 6 + [unsafe])[-1] in dfa.traps
    assert dfa.describe(dfa.initial) == "G<=6 safe"
    assert [dfa.describe(q) for q in dfa.run([safe] * 3)] == [
        "G<=6 safe", "G<=5 safe", "G<=4 safe", "G<=3 safe"
    ]
    # X G<=5 safe (= G[1,6] safe) ignores y_0: safe at t = 1..6
    later = scltl_to_dfa("X G<=5 safe")
    assert later.accepts([unsafe] + [safe] * 6) and not later.accepts([unsafe] + [safe] * 5)
    assert np.array_equal(later.table, scltl_to_dfa("G[1,6] safe").table)


def test_prism_bounds_count_positions_zero_to_k():
    f3 = scltl_to_dfa("F<=3 p")
    assert f3.accepts(word("", "", "", "p")) and not f3.accepts(word("", "", "", "", "p"))
    assert f3.run(word("", "", "", ""))[-1] in f3.traps
    until = scltl_to_dfa("p U<=2 q")
    assert until.accepts(word("p", "p", "q")) and until.accepts(word("q"))
    assert not until.accepts(word("p", "p", "p", "q")) and not until.accepts(word("p", "", "q"))
    window = scltl_to_dfa("F[2,3] p")
    assert not window.accepts(word("p", "p")) and window.accepts(word("", "", "p"))
    assert window.accepts(word("", "", "", "p")) and not window.accepts(word("", "", "", "", "p"))
    late_until = scltl_to_dfa("p U[1,2] q")  # q at position 1 or 2, p before it (from 0)
    assert not late_until.accepts(word("q")) and late_until.accepts(word("p", "q"))
    assert not late_until.accepts(word("", "q")) and late_until.accepts(word("p q", "p", "q"))


def test_integrator_chain_reach_avoid_tube():
    # SReachTools' reach-avoid tube T_0..T_4 = safe, T_5 = target, written two ways
    dfa = scltl_to_dfa("G<=4 safe & X X X X X target", atoms=("safe", "target"))
    same = scltl_to_dfa("G<=4 safe & F[5,5] target", atoms=("safe", "target"))
    assert np.array_equal(dfa.table, same.table)
    st_ = {"safe", "target"}
    assert dfa.accepts([{"safe"}] * 5 + [st_]) and dfa.accepts([{"safe"}] * 5 + [{"target"}])
    assert not dfa.accepts([{"safe"}] * 4 + [st_, {"safe"}])  # target at t = 4 only
    assert not dfa.accepts([{"safe"}] * 3 + [set(), {"safe"}, st_])  # unsafe at t = 3
    assert dfa.n_states == 5 + 1 + 2  # waiting at t = 0..4, the target test at t = 5, acc, trap


def test_large_bounds_stay_linear():
    dfa = scltl_to_dfa("G<=200 safe")
    assert dfa.n_states == 203 and len(dfa.live_indices) == 201
    assert dfa.accepts([{"safe"}] * 201) and not dfa.accepts([{"safe"}] * 200)

def test_direct_construction_checks_traps_and_survives_pickling():
    import pickle

    dfa = DFA(states=("a", "b"), initial="a", accepting=frozenset({"b"}), atoms=("p",),
              table=[[0, 1], [1, 1]])
    assert dfa.traps == frozenset() and dfa.labels == ("a", "b")
    with pytest.raises(SpecificationError, match=r"traps \['a'\] differ"):
        DFA(states=("a", "b"), initial="a", accepting=frozenset({"b"}), atoms=("p",),
            table=[[0, 1], [1, 1]], traps=frozenset({"a"}))
    with pytest.raises(SpecificationError, match=r"entry \(0, 1\) = 5 is not a state index"):
        DFA(states=("a", "b"), initial="a", accepting=frozenset(), atoms=("p",),
            table=[[0, 5], [1, 1]])
    pd = scltl_to_dfa(PD)
    copy = pickle.loads(pickle.dumps(pd))
    assert np.array_equal(copy.table, pd.table) and not copy.table.flags.writeable
    assert copy.labels == pd.labels and copy.step("q0", {"p1"}) == "q1"

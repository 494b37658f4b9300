"""scLTL -> DFA: known automata, the DFA type, and a property test against LTL semantics.

The property test evaluates random formulas on ultimately periodic words ``u v^omega`` with an
evaluator written here from the LTL semantics (independent of the progression used by
``scltl_to_dfa``), and checks that the DFA decides as early as possible: after every finite
prefix the DFA is accepting iff the prefix is good (every continuation satisfies the formula).
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stochsynth.errors import NotCoSafeError, ScLTLSyntaxError, SpecificationError
from stochsynth.spec import DFA, UnknownAtomError, parse_scltl, scltl_to_dfa

PD = "!p4 U (p1 & (!(p4 | p2) U p3))"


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


# ----------------------------------------------------------------------------- property test

ATOMS = ("a", "b", "c")


def _leaves():
    literals = [("atom", x) for x in ATOMS] + [("not", ("atom", x)) for x in ATOMS]
    return st.sampled_from(literals * 4 + [("true",), ("false",)])  # constants are rare


def propositional(depth):
    if depth == 0:
        return _leaves()
    sub = propositional(depth - 1)
    return st.one_of(
        _leaves(),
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
    op = {"and": "&", "or": "|", "U": "U"}[kind]
    return f"({render(tree[1])}) {op} ({render(tree[2])})"


def holds_on_lasso(tree, u, v):
    """LTL semantics at position 0 of u v^omega (letters: masks over ATOMS)."""
    letters = list(u) + list(v)
    n = len(letters)
    succ = np.array([i + 1 if i + 1 < n else len(u) for i in range(n)])
    masks = np.array(letters, dtype=np.int64)

    def sat(t):
        kind = t[0]
        if kind == "atom":
            return ((masks >> ATOMS.index(t[1])) & 1).astype(bool)
        if kind == "true":
            return np.ones(n, dtype=bool)
        if kind == "false":
            return np.zeros(n, dtype=bool)
        if kind == "not":
            return ~sat(t[1])
        if kind == "and":
            return sat(t[1]) & sat(t[2])
        if kind == "or":
            return sat(t[1]) | sat(t[2])
        if kind == "X":
            return sat(t[1])[succ]
        left = np.ones(n, dtype=bool) if kind == "F" else sat(t[1])
        right = sat(t[-1])
        result = np.zeros(n, dtype=bool)  # least fixed point of  right | (left & X result)
        for _ in range(n + 1):
            result = right | (left & result[succ])
        return result

    return bool(sat(tree)[0])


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


letters = st.integers(0, 2 ** len(ATOMS) - 1)
lassos = st.tuples(st.lists(letters, max_size=4), st.lists(letters, min_size=1, max_size=4))


@settings(max_examples=500, deadline=None)
@given(tree=formulas(4), words=st.lists(lassos, min_size=1, max_size=4))
def test_dfa_agrees_with_ltl_semantics_and_decides_early(tree, words):
    dfa = scltl_to_dfa(render(tree), atoms=ATOMS)
    table = dfa.table

    # structure: accepting and trap states absorb, at most one of each, minimal
    assert len(dfa.accepting) <= 1 and len(dfa.traps) <= 1
    for mask_name in ("accepting_mask", "trap_mask"):
        for q in np.flatnonzero(getattr(dfa, mask_name)):
            assert (table[q] == q).all()
    assert states_are_pairwise_distinguishable(dfa)

    # language: verdict on u v^omega equals the LTL semantics
    for u, v in words:
        assert dfa_verdict_on_lasso(dfa, u, v) == holds_on_lasso(tree, u, v), (render(tree), u, v)

    # early decision: after each prefix, accepting iff every continuation satisfies the formula
    avoid = avoiding_states(dfa)
    u, v = words[0]
    probe = list(u) + list(v) * 2
    for cut in range(len(probe) + 1):
        prefix = probe[:cut]
        q = dfa.index(dfa.run(prefix)[-1])
        if dfa.accepting_mask[q]:
            for cu, cv in words:  # good prefix: the tested continuations all satisfy
                assert holds_on_lasso(tree, prefix + cu, cv)
            continue
        # not accepting: some continuation must violate the formula (else it is decided)
        assert avoid[q], f"{render(tree)}: prefix {prefix} is good but its state is not accepting"
        cu, cv = lasso_staying_in(dfa, q, avoid)
        assert not holds_on_lasso(tree, prefix + cu, cv)
        witness = lasso_reaching_acceptance(dfa, q)
        if dfa.trap_mask[q]:
            assert witness is None
            for cu, cv in words:
                assert not holds_on_lasso(tree, prefix + cu, cv)
        else:
            assert witness is not None
            assert holds_on_lasso(tree, prefix + witness[0], witness[1])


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

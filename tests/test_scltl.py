"""Parser of scLTL formulas: precedence, negation normal form, every error."""

import pytest

from stochsynth.errors import NotCoSafeError, ScLTLSyntaxError, SpecificationError
from stochsynth.model import BoxRegion, RegionSet
from stochsynth.spec import (
    FALSE,
    TRUE,
    And,
    Atom,
    Eventually,
    Next,
    Not,
    Or,
    UnknownAtomError,
    Until,
    is_propositional,
    negate,
    parse_scltl,
)

p, q, r = Atom("p"), Atom("q"), Atom("r")


@pytest.mark.parametrize(
    "text, expected",
    [
        ("p", p),
        ("true", TRUE),
        ("false", FALSE),
        ("!p", Not(p)),
        ("p & q | r", Or(And(p, q), r)),
        ("p | q & r", Or(p, And(q, r))),
        ("p U q U r", Until(p, Until(q, r))),
        ("(p U q) U r", Until(Until(p, q), r)),
        ("!p U q & r", And(Until(Not(p), q), r)),
        ("p & q U r", And(p, Until(q, r))),
        ("X p U q", Until(Next(p), q)),
        ("F p & X X q", And(Eventually(p), Next(Next(q)))),
        ("X(p)", Next(p)),
        ("p & q & r", And(And(p, q), r)),
        ("  p\t|\nq ", Or(p, q)),
        ("Xp", Atom("Xp")),  # an operator letter glued to a name is an atom name
        ("p_1 & _x9", And(Atom("p_1"), Atom("_x9"))),
    ],
)
def test_precedence_and_associativity(text, expected):
    assert parse_scltl(text) == expected


def test_negation_is_pushed_inward_by_de_morgan():
    assert parse_scltl("!(p4 | p2)") == And(Not(Atom("p4")), Not(Atom("p2")))
    assert parse_scltl("!(p & !q)") == Or(Not(p), q)
    assert parse_scltl("!!p") == p
    assert parse_scltl("!true") == FALSE
    assert parse_scltl("!(p | (q & false))") == And(Not(p), Or(Not(q), TRUE))


def test_package_delivery_formula_parses_to_nnf():
    f = parse_scltl("!p4 U (p1 & (!(p4 | p2) U p3))")
    p1, p2, p3, p4 = (Atom(f"p{i}") for i in (1, 2, 3, 4))
    assert f == Until(Not(p4), And(p1, Until(And(Not(p4), Not(p2)), p3)))
    assert f.atoms() == {"p1", "p2", "p3", "p4"}


@pytest.mark.parametrize(
    "text",
    ["!p4 U (p1 & (!(p4 | p2) U p3))", "X (p U true)", "p U q U r", "(p U q) U r",
     "F !(a & !b) | X false", "p & (q & r)", "(p | q) & r", "X (p & q)", "!p & !q"],
)
def test_str_round_trips(text):
    f = parse_scltl(text)
    assert parse_scltl(str(f)) == f


def test_formulas_are_hashable_and_immutable():
    a, b = parse_scltl("p U (q & r)"), parse_scltl("p U (q & r)")
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    with pytest.raises(AttributeError):
        a.left = q


def test_not_only_wraps_atoms():
    with pytest.raises(SpecificationError, match="Not must wrap an Atom"):
        Not(And(p, q))


def test_is_propositional_and_negate():
    assert is_propositional(parse_scltl("p & !q | true"))
    assert not is_propositional(parse_scltl("p & X q"))
    assert negate(parse_scltl("p & !q")) == Or(Not(p), q)
    with pytest.raises(NotCoSafeError, match="temporal operator F"):
        negate(parse_scltl("F p"))


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "text, position, expected_part",
    [
        ("", 0, "an atomic proposition"),
        ("p &", 3, "an atomic proposition"),
        ("(p", 2, "')'"),
        ("p q", 2, "end of the formula"),
        ("p )", 2, "end of the formula"),
        ("p $ q", 2, "an atomic proposition, 'true'"),
        ("& p", 0, "an atomic proposition"),
        ("p U", 3, "an atomic proposition"),
        ("X", 1, "an atomic proposition"),
        ("()", 1, "an atomic proposition"),
        ("p - q", 2, "an atomic proposition"),
        ("p < q", 2, "an atomic proposition"),
    ],
)
def test_syntax_errors_report_position_and_expected(text, position, expected_part):
    with pytest.raises(ScLTLSyntaxError, match=rf"at position {position}: expected") as info:
        parse_scltl(text)
    err = info.value
    assert err.position == position
    assert expected_part in err.expected
    assert err.formula == text
    assert isinstance(err, SpecificationError) and isinstance(err, ValueError)


def test_syntax_error_message_names_the_unexpected_token():
    with pytest.raises(ScLTLSyntaxError, match=r"unexpected 'q' at position 6"):
        parse_scltl("p & q q")
    with pytest.raises(ScLTLSyntaxError, match=r"unexpected end of formula at position 6"):
        parse_scltl("(p & q")
    with pytest.raises(ScLTLSyntaxError, match=r"unexpected character '\$'"):
        parse_scltl("$")


@pytest.mark.parametrize(
    "text, operator, position",
    [
        ("G p", r"G \(always\)", 0),
        ("p R q", r"R \(release\)", 2),
        ("p W q", r"W \(weak until\)", 2),
        ("p -> q", r"-> \(implication\)", 2),
        ("p <-> q", r"<-> \(equivalence\)", 2),
        ("!(X p)", r"X \(next\)", 2),
        ("!(p U q)", r"U \(until\)", 4),
        ("!F p", r"F \(eventually\)", 1),
        ("q & !(p | X r)", r"X \(next\)", 10),
    ],
)
def test_not_co_safe_operators_are_rejected(text, operator, position):
    with pytest.raises(
        NotCoSafeError,
        match=rf"outside scLTL \(syntactically co-safe LTL\).*{operator} at position {position}",
    ):
        parse_scltl(text)


def test_negated_temporal_operator_message_names_the_negation():
    with pytest.raises(NotCoSafeError, match=r"negation '!' at position 0 applies to the temporal"):
        parse_scltl("!(p U q)")


def test_unknown_atom_is_named_with_the_known_atoms():
    with pytest.raises(
        UnknownAtomError,
        match=r"unknown atomic proposition 'p5' at position 5.*known atoms are \['p1', 'p2'\]",
    ):
        parse_scltl("p1 U p5", atoms=["p1", "p2"])
    assert issubclass(UnknownAtomError, SpecificationError)


def test_atoms_may_come_from_a_region_set():
    regions = RegionSet([BoxRegion("p1", [0, 0], [1, 1]), BoxRegion("p2", [2, 2], [3, 3])])
    assert parse_scltl("p1 U p2", atoms=regions) == Until(Atom("p1"), Atom("p2"))
    with pytest.raises(UnknownAtomError, match=r"'p3'.*\['p1', 'p2'\]"):
        parse_scltl("F p3", atoms=regions)


def test_formula_object_is_checked_against_atoms():
    with pytest.raises(UnknownAtomError, match="unknown atomic proposition 'r'"):
        parse_scltl(Until(p, r), atoms=["p"])


def test_non_string_input_is_rejected():
    with pytest.raises(SpecificationError, match="must be a str, got int"):
        parse_scltl(3)

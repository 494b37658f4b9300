"""Expressions of nonlinear dynamics: the safe parser, evaluation, derivatives and enclosures.

References: closed forms written in the test (numpy), dense random samples of each box, and the
second-order Taylor remainder of Van der Pol in closed form (issue 22).
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stochsynth import InvalidValueError, NonlinearStochasticSystem, ShapeError
from stochsynth.model._expressions import parse_expression
from stochsynth.model._intervals import Interval

VDP = ["x1 + 0.1*x2", "x2 + 0.1*(-x1 + (1 - x1^2)*x2) + u1"]
BOX = ([-3.0, -3.0], [3.0, 3.0])


def vdp(**kw):
    return NonlinearStochasticSystem(VDP, np.sqrt(0.2) * np.eye(2), states=BOX, inputs=([-1.0], [1.0]), **kw)


@pytest.mark.parametrize("text, token, position", [
    ("x1 + foo", "'foo'", 6),
    ("x1 +* 2", "'*'", 5),
    ("sinh(x1)", "'sinh'", 1),
    ("x1 + 3 $", "'$'", 8),
    ("(x1 + 2", "expected ')'", None),
    ("x1 x2", "'x2'", 4),
    ("x3 + x1", "'x3'", 1),
])
def test_a_bad_expression_names_itself_and_the_offending_token(text, token, position):
    with pytest.raises(InvalidValueError) as err:
        parse_expression(text, n=2, m=1, where="f[1]")
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"f[1] = {text!r}: ")
    assert token in message
    if position is not None:
        assert f"at position {position}" in message


def test_exponents_must_be_constants_and_parameters_are_names():
    with pytest.raises(InvalidValueError, match="exponent x2 must be a constant"):
        parse_expression("x1^x2", n=2, m=0)
    e = parse_expression("mu*x1^(k + 1)", n=1, m=0, parameters={"mu": 0.5, "k": 2})
    assert float(e.evaluate({"x1": np.asarray(2.0)})) == pytest.approx(0.5 * 8.0)
    for bad, message in [({"x1": 1.0}, "reserved"), ({"sin": 1.0}, "reserved"), ({"a": "b"}, "must be a number"),
                         ({"a": float("nan")}, "finite")]:
        with pytest.raises(InvalidValueError, match=message):
            parse_expression("x1", n=1, m=0, parameters=bad)


def test_evaluation_matches_numpy_closed_forms():
    rng = np.random.default_rng(0)
    x = rng.uniform(0.1, 2.0, (100, 2))
    u = rng.uniform(-1, 1, (100, 1))
    text = "sin(x1)*exp(-x2) + sqrt(x1)/x2 - abs(u1)^3 + tanh(x1 - x2) + cos(pi*x1)"
    e = parse_expression(text, n=2, m=1)
    env = {"x1": x[:, 0], "x2": x[:, 1], "u1": u[:, 0]}
    expected = (np.sin(x[:, 0]) * np.exp(-x[:, 1]) + np.sqrt(x[:, 0]) / x[:, 1] - np.abs(u[:, 0]) ** 3
                + np.tanh(x[:, 0] - x[:, 1]) + np.cos(np.pi * x[:, 0]))
    np.testing.assert_allclose(e.evaluate(env), expected, rtol=1e-14)
    with pytest.raises(InvalidValueError, match="exponent x2 must be a constant"):
        parse_expression("2**x2", n=2, m=1)


def test_derivatives_match_finite_differences():
    e = parse_expression("sin(x1*x2) + x1^3/x2 + exp(tanh(x1)) - sqrt(x2) + abs(x1 - 0.3)", n=2, m=0)
    rng = np.random.default_rng(1)
    x = rng.uniform(0.5, 2.0, (50, 2))
    h = 1e-6
    for k, name in enumerate(["x1", "x2"]):
        d = e.derivative(name)
        step = np.zeros(2)
        step[k] = h
        env = {"x1": x[:, 0], "x2": x[:, 1]}
        plus = e.evaluate({"x1": x[:, 0] + step[0], "x2": x[:, 1] + step[1]})
        minus = e.evaluate({"x1": x[:, 0] - step[0], "x2": x[:, 1] - step[1]})
        np.testing.assert_allclose(d.evaluate(env), (plus - minus) / (2 * h), rtol=1e-5, atol=1e-6)


FUNCTIONS = ["sin(3*x1) + cos(x2*x1)", "exp(x1 - x2^2)", "tanh(4*x1)*x2", "sqrt(x1^2 + 1)/(x2^2 + 2)",
             "abs(x1 - x2)^3 - x1^5", "x1*x2/(3 + x1^2) + (x2 - 1)^-2", "(x1^2 + 0.5)^0.5 * x2^4"]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, len(FUNCTIONS) - 1), st.floats(-2.5, 2.5), st.floats(-2.5, 2.5),
       st.floats(1e-6, 1.0), st.floats(1e-6, 1.0))
def test_interval_enclosures_contain_every_sample_of_the_box(which, c1, c2, r1, r2):
    e = parse_expression(FUNCTIONS[which], n=2, m=0)
    lo, hi = np.array([c1 - r1, c2 - r2]), np.array([c1 + r1, c2 + r2])
    if which == 5 and lo[1] <= 1.0 <= hi[1]:  # (x2 - 1)^-2 is unbounded there: refused, not enclosed
        with pytest.raises(InvalidValueError, match="may be 0"):
            e.enclose({"x1": Interval(lo[:1], hi[:1]), "x2": Interval(lo[1:], hi[1:])})
        return
    box = e.enclose({"x1": Interval(np.asarray(lo[0]), np.asarray(hi[0])),
                     "x2": Interval(np.asarray(lo[1]), np.asarray(hi[1]))})
    rng = np.random.default_rng(abs(hash((which, c1, c2))) % 2**32)
    pts = lo + rng.uniform(0, 1, (2000, 2)) * (hi - lo)
    pts = np.vstack([pts, [lo, hi, [lo[0], hi[1]], [hi[0], lo[1]]]])
    vals = e.evaluate({"x1": pts[:, 0], "x2": pts[:, 1]})
    ulps = 8 * np.spacing(np.abs(vals) + 1.0)  # the float evaluation itself may round past the exact map
    assert np.all(vals >= box.lo - ulps) and np.all(vals <= box.hi + ulps)


def test_sin_and_cos_enclosures_reach_their_extrema_inside_the_interval():
    x = Interval(np.array([1.5, 3.0, -0.1, 4.0]), np.array([1.7, 3.3, 0.1, 4.0 + 7.0]))
    s, c = x.sin(), x.cos()
    assert s.hi[0] == 1.0 and s.lo[3] == -1.0 and s.hi[3] == 1.0  # pi/2 inside; a whole period
    assert c.lo[1] == -1.0 and c.hi[2] == 1.0  # pi and 0 inside
    assert s.lo[2] <= np.sin(-0.1) and s.hi[2] >= np.sin(0.1)


def test_vdp_enclosure_contains_samples_and_its_remainder_is_the_closed_form():
    """Issue 22: |e2| <= 0.1 (|c2| r1^2 + 2 |c1| r1 r2 + r1^2 r2) for the first-order Taylor
    expansion at the centre; the tool's Lagrange form may add 0.2 r1^2 r2 (|x1| <= |c1| + r1 and
    |x2| <= |c2| + r2 in its interval Hessian) and nothing else."""
    s = vdp()
    rng = np.random.default_rng(0)
    c = rng.uniform(-3, 3, (500, 2))
    r = rng.uniform(0.001, 0.2, (500, 2))
    u = rng.uniform(-1, 1, (500, 1))
    lo, hi = s.enclose(c - r, c + r, u)
    x = c[:, None, :] + rng.uniform(-1, 1, (500, 400, 2)) * r[:, None, :]
    fx = s.mean_next(x, np.broadcast_to(u[:, None, :], (500, 400, 1)))
    assert np.all(fx >= lo[:, None, :]) and np.all(fx <= hi[:, None, :])
    fc = s.mean_next(c, u)
    J = np.stack([0.1 * (-1 - 2 * c[:, 0] * c[:, 1]), 1 + 0.1 * (1 - c[:, 0] ** 2)], axis=-1)
    linear = np.sum(np.abs(J) * r, axis=-1)
    closed = 0.1 * (np.abs(c[:, 1]) * r[:, 0] ** 2 + 2 * np.abs(c[:, 0]) * r[:, 0] * r[:, 1] + r[:, 0] ** 2 * r[:, 1])
    excess = 0.2 * r[:, 0] ** 2 * r[:, 1]
    upper = hi[:, 1] - fc[:, 1] - linear
    lower = fc[:, 1] - lo[:, 1] - linear
    assert np.all(np.maximum(upper, lower) <= closed + excess + 1e-12)
    # the first row is linear: its enclosure is exact up to rounding
    np.testing.assert_allclose(hi[:, 0] - lo[:, 0], 2 * (r[:, 0] + 0.1 * r[:, 1]), rtol=1e-12)
    # and tight: the sampled range reaches most of the enclosure
    sampled = fx[..., 1].max(axis=1) - fx[..., 1].min(axis=1)
    assert np.median(sampled / (hi[:, 1] - lo[:, 1])) > 0.9


def test_an_unbounded_map_and_a_function_without_enclosure_are_refused():
    s = NonlinearStochasticSystem(["x1 + 1/x2", "x2"], np.eye(2), states=BOX, inputs=([-1.0], [1.0]))
    with pytest.raises(InvalidValueError, match=r"divisor x2 may be 0 on a cell") as err:
        s.enclose(np.array([[0.0, -0.5]]), np.array([[1.0, 0.5]]), np.zeros((1, 1)))
    assert "\n" not in str(err.value)
    f = NonlinearStochasticSystem(lambda x, u: x + u, np.eye(2), states=BOX, inputs=([-1.0, -1.0], [1.0, 1.0]))
    with pytest.raises(InvalidValueError, match="cannot certify"):
        f.enclose(np.zeros((1, 2)), np.ones((1, 2)), np.zeros((1, 2)))
    with pytest.raises(ShapeError, match="f has 1 expressions"):
        NonlinearStochasticSystem(["x1"], np.eye(2), states=BOX, inputs=([-1.0], [1.0]))
    with pytest.raises(InvalidValueError, match="f\\[2\\] = 'x2 \\+ y'"):
        NonlinearStochasticSystem(["x1", "x2 + y"], np.eye(2), states=BOX, inputs=([-1.0], [1.0]))


def test_a_linear_model_written_as_expressions_is_the_same_map():
    from stochsynth import load_case

    lin = load_case("bas4d").system
    nl = NonlinearStochasticSystem.from_linear(lin)
    rng = np.random.default_rng(2)
    x = rng.uniform(lin.states.lower, lin.states.upper, (200, lin.n))
    u = rng.uniform(lin.inputs.lower, lin.inputs.upper, (200, lin.m))
    np.testing.assert_allclose(nl.mean_next(x, u), lin.mean_next(x, u), rtol=1e-13, atol=1e-12)
    lo, hi = nl.enclose(x - 0.01, x + 0.01, u)
    spread = np.abs(lin.A) @ np.full(lin.n, 0.01)
    np.testing.assert_allclose(hi - lo, np.broadcast_to(2 * spread, lo.shape), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("text, lo, hi", [
    ("abs(x1) - x1", -0.3, 0.5),               # the kink inside the cell: Taylor's theorem does not apply
    ("0.5*(abs(x1 + 1) - abs(x1 - 1))", 0.9, 1.2),
    ("abs(x1)", -0.1, 0.1),
    ("sqrt(x1 + 0.05) + x1^1.5*0", 0.0, 0.2),   # sqrt's argument reaches its domain's edge
])
def test_non_smooth_points_of_a_cell_fall_back_to_the_natural_extension(text, lo, hi):
    s = NonlinearStochasticSystem([text], [[0.1]], states=([-2.0], [2.0]), inputs=([-1.0], [1.0]))
    enc_lo, enc_hi = s.enclose(np.array([[lo]]), np.array([[hi]]), np.zeros((1, 1)))
    x = np.linspace(lo, hi, 10001)[:, None]
    fx = s.mean_next(x, np.zeros((x.shape[0], 1)))
    assert np.all(fx >= enc_lo[0]) and np.all(fx <= enc_hi[0])


def test_decimal_literals_are_enclosed_and_integers_exact():
    for text, value in [("1.00000000000000001", "1.00000000000000001"), ("0.1", "0.1"), ("1e-400", "1e-400")]:
        box = parse_expression(text, n=1, m=0).enclose({})
        from decimal import Decimal
        assert Decimal(float(box.lo)) < Decimal(value) < Decimal(float(box.hi))
    box = parse_expression("2", n=1, m=0).enclose({})
    assert box.lo == box.hi == 2.0  # an integer literal is exact (sums are still rounded outward)
    with pytest.raises(InvalidValueError, match="too large for a float"):
        parse_expression("1e400", n=1, m=0)
    with pytest.raises(InvalidValueError, match="may be negative on a cell"):
        parse_expression("sqrt(x1)", n=1, m=0).enclose({"x1": Interval(np.asarray(-0.5), np.asarray(1.0))})
    edge = parse_expression("sqrt(x1 + 1)", n=1, m=0).enclose({"x1": Interval(np.asarray(-1.0), np.asarray(0.0))})
    assert edge.lo == 0.0 and edge.hi >= 1.0  # -1 + 1 is exact: no rounding outward
    with pytest.raises(InvalidValueError, match="may be negative on a cell"):  # no slack below the edge
        parse_expression("sqrt(x1^9)", n=1, m=0).enclose({"x1": Interval(np.asarray(-0.04), np.asarray(0.0))})

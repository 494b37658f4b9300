"""Dynamics written as expressions: a safe parser, evaluation, enclosure and derivatives.

``"x2 + 0.1*(-x1 + (1 - x1^2)*x2) + u1"`` is read by a small recursive-descent parser (never
Python ``eval``) into a tree of :class:`Expr` nodes over the names ``x1..xn``, ``u1..um``,
named parameters and ``pi``, with ``+ - * / ^`` (``**`` too) and the functions of
:data:`FUNCTIONS`.  A tree evaluates on arrays, encloses its range on boxes
(:class:`~stochsynth.model._intervals.Interval`) and differentiates symbolically.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from fractions import Fraction

import numpy as np

from ..errors import InvalidValueError
from ._intervals import Interval

__all__ = ["Expr", "FUNCTIONS", "NoTaylorForm", "parse_expression"]


class NoTaylorForm(Exception):
    """A derivative the tree cannot state exactly (an exponent ``k - 1`` that rounds): the
    component is enclosed by its natural interval extension alone."""

#: The functions an expression may call.
FUNCTIONS = ("sin", "cos", "exp", "tanh", "sqrt", "abs")

_TOKEN = re.compile(r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)|(?P<name>[A-Za-z_][A-Za-z_0-9]*)"
                    r"|(?P<op>\*\*|[-+*/^()]))")


class Expr:
    """A node of a parsed expression (immutable)."""

    def evaluate(self, env: dict) -> np.ndarray:
        """The value for arrays ``env[name]`` (broadcast)."""
        raise NotImplementedError

    def enclose(self, env: dict) -> Interval:
        """An interval containing the value for every point of the intervals ``env[name]``."""
        raise NotImplementedError

    def derivative(self, name: str) -> Expr:
        """The symbolic derivative with respect to the variable ``name``."""
        raise NotImplementedError

    def names(self) -> set[str]:
        """The variables the expression reads."""
        raise NotImplementedError

    def kinks(self, env: dict):
        """Where (per point of the intervals ``env``) the expression may not be twice
        differentiable: an ``abs`` argument that may be 0, a ``sqrt`` argument or the base of a
        non-integer power that may be <= 0.  ``False`` or a bool array."""
        return False


@dataclass(frozen=True)
class Num(Expr):
    value: float
    exact: bool = True  # the float is the constant (False: a decimal literal or pi it rounds)

    def evaluate(self, env):
        return np.asarray(self.value)

    def enclose(self, env):
        return Interval.of_constant(self.value, self.exact)

    def derivative(self, name):
        return ZERO

    def names(self):
        return set()

    def __str__(self):
        return repr(self.value)


ZERO, ONE = Num(0.0), Num(1.0)


@dataclass(frozen=True)
class Var(Expr):
    name: str

    def evaluate(self, env):
        return np.asarray(env[self.name], dtype=float)

    def enclose(self, env):
        return env[self.name]

    def derivative(self, name):
        return ONE if name == self.name else ZERO

    def names(self):
        return {self.name}

    def __str__(self):
        return self.name


@dataclass(frozen=True)
class Neg(Expr):
    arg: Expr

    def evaluate(self, env):
        return -self.arg.evaluate(env)

    def enclose(self, env):
        return -self.arg.enclose(env)

    def derivative(self, name):
        return neg(self.arg.derivative(name))

    def names(self):
        return self.arg.names()

    def kinks(self, env):
        return self.arg.kinks(env)

    def __str__(self):
        return f"(-{self.arg})"


@dataclass(frozen=True)
class Bin(Expr):
    op: str
    left: Expr
    right: Expr

    def evaluate(self, env):
        a, b = self.left.evaluate(env), self.right.evaluate(env)
        return {"+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide}[self.op](a, b)

    def enclose(self, env):
        a, b = self.left.enclose(env), self.right.enclose(env)
        if self.op == "/":
            return a * b.reciprocal(f"the divisor {self.right}")
        return {"+": a.__add__, "-": a.__sub__, "*": a.__mul__}[self.op](b)

    def derivative(self, name):
        a, b = self.left, self.right
        da, db = a.derivative(name), b.derivative(name)
        if self.op == "+":
            return add(da, db)
        if self.op == "-":
            return sub(da, db)
        if self.op == "*":
            return add(mul(da, b), mul(a, db))
        return sub(div(da, b), div(mul(a, db), power(b, 2.0)))

    def names(self):
        return self.left.names() | self.right.names()

    def kinks(self, env):
        return np.logical_or(self.left.kinks(env), self.right.kinks(env))

    def __str__(self):
        return f"({self.left} {self.op} {self.right})"


@dataclass(frozen=True)
class Pow(Expr):
    base: Expr
    exponent: float

    def evaluate(self, env):
        return np.power(self.base.evaluate(env), self.exponent)

    def enclose(self, env):
        return self.base.enclose(env).power(self.exponent, what=f"{self}")

    def derivative(self, name):
        k = self.exponent
        if Fraction(k) - 1 != Fraction(k - 1.0):
            raise NoTaylorForm(f"the exponent {k!r} - 1 rounds")
        return mul(mul(Num(k), power(self.base, k - 1.0)), self.base.derivative(name))

    def names(self):
        return self.base.names()

    def kinks(self, env):
        inner = self.base.kinks(env)
        if float(self.exponent) == int(self.exponent):
            return inner
        return np.logical_or(inner, self.base.enclose(env).lo <= 0.0)

    def __str__(self):
        return f"({self.base}^{self.exponent:g})"


@dataclass(frozen=True)
class Call(Expr):
    fn: str
    arg: Expr

    def evaluate(self, env):
        return getattr(np, self.fn)(self.arg.evaluate(env))

    def enclose(self, env):
        x = self.arg.enclose(env)
        if self.fn == "sqrt":
            return x.sqrt(what=f"{self}")
        if self.fn == "sign":
            return x.sign()
        return getattr(x, self.fn)()

    def derivative(self, name):
        u, du = self.arg, self.arg.derivative(name)
        if du == ZERO:
            return ZERO
        outer = {
            "sin": lambda: Call("cos", u),
            "cos": lambda: neg(Call("sin", u)),
            "exp": lambda: self,
            "tanh": lambda: sub(ONE, power(self, 2.0)),
            "sqrt": lambda: div(Num(0.5), self),
            "abs": lambda: Call("sign", u),
            "sign": lambda: ZERO,  # almost everywhere; sign is only produced by d|u| and never differentiated twice on a kink
        }[self.fn]()
        return mul(outer, du)

    def names(self):
        return self.arg.names()

    def kinks(self, env):
        inner = self.arg.kinks(env)
        if self.fn == "abs":
            return np.logical_or(inner, self.arg.enclose(env).contains_zero())
        if self.fn == "sqrt":
            return np.logical_or(inner, self.arg.enclose(env).lo <= 0.0)
        return inner

    def __str__(self):
        return f"{self.fn}({self.arg})"


# --- constructors that fold 0 and 1 (derivatives stay small) --------------------------------
def _const(e: Expr) -> float | None:
    return e.value if isinstance(e, Num) else None


def _exact_integer(e: Expr) -> bool:
    return isinstance(e, Num) and e.exact and float(e.value) == int(e.value)


def neg(a: Expr) -> Expr:
    if isinstance(a, Num):
        return Num(-a.value, a.exact)
    return a.arg if isinstance(a, Neg) else Neg(a)


def add(a: Expr, b: Expr) -> Expr:
    if a == ZERO:
        return b
    if b == ZERO:
        return a
    return Bin("+", a, b)


def sub(a: Expr, b: Expr) -> Expr:
    if b == ZERO:
        return a
    if a == ZERO:
        return neg(b)
    return Bin("-", a, b)


def mul(a: Expr, b: Expr) -> Expr:
    if a == ZERO or b == ZERO:
        return ZERO
    if a == ONE:
        return b
    if b == ONE:
        return a
    ca, cb = _const(a), _const(b)
    if ca is not None and cb is not None and _exact_integer(a) and _exact_integer(b) and abs(ca * cb) < 2**53:
        return Num(ca * cb)  # products of exact integers below 2^53 are exact
    return Bin("*", a, b)


def div(a: Expr, b: Expr) -> Expr:
    if a == ZERO:
        return ZERO
    if b == ONE:
        return a
    return Bin("/", a, b)


def power(a: Expr, k: float) -> Expr:
    if k == 0.0:
        return ONE
    if k == 1.0:
        return a
    return Pow(a, float(k))


# --- parsing ----------------------------------------------------------------------------------
class _Parser:
    def __init__(self, text: str, names: dict[str, Expr], where: str):
        self.text, self.names, self.where = text, names, where
        self.tokens: list[tuple[str, str, int]] = []
        pos = 0
        while pos < len(text):
            if text[pos:].strip() == "":
                break
            m = _TOKEN.match(text, pos)
            if m is None or m.end() == pos:
                bad = text[pos:].lstrip()[:1]
                self.fail(f"unexpected character {bad!r}", len(text) - len(text[pos:].lstrip()))
            assert m is not None  # fail raises
            kind = m.lastgroup
            assert kind is not None
            self.tokens.append((kind, m.group(kind), m.start(kind)))
            pos = m.end()
        self.i = 0

    def fail(self, message: str, at: int | None = None):
        place = "" if at is None else f" at position {at + 1}"
        raise InvalidValueError(f"{self.where} = {self.text!r}: {message}{place}")

    def peek(self) -> tuple[str, str, int] | None:
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def take(self, value: str | None = None) -> tuple[str, str, int]:
        tok = self.peek()
        if tok is None:
            self.fail("unexpected end of the expression" + ("" if value is None else f" (expected {value!r})"))
        assert tok is not None
        if value is not None and tok[1] != value:
            self.fail(f"expected {value!r}, got {tok[1]!r}", tok[2])
        self.i += 1
        return tok

    def parse(self) -> Expr:
        if not self.tokens:
            self.fail("empty expression")
        e = self.expr()
        tok = self.peek()
        if tok is not None:
            self.fail(f"unexpected {tok[1]!r}", tok[2])
        return e

    def expr(self) -> Expr:
        e = self.term()
        while (tok := self.peek()) is not None and tok[1] in "+-" and tok[0] == "op":
            self.take()
            e = Bin(tok[1], e, self.term())
        return e

    def term(self) -> Expr:
        e = self.unary()
        while (tok := self.peek()) is not None and tok[0] == "op" and tok[1] in ("*", "/"):
            self.take()
            e = Bin(tok[1], e, self.unary())
        return e

    def unary(self) -> Expr:
        tok = self.peek()
        if tok is not None and tok[0] == "op" and tok[1] in "+-":
            self.take()
            inner = self.unary()
            return inner if tok[1] == "+" else Neg(inner)
        return self.power()

    def power(self) -> Expr:
        base = self.atom()
        tok = self.peek()
        if tok is not None and tok[0] == "op" and tok[1] in ("^", "**"):
            self.take()
            start = self.peek()
            exponent = self.unary()
            if exponent.names():
                self.fail(f"the exponent {exponent} must be a constant (a number or parameters)",
                          None if start is None else start[2])
            k = float(exponent.evaluate({}))
            if not math.isfinite(k):
                self.fail(f"the exponent {exponent} is not finite")
            return Pow(base, k)
        return base

    def atom(self) -> Expr:
        kind, value, at = self.take()
        if kind == "num":
            number = float(value)
            if not math.isfinite(number):
                self.fail(f"the number {value} is too large for a float", at)
            try:
                exact = Decimal(value) == Decimal(number)
            except InvalidOperation:  # the tokenizer only passes decimal literals
                exact = False
            return Num(number, exact)
        if kind == "name":
            nxt = self.peek()
            if nxt is not None and nxt[1] == "(":
                if value not in FUNCTIONS:
                    self.fail(f"unknown function {value!r} (allowed: {', '.join(FUNCTIONS)})", at)
                self.take("(")
                arg = self.expr()
                self.take(")")
                return Call(value, arg)
            if value in self.names:
                return self.names[value]
            self.fail(f"unknown name {value!r} (allowed: {', '.join(self.names)})", at)
        if value == "(":
            e = self.expr()
            self.take(")")
            return e
        self.fail(f"unexpected {value!r}", at)
        raise AssertionError  # fail raises


def parse_expression(text: str, *, n: int, m: int, parameters: dict | None = None, where: str = "expression") -> Expr:
    """Parse one component of ``f(x, u)`` (names ``x1..xn``, ``u1..um``, ``parameters``, ``pi``).

    Parameters
    ----------
    text : str
    n, m : int
        State and input dimensions.
    parameters : dict of str to float, optional
        Named constants.
    where : str
        How errors name the expression (e.g. ``"f[2]"``).

    Raises
    ------
    InvalidValueError
        One line naming the expression and the offending token.
    """
    if not isinstance(text, str):
        raise InvalidValueError(f"{where} must be a string expression, got {type(text).__name__}")
    names: dict[str, Expr] = {"pi": Num(math.pi, exact=False)}
    for key, value in (parameters or {}).items():
        if not isinstance(key, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z_0-9]*", key):
            raise InvalidValueError(f"parameter name {key!r} is not a name")
        if re.fullmatch(r"[xu]\d+", key) or key in FUNCTIONS or key == "pi":
            raise InvalidValueError(f"parameter name {key!r} is reserved (states, inputs, functions, pi)")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise InvalidValueError(f"parameter {key} must be a number, got {value!r}") from None
        if not math.isfinite(v):
            raise InvalidValueError(f"parameter {key} must be finite, got {value!r}")
        names[key] = Num(v)
    names.update({f"x{i + 1}": Var(f"x{i + 1}") for i in range(n)})
    names.update({f"u{j + 1}": Var(f"u{j + 1}") for j in range(m)})
    return _Parser(text, names, where).parse()

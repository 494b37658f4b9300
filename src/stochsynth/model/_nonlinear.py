"""Nonlinear stochastic systems ``x+ = f(x, u) + Bw w``, ``y = C x``, ``w ~ N(0, I)``.

``f`` is given as expressions (one per state, parsed safely, enclosed rigorously on boxes) or
as a vectorised Python function with, for a certified abstraction, a user enclosure.  The
enclosure of ``f`` on a box (docs/theory/nonlinear.md): the second-order Taylor form at the
centre with an interval Hessian, intersected with the natural interval extension.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .._validation import as_matrix, readonly_array, require_finite
from ..errors import InvalidValueError, ShapeError
from ._expressions import Expr, NoTaylorForm, parse_expression
from ._intervals import Interval, _up
from ._system import AdditiveGaussianNoise, Box, LinearStochasticSystem, _noise_matrix_from_covariance

__all__ = ["NonlinearStochasticSystem"]


@dataclass(frozen=True, eq=False, init=False)
class NonlinearStochasticSystem(AdditiveGaussianNoise):
    """``x+ = f(x, u) + Bw w``, ``y = C x`` with ``w ~ N(0, I)`` i.i.d.

    Parameters
    ----------
    f : sequence of str, or callable
        One expression per state (names ``x1..xn``, ``u1..um``, the ``parameters``, ``pi``;
        ``+ - * / ^`` and ``sin cos exp tanh sqrt abs``), or a function ``f(x, u)`` on arrays
        ``(..., n)``, ``(..., m)`` returning ``(..., n)``.
    Bw : array_like, shape (n, nw), optional
        Noise input matrix.  Give either ``Bw`` or ``noise_cov``.
    states, inputs : Box or dict or (lower, upper)
        State space X (its dimension is n) and input space U (m).
    C : array_like, shape (p, n), optional
        Output matrix; identity by default.
    noise_cov : array_like, shape (n, n), optional
        Covariance of ``Bw w``.
    parameters : dict of str to float, optional
        Named constants of the expressions.
    enclosure : callable, optional
        For a function ``f``: ``enclosure(lower, upper, u) -> (lo, hi)``, a box containing
        ``f(x, u)`` for every ``x`` in ``[lower, upper]`` (arrays ``(..., n)``, ``u (..., m)``).
        It is not verified by the tool, so bounds built on it are reported as not certified.

    Raises
    ------
    ShapeError, InvalidValueError
        Naming the argument (an expression with an unknown name names it and its position).
    """

    f: Callable
    Bw: np.ndarray
    C: np.ndarray
    states: Box
    inputs: Box
    expressions: tuple[str, ...] | None
    parameters: dict
    enclosure: Callable | None
    _trees: tuple[Expr, ...] | None

    def __init__(self, f, Bw=None, *, states, inputs, C=None, noise_cov=None, parameters=None, enclosure=None):
        if not isinstance(states, Box | dict | tuple | list):
            raise ShapeError("states must be a Box, a dict with lower/upper or a pair (lower, upper)")
        n = _box_dim("states", states)
        m = _box_dim("inputs", inputs)
        params = {} if parameters is None else dict(parameters)
        if callable(f):
            expressions, trees = None, None
            if params:
                raise InvalidValueError("parameters are for expressions; a function f carries its own constants")
            if enclosure is not None and not callable(enclosure):
                raise InvalidValueError(f"enclosure must be callable (lower, upper, u) -> (lo, hi), "
                                        f"got {type(enclosure).__name__}")
            fn = f
        else:
            if isinstance(f, str) or not isinstance(f, Sequence):
                raise InvalidValueError("f must be a list of expressions (one per state) or a callable f(x, u)")
            if len(f) != n:
                raise ShapeError(f"f has {len(f)} expressions, the state box has dimension {n}")
            if enclosure is not None:
                raise InvalidValueError("enclosure is for a function f; expressions are enclosed by the tool")
            trees = tuple(parse_expression(e, n=n, m=m, parameters=params, where=f"f[{i + 1}]")
                          for i, e in enumerate(f))
            expressions = tuple(str(e) for e in f)
            fn = _ExpressionMap(trees, n, m)
        if (Bw is None) == (noise_cov is None):
            raise InvalidValueError("give exactly one of Bw and noise_cov")
        if Bw is not None:
            Bw = as_matrix("Bw", Bw, (n, None))
        else:
            Bw = readonly_array(_noise_matrix_from_covariance(as_matrix("noise_cov", noise_cov, (n, n))))
        C = readonly_array(np.eye(n)) if C is None else as_matrix("C", C, (None, n))
        object.__setattr__(self, "f", fn)
        object.__setattr__(self, "Bw", Bw)
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "states", Box.coerce(states, name="states", dim=n))
        object.__setattr__(self, "inputs", Box.coerce(inputs, name="inputs", dim=m))
        object.__setattr__(self, "expressions", expressions)
        object.__setattr__(self, "parameters", params)
        object.__setattr__(self, "enclosure", enclosure)
        object.__setattr__(self, "_trees", trees)

    @classmethod
    def from_linear(cls, system: LinearStochasticSystem) -> NonlinearStochasticSystem:
        """The linear model ``A x + B u + c`` written as expressions (the linear special case).

        Parameters
        ----------
        system : LinearStochasticSystem
        """
        rows = []
        for i in range(system.n):
            terms = [f"({float(system.A[i, k])!r})*x{k + 1}" for k in range(system.n) if system.A[i, k] != 0]
            terms += [f"({float(system.B[i, j])!r})*u{j + 1}" for j in range(system.m) if system.B[i, j] != 0]
            if system.offset[i] != 0:
                terms.append(f"({float(system.offset[i])!r})")
            rows.append(" + ".join(terms) if terms else "0")
        return cls(rows, system.Bw, states=system.states, inputs=system.inputs, C=system.C)

    # --- sizes ----------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """State dimension."""
        return self.states.dim

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.inputs.dim

    @property
    def certified_enclosure(self) -> bool:
        """Whether the tool encloses ``f`` itself (expressions), rather than trusting a user enclosure."""
        return self._trees is not None

    # --- the map --------------------------------------------------------------------------------
    def mean_next(self, x, u) -> np.ndarray:
        """``f(x, u)`` for batches (last axis = coordinates).

        Parameters
        ----------
        x : array_like, shape (..., n)
        u : array_like, shape (..., m)
        """
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.shape[-1:] != (self.n,) or u.shape[-1:] != (self.m,):
            raise ShapeError(f"f(x, u) needs x (..., {self.n}) and u (..., {self.m}), got {x.shape} and {u.shape}")
        out = np.asarray(self.f(x, u), dtype=float)
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1]) + (self.n,)
        if out.shape != shape:
            raise ShapeError(f"f(x, u) must return shape {shape}, got {out.shape}")
        return out

    def enclose(self, lower, upper, u) -> tuple[np.ndarray, np.ndarray]:
        """A box ``[lo, hi]`` containing ``f(x, u)`` for every ``x`` in ``[lower, upper]``.

        Expressions: the second-order Taylor form at the box centre (interval Hessian on the
        box) intersected with the natural interval extension, with outward rounding.

        Parameters
        ----------
        lower, upper : ndarray, shape (..., n)
        u : ndarray, shape (..., m)
            One input per box (a point: the controller applies it exactly).

        Raises
        ------
        InvalidValueError
            A function ``f`` without ``enclosure``; a non-finite enclosure (the cell named).
        """
        lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        u = np.broadcast_to(np.asarray(u, dtype=float), lower.shape[:-1] + (self.m,))
        if self._trees is None:
            if self.enclosure is None:
                raise InvalidValueError("f is a Python function without an enclosure: the tool cannot bound f on a "
                                        "cell, so it cannot certify an abstraction (give f as expressions, or "
                                        "enclosure=(lower, upper, u) -> (lo, hi))")
            lo, hi = (np.asarray(a, dtype=float) for a in self.enclosure(lower, upper, u))
            if lo.shape != lower.shape or hi.shape != lower.shape:
                raise ShapeError(f"enclosure(lower, upper, u) must return two arrays of shape {lower.shape}, "
                                 f"got {lo.shape} and {hi.shape}")
        else:
            lo, hi = _taylor_enclosure(self._trees, self._derivatives, lower, upper, u)
        _check_finite_enclosure(lo, hi, lower, upper)
        return lo, hi

    @property
    def _derivatives(self) -> tuple:
        cached = self.__dict__.get("_derivative_cache")
        if cached is None:
            cached = _derivative_trees(self._trees, self.n)
            object.__setattr__(self, "_derivative_cache", cached)
        return cached

    def same_model(self, other) -> bool:
        """Whether ``other`` has the same map, noise, output and boxes.

        Parameters
        ----------
        other : NonlinearStochasticSystem
        """
        if other is self:
            return True
        if not isinstance(other, NonlinearStochasticSystem) or self.expressions is None:
            return False
        return (self.expressions == other.expressions and self.parameters == other.parameters
                and self.Bw.shape == other.Bw.shape and np.array_equal(self.Bw, other.Bw)
                and self.C.shape == other.C.shape and np.array_equal(self.C, other.C)
                and self.states == other.states and self.inputs == other.inputs)

    def __repr__(self):
        return (f"NonlinearStochasticSystem(n={self.n}, m={self.m}, nw={self.nw}, p={self.p}, "
                f"states={self.states!r}, inputs={self.inputs!r})")


def _box_dim(name: str, value) -> int:
    if isinstance(value, Box):
        return value.dim
    try:
        lower = value["lower"] if isinstance(value, dict) else value[0]
        return int(np.asarray(lower).reshape(-1).shape[0])
    except (KeyError, TypeError, IndexError):
        raise ShapeError(f"{name} must be a Box, a dict with lower/upper or a pair (lower, upper)") from None


class _ExpressionMap:
    """``f(x, u)`` of parsed expressions, vectorised."""

    def __init__(self, trees: tuple[Expr, ...], n: int, m: int):
        self.trees, self.n, self.m = trees, n, m

    def __call__(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        env = {f"x{i + 1}": x[..., i] for i in range(self.n)}
        env.update({f"u{j + 1}": u[..., j] for j in range(self.m)})
        shape = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        with np.errstate(all="ignore"):
            return np.stack([np.broadcast_to(t.evaluate(env), shape) for t in self.trees], axis=-1)


def _derivative_trees(trees, n: int) -> tuple:
    """``(J, H)``: ``J[i][k] = df_i/dx_k``, ``H[i][k][l] = d2 f_i / dx_k dx_l`` (``k <= l``); the
    rows of a component whose derivatives the trees cannot state exactly are ``None``."""
    names = [f"x{k + 1}" for k in range(n)]
    J, H = [], []
    for t in trees:
        try:
            row = [t.derivative(a) for a in names]
            H.append([[row[k].derivative(names[l]) if l >= k else None for l in range(n)] for k in range(n)])
            J.append(row)
        except NoTaylorForm:
            J.append(None)
            H.append(None)
    return J, H


def _taylor_enclosure(trees, derivatives, lower, upper, u):
    """``f(c) + J(c) d + 1/2 d^T H(X) d`` for ``d`` in ``[-r, r]``, intersected with ``f(X)``.

    Where a component may not be twice differentiable on a box (an ``abs`` kink, a ``sqrt`` or
    a real power at 0: :meth:`Expr.kinks`), or its derivatives cannot be stated exactly, the
    natural extension alone encloses it (Taylor's theorem needs ``f`` in C^2 on the box).
    """
    shape = lower.shape
    n = shape[-1]
    lower, upper, u = lower.reshape(-1, n), upper.reshape(-1, n), u.reshape(-1, u.shape[-1])
    J, H = derivatives
    u_env = {f"u{j + 1}": Interval.point(u[:, j]) for j in range(u.shape[-1])}
    on_box = {f"x{k + 1}": Interval(lower[:, k], upper[:, k]) for k in range(n)} | u_env
    lo, hi = np.empty(lower.shape), np.empty(lower.shape)
    with np.errstate(all="ignore"):
        for i, tree in enumerate(trees):
            natural = _broadcast(tree.enclose(on_box), lower[:, 0])
            lo[:, i], hi[:, i] = natural.lo, natural.hi
            smooth = ~np.broadcast_to(np.asarray(tree.kinks(on_box), dtype=bool), lower[:, 0].shape)
            if J[i] is None or not smooth.any():
                continue
            rows = np.flatnonzero(smooth)
            taylor = _second_order_form(tree, J[i], H[i], lower[rows], upper[rows],
                                        {k: Interval(v.lo[rows], v.hi[rows]) for k, v in u_env.items()})
            box = taylor.intersect(Interval(natural.lo[rows], natural.hi[rows]))
            lo[rows, i], hi[rows, i] = box.lo, box.hi
    return lo.reshape(shape), hi.reshape(shape)


def _second_order_form(tree, J, H, lower, upper, u_env) -> Interval:
    """Taylor's theorem with the Lagrange remainder on the boxes ``[lower, upper]`` (``(Q, n)``)."""
    n = lower.shape[-1]
    c = 0.5 * (lower + upper)
    r = np.maximum(_up(upper - c), _up(c - lower))  # [lower, upper] within [c - r, c + r]
    d = [Interval(-r[:, k], r[:, k]) for k in range(n)]
    squares = [Interval(np.zeros_like(r[:, k]), _up(r[:, k] * r[:, k])) for k in range(n)]
    at_c = {f"x{k + 1}": Interval.point(c[:, k]) for k in range(n)} | u_env
    on_box = {f"x{k + 1}": Interval(lower[:, k], upper[:, k]) for k in range(n)} | u_env
    half = Interval.point(0.5)
    total = _broadcast(tree.enclose(at_c), r[:, 0])
    for k in range(n):
        total = total + _broadcast(J[k].enclose(at_c), r[:, k]) * d[k]
    for k in range(n):
        total = total + half * _broadcast(H[k][k].enclose(on_box), r[:, k]) * squares[k]
        for l in range(k + 1, n):
            total = total + _broadcast(H[k][l].enclose(on_box), r[:, k]) * (d[k] * d[l])
    return total


def _broadcast(iv: Interval, like: np.ndarray) -> Interval:
    return Interval(np.broadcast_to(iv.lo, like.shape), np.broadcast_to(iv.hi, like.shape))


def _check_finite_enclosure(lo, hi, lower, upper) -> None:
    bad = ~(np.isfinite(lo) & np.isfinite(hi)).all(axis=-1)
    if np.any(bad):
        k = np.flatnonzero(bad.reshape(-1))[0]
        where = (lower.reshape(-1, lower.shape[-1])[k].tolist(), upper.reshape(-1, upper.shape[-1])[k].tolist())
        raise InvalidValueError(f"f is not finite (or not bounded) on the cell {where[0]} .. {where[1]}: no enclosure")
    require_finite("enclosure", lo)

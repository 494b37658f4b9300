"""Interval arithmetic on numpy arrays with outward rounding (enclosures of nonlinear maps).

An :class:`Interval` holds arrays ``lo <= hi`` of one shape.  Every operation returns an
interval that contains the exact result for every point of its arguments: a sum is rounded
outward exactly (TwoSum: one ulp only where it rounded the other way); a product, quotient or
``sqrt`` (correctly rounded in IEEE 754) is moved outward by one ulp; the library functions
(``exp``, ``sin``, ``cos``, ``tanh``, ``**`` with a real exponent), whose accuracy IEEE 754
does not fix, by :data:`LIBM_ULPS` (8) ulps.  docs/theory/nonlinear.md gives the rules.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidValueError

__all__ = ["Interval", "LIBM_ULPS"]

#: Ulps an enclosure of a library function moves outward: numpy's own SIMD kernels and glibc
#: stay within 4 for exp, sin, cos, tanh and power (measured up to 2 against each other).
LIBM_ULPS = 8

_TWO_PI = 2.0 * np.pi


def _sum_error(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(s, e)`` with ``s = fl(a + b)`` and ``a + b = s + e`` exactly (Knuth's TwoSum)."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _sum_down(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The largest float at most ``a + b``: ``fl(a + b)``, one ulp down only when it rounded up."""
    with np.errstate(invalid="ignore"):
        s, e = _sum_error(a, b)
    return np.where(e < 0.0, np.nextafter(s, -np.inf), s)


def _sum_up(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest float at least ``a + b``: ``fl(a + b)``, one ulp up only when it rounded down."""
    with np.errstate(invalid="ignore"):
        s, e = _sum_error(a, b)
    return np.where(e > 0.0, np.nextafter(s, np.inf), s)


def _down(x: np.ndarray, ulps: int = 1) -> np.ndarray:
    for _ in range(ulps):
        x = np.nextafter(x, -np.inf)
    return x


def _up(x: np.ndarray, ulps: int = 1) -> np.ndarray:
    for _ in range(ulps):
        x = np.nextafter(x, np.inf)
    return x


@dataclass(frozen=True, eq=False)
class Interval:
    """Arrays ``lo <= hi`` (broadcast to one shape): the set ``[lo, hi]`` elementwise.

    Parameters
    ----------
    lo, hi : ndarray
    """

    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def point(cls, x) -> Interval:
        """The degenerate interval ``[x, x]`` (a float, so exact).

        Parameters
        ----------
        x : array_like
        """
        a = np.asarray(x, dtype=float)
        return cls(a, a)

    @classmethod
    def of_constant(cls, x: float, exact: bool) -> Interval:
        """``[x, x]`` for a constant the float holds exactly, else the floats on either side.

        Parameters
        ----------
        x : float
        exact : bool
            Whether ``x`` is the constant itself (a literal whose decimal value is the float's).
        """
        a = np.asarray(float(x))
        if exact:
            return cls(a, a)
        return cls(_down(a), _up(a))

    @property
    def width(self) -> np.ndarray:
        return self.hi - self.lo

    def contains_zero(self) -> np.ndarray:
        return (self.lo <= 0.0) & (self.hi >= 0.0)

    def intersect(self, other: Interval) -> Interval:
        """The intersection (both enclose the same set, so it encloses it too)."""
        return Interval(np.maximum(self.lo, other.lo), np.minimum(self.hi, other.hi))

    # --- arithmetic ---------------------------------------------------------------------------
    def __add__(self, other: Interval) -> Interval:
        return Interval(_sum_down(self.lo, other.lo), _sum_up(self.hi, other.hi))

    def __sub__(self, other: Interval) -> Interval:
        return Interval(_sum_down(self.lo, -other.hi), _sum_up(self.hi, -other.lo))

    def __neg__(self) -> Interval:
        return Interval(-self.hi, -self.lo)

    def __mul__(self, other: Interval) -> Interval:
        products = np.stack(np.broadcast_arrays(self.lo * other.lo, self.lo * other.hi,
                                                self.hi * other.lo, self.hi * other.hi))
        # 0 * inf does not occur: enclosures of finite maps on boxes are finite
        return Interval(_down(products.min(axis=0)), _up(products.max(axis=0)))

    def reciprocal(self, what: str = "a divisor") -> Interval:
        if np.any(self.contains_zero()):
            raise InvalidValueError(f"{what} may be 0 on a cell (its enclosure contains 0): the map is "
                                    "not bounded there, so no enclosure exists")
        return Interval(_down(1.0 / self.hi), _up(1.0 / self.lo))

    def __truediv__(self, other: Interval) -> Interval:
        return self * other.reciprocal()

    def square(self) -> Interval:
        """``x^2`` (not ``x * x``, which loses the sign information)."""
        a, b = np.abs(self.lo), np.abs(self.hi)
        lo = np.where(self.contains_zero(), 0.0, _down(np.minimum(a, b) ** 2))
        return Interval(lo, _up(np.maximum(a, b) ** 2))

    def power(self, k: float, what: str = "a power") -> Interval:
        """``x^k`` for a constant ``k``: integers by repeated products, else for ``x > 0``."""
        if float(k) == int(k):
            n = int(k)
            if n == 0:
                return Interval.point(np.ones(np.broadcast(self.lo, self.hi).shape))
            base = self if n > 0 else self.reciprocal(f"the base of {what}")
            return base._integer_power(abs(n))
        base = self.nonnegative(f"the base of {what} with exponent {k:g}")
        if k < 0 and np.any(base.lo <= 0.0):
            raise InvalidValueError(f"the base of {what} with exponent {k:g} may be 0 on a cell (unbounded there)")
        lo, hi = np.power(base.lo, k), np.power(base.hi, k)
        if k < 0:
            lo, hi = hi, lo
        return Interval(np.maximum(_down(lo, LIBM_ULPS), 0.0), _up(hi, LIBM_ULPS))

    def _integer_power(self, n: int) -> Interval:
        if n == 1:
            return self
        if n % 2 == 0:
            half = self._integer_power(n // 2)
            return half.square()
        return self._integer_power(n - 1) * self

    # --- functions ----------------------------------------------------------------------------
    def abs(self) -> Interval:
        a, b = np.abs(self.lo), np.abs(self.hi)
        return Interval(np.where(self.contains_zero(), 0.0, np.minimum(a, b)), np.maximum(a, b))

    def sign(self) -> Interval:
        return Interval(np.sign(self.lo), np.sign(self.hi))

    def nonnegative(self, what: str) -> Interval:
        """The interval itself when ``lo >= 0``, else refused: the map leaves its domain there."""
        if np.any(self.lo < 0.0):
            raise InvalidValueError(f"{what} may be negative on a cell (outside its domain)")
        return self

    def sqrt(self, what: str = "sqrt") -> Interval:
        x = self.nonnegative(f"the argument of {what}")
        return Interval(np.maximum(_down(np.sqrt(x.lo)), 0.0), _up(np.sqrt(x.hi)))

    def exp(self) -> Interval:
        return Interval(np.maximum(_down(np.exp(self.lo), LIBM_ULPS), 0.0), _up(np.exp(self.hi), LIBM_ULPS))

    def tanh(self) -> Interval:
        return Interval(np.maximum(_down(np.tanh(self.lo), LIBM_ULPS), -1.0),
                        np.minimum(_up(np.tanh(self.hi), LIBM_ULPS), 1.0))

    def sin(self) -> Interval:
        return self._periodic(np.sin, 0.5 * np.pi, -0.5 * np.pi)

    def cos(self) -> Interval:
        return self._periodic(np.cos, 0.0, np.pi)

    def _periodic(self, fn, at_max: float, at_min: float) -> Interval:
        """``fn`` of period 2 pi, 1 at ``at_max + 2 k pi`` and -1 at ``at_min + 2 k pi``.

        An extremum counts as inside when it is within 1e-9 (relative) of the interval: the
        test is made on rounded multiples of pi, so it errs towards [-1, 1].
        """
        lo, hi = np.broadcast_arrays(self.lo, self.hi)
        slack = 1e-9 * (1.0 + np.maximum(np.abs(lo), np.abs(hi)))
        a, b = lo - slack, hi + slack

        def hits(x0: float) -> np.ndarray:
            k = np.ceil((a - x0) / _TWO_PI)
            return x0 + k * _TWO_PI <= b

        f_lo, f_hi = fn(lo), fn(hi)
        low = _down(np.minimum(f_lo, f_hi), LIBM_ULPS)
        high = _up(np.maximum(f_lo, f_hi), LIBM_ULPS)
        whole = (hi - lo) >= _TWO_PI
        low = np.where(whole | hits(at_min), -1.0, np.maximum(low, -1.0))
        high = np.where(whole | hits(at_max), 1.0, np.minimum(high, 1.0))
        return Interval(low, high)

    def magnitude(self) -> np.ndarray:
        """``max |x|`` over the interval."""
        return np.maximum(np.abs(self.lo), np.abs(self.hi))

"""Vectorised ASCII formatting of explicit model files (integers and directed-rounded decimals).

Lines are assembled in a fixed-width byte matrix with a validity mask per byte and compacted
by the mask (no Python object per line).  Probabilities are written with 18 significant
digits, truncated towards ``-inf`` (or ``+inf``), so that the written decimal is never above
(below) the float and still reads back as the same float.  Derivations: ``docs/theory/export.md``.
"""

from __future__ import annotations

import functools

import numpy as np

from .._numerics import UNIT_ROUNDOFF

__all__ = [
    "DIGITS",
    "DECIMAL_WIDTH",
    "decimal_width",
    "int_digits",
    "scaled_integer",
    "decimal_parts",
    "decimal_field",
    "LineBuilder",
    "BLOCK",
]

#: Significant digits of a written probability (truncated: 18 digits always read back exactly).
DIGITS = 18
#: Columns of the byte field of one decimal (:func:`decimal_field`).
DECIMAL_WIDTH = 29

_SPLIT = 134217729.0  # 2^27 + 1 (Veltkamp)
_EXACT_POW10 = np.array([float(10**k) for k in range(23)])  # exact in float64
_EXACT_FLOOR = 1e-280  # Dekker's products stay exact (no underflow) above this
_LOW = 10 ** (DIGITS - 1)
_HIGH = 10**DIGITS
_TABLE4 = np.frombuffer("".join(f"{i:04d}" for i in range(10000)).encode(), dtype=np.uint8).reshape(10000, 4)
_TABLE32 = _TABLE4.copy().view(np.uint32).ravel()
_ZERO = ord("0")
_DOT = ord(".")
_PREFIX = np.frombuffer(b"0.000", dtype=np.uint8)
_EMINUS = np.frombuffer(b"e-", dtype=np.uint8)
_RANGE17 = np.arange(1, DIGITS)[None, :]
#: Lines (or values) formatted at a time: the working arrays of a block stay in the CPU cache.
BLOCK = 1 << 14


def int_digits(values: np.ndarray) -> np.ndarray:
    """Number of decimal digits of non-negative integers (``1`` for ``0``), int64."""
    v = np.asarray(values, dtype=np.int64)
    powers = np.array([10**k for k in range(1, 19)], dtype=np.int64)
    return np.searchsorted(powers, v, side="right").astype(np.int64) + 1


def decimal_width(min_value: float) -> int:
    """Most characters :func:`decimal_field` writes for values in ``[min_value, 1]`` (or 0)."""
    return 23 if min_value >= 1e-99 else 24


# --------------------------------------------------------------------------------------------
# exact scaling: floor / ceil of p * 10^k
# --------------------------------------------------------------------------------------------
def _two_prod(a: np.ndarray, b):
    """``a * b = x + y`` exactly (Dekker; no FMA, no overflow or underflow assumed)."""
    x = a * b
    t = _SPLIT * a
    ah = t - (t - a)
    al = a - ah
    t = _SPLIT * b
    bh = t - (t - b)
    bl = b - bh
    y = al * bl - (((x - ah * bh) - al * bh) - ah * bl)
    return x, y


def scaled_integer(p: np.ndarray, k: np.ndarray, *, up: bool) -> np.ndarray:
    """``floor(p 10^k)`` (``ceil`` with ``up``) for positive ``p`` with ``p 10^k < 2^63``.

    Exact for ``p >= 1e-280`` whenever ``p 10^k`` is not within ``1e-9`` of an integer (there
    the result is one further down, or up); below, directed by a relative margin.  The result
    is never above (``up``: below) ``p 10^k``, whatever the case.

    Parameters
    ----------
    p : ndarray of float64
        Positive values.
    k : ndarray of int
        Decimal scale per value, ``>= 0``; ``p 10^k`` is about ``10^17``..``10^18``.
    up : bool
        Round up instead of down.
    """
    p = np.asarray(p, dtype=float)
    k = np.asarray(k, dtype=np.int64)
    out = np.empty(p.shape, dtype=np.int64)
    rnd = np.ceil if up else np.floor
    # k <= 22: 10^k is exact, p 10^k = h + l exactly, h an integer (|h| >= 2^56)
    one = k <= 22
    if one.any():
        c = np.take(_EXACT_POW10, k[one])
        h, l = _two_prod(p[one], c)
        out[one] = h.astype(np.int64) + rnd(l).astype(np.int64)
    # p >= 1e-280: exact factors 10^22 ... with the error terms carried along; the carried
    # tail is within 1e-12 of its true value (each step errs by about 2^-106 of p 10^k)
    more = (k > 22) & (p >= _EXACT_FLOOR)
    if more.any():
        h, left = p[more], k[more]
        tail = np.zeros(h.shape)
        while np.any(left > 0):
            c = np.take(_EXACT_POW10, np.minimum(left, 22))
            h, l2 = _two_prod(h, c)
            tail = l2 + tail * c
            left = np.maximum(left - 22, 0)
        slack = 1e-9 if up else -1e-9
        out[more] = h.astype(np.int64) + rnd(tail + slack).astype(np.int64)
    # below 1e-280 (subnormal products): repeated products, each within a relative 2^-53
    many = (k > 22) & ~(p >= _EXACT_FLOOR)
    if many.any():
        y = p[many].copy()
        left = k[many].copy()
        steps = np.zeros(y.shape, dtype=np.int64)
        while np.any(left > 0):
            c = np.take(_EXACT_POW10, np.minimum(left, 22))
            y *= c
            steps += left > 0
            left = np.maximum(left - 22, 0)
        margin = 4.0 * (steps + 2) * UNIT_ROUNDOFF
        if up:
            out[many] = np.ceil(y * (1.0 + margin)).astype(np.int64) + 1
        else:
            out[many] = np.floor(y * (1.0 - margin)).astype(np.int64) - 1
    return out


def decimal_parts(p, *, up: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Mantissa and exponent of ``p`` with :data:`DIGITS` digits, rounded down (or up).

    ``p ~ m 10^(e - 17)`` with ``10^17 <= m < 10^18`` (``m = 0`` for ``p = 0``) and
    ``m 10^(e-17) <= p`` (``>= p`` with ``up``).

    Parameters
    ----------
    p : array_like
        Finite values in ``[0, 1]``.
    up : bool
        Round towards ``+inf`` instead of ``-inf``.

    Returns
    -------
    m, e : ndarray of int64
    """
    p = np.asarray(p, dtype=float)
    m = np.zeros(p.shape, dtype=np.int64)
    e = np.zeros(p.shape, dtype=np.int64)
    pos = p > 0.0
    if not pos.any():
        return m, e
    q = p[pos]
    ee = np.floor(np.log10(q)).astype(np.int64)
    mm = scaled_integer(q, DIGITS - 1 - ee, up=up)
    for _ in range(3):  # log10 may be one off next to a power of ten
        high, low = mm >= _HIGH, mm < _LOW
        if not (high.any() or low.any()):
            break
        fix = high | low
        ee[fix] += np.where(high[fix], 1, -1)
        mm[fix] = scaled_integer(q[fix], DIGITS - 1 - ee[fix], up=up)
    if up:  # p just below a power of ten can round up to it
        top = mm == _HIGH
        mm[top] = _LOW
        ee[top] += 1
    m[pos], e[pos] = mm, ee
    return m, e


def _digit_matrix(values: np.ndarray, groups: int) -> np.ndarray:
    """``(n, 4 groups)`` ASCII digits of non-negative integers, zero-padded on the left."""
    v = np.asarray(values, dtype=np.int64)
    out = np.empty((v.shape[0], groups), dtype=np.uint32)
    for g in range(groups - 1, 0, -1):
        v, r = np.divmod(v, 10000)
        out[:, g] = _TABLE32[r]
    out[:, 0] = _TABLE32[v]
    return out.view(np.uint8).reshape(v.shape[0], 4 * groups)


def decimal_field(p, *, up: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Bytes and validity mask ``(n, DECIMAL_WIDTH)`` of probabilities, rounded down (or up).

    Layout: ``0.000`` prefix, first digit, ``.``, 17 digits, ``e-XXX``.  Written forms:
    ``0`` and ``1``; ``0.`` plus up to three zeros then the digits for ``1e-4 <= p < 1``;
    ``d.ddde-XX`` below; trailing zeros dropped.

    Parameters
    ----------
    p : array_like, shape (n,)
        Values in ``[0, 1]``.
    up : bool
        Round up instead of down.
    """
    p = np.asarray(p, dtype=float).ravel()
    n = p.shape[0]
    if n and not (np.all(p >= 0.0) and np.all(p <= 1.0)):
        raise ValueError("decimal_field: probabilities must lie in [0, 1]")
    buf = np.empty((n, DECIMAL_WIDTH), dtype=np.uint8)
    mask = np.empty((n, DECIMAL_WIDTH), dtype=bool)
    for s in range(0, n, BLOCK):
        _decimal_block(p[s:s + BLOCK], up, buf[s:s + BLOCK], mask[s:s + BLOCK])
    return buf, mask


def _decimal_block(p: np.ndarray, up: bool, buf: np.ndarray, mask: np.ndarray) -> None:
    m, e = decimal_parts(p, up=up)
    digits = _digit_matrix(m, 5)[:, 20 - DIGITS:]  # (n, 18)
    nonzero = digits != _ZERO
    last = DIGITS - 1 - np.argmax(nonzero[:, ::-1], axis=1)
    ns = np.where(nonzero.any(axis=1), last + 1, 1)  # significant digits kept
    fixed = (e >= -4) & (e <= 0)
    sci = ~fixed
    buf[:, 0:5] = _PREFIX
    lead = fixed & (e <= -1)
    mask[:, 0] = lead
    mask[:, 1] = lead
    for j in range(3):
        mask[:, 2 + j] = fixed & (-e - 1 > j)
    buf[:, 5] = digits[:, 0]
    mask[:, 5] = True
    buf[:, 6] = _DOT
    mask[:, 6] = (sci | (e == 0)) & (ns > 1)
    buf[:, 7:24] = digits[:, 1:]
    mask[:, 7:24] = _RANGE17 < ns[:, None]
    buf[:, 24:26] = _EMINUS
    mask[:, 24] = sci
    mask[:, 25] = sci
    exp = np.where(sci, -e, 0)
    buf[:, 26:29] = _digit_matrix(exp, 1)[:, 1:]
    mask[:, 26] = sci & (exp >= 100)
    mask[:, 27] = sci
    mask[:, 28] = sci


_TABLE_LIMIT = 1 << 20


@functools.lru_cache(maxsize=16)
def _int_tables(max_value: int) -> tuple[np.ndarray, np.ndarray]:
    """Digits and validity of ``0..max_value`` right-aligned in 8 bytes, as uint64 (one per value)."""
    v = np.arange(max_value + 1, dtype=np.int64)
    digits = _digit_matrix(v, 2)
    valid = np.arange(8)[None, :] >= (8 - int_digits(v))[:, None]
    return digits.view(np.uint64).ravel(), valid.view(np.uint64).ravel()


class LineBuilder:
    """Fixed-width byte lines with a validity mask, filled field by field, then compacted.

    A builder can be reused for block after block of lines (:meth:`reset`) with the same
    fields: the bytes of the literals are then written only once.

    Parameters
    ----------
    n : int
        Number of lines (the capacity of the builder).
    width : int
        Columns of the matrix (the sum of the widths of the fields to come).
    """

    def __init__(self, n: int, width: int):
        self._buf = np.empty((int(n), int(width)), dtype=np.uint8)
        self._mask = np.zeros((int(n), int(width)), dtype=bool)
        self._literal = {}  # column -> (text, always valid) already in the full buffer
        self.reset(int(n))

    def reset(self, n: int) -> LineBuilder:
        """Start the next block of ``n`` lines (at most the capacity), same fields as before.

        Parameters
        ----------
        n : int
        """
        if n > self._buf.shape[0]:
            raise ValueError("LineBuilder: more lines than its capacity")
        self.n = int(n)
        self.buf = self._buf[:n]
        self.mask = self._mask[:n]
        self.col = 0
        return self

    @staticmethod
    def int_width(max_value: int) -> int:
        """Columns of an integer field for values up to ``max_value`` (its digits)."""
        return int(int_digits(np.array([max(0, int(max_value))]))[0])

    def _take(self, width: int, literal: bool = False) -> slice:
        s = slice(self.col, self.col + width)
        self.col += width
        if self.col > self.buf.shape[1]:
            raise ValueError("LineBuilder: more columns than planned")
        if not literal:  # a field overwrites any literal stored in its columns
            for k in [k for k, (t, _) in self._literal.items() if k < s.stop and k + len(t) > s.start]:
                del self._literal[k]
        return s

    def const(self, text: bytes, where=None) -> None:
        """A literal (on the lines where ``where`` is true, default all).

        Parameters
        ----------
        text : bytes
        where : ndarray of bool (n,), optional
        """
        s = self._take(len(text), literal=True)
        state = self._literal.get(s.start)
        if state is None or state[0] != text:
            self._buf[:, s] = np.frombuffer(text, dtype=np.uint8)
            state = (text, False)
        if where is None:
            if not state[1]:
                self._mask[:, s] = True
                state = (text, True)
        else:
            self.mask[:, s] = np.asarray(where, dtype=bool)[:, None]
            state = (text, False)
        self._literal[s.start] = state

    def integer(self, values, max_value: int, where=None) -> None:
        """Non-negative integers, right-aligned in :meth:`int_width` columns, no padding written.

        Parameters
        ----------
        values : ndarray of int (n,)
        max_value : int
            Upper bound of the values (sets the width).
        where : ndarray of bool (n,), optional
        """
        width = self.int_width(max_value)
        s = self._take(width)
        v = np.asarray(values, dtype=np.int64)
        if width <= 8 and max_value < _TABLE_LIMIT:
            digits, valid = _int_tables(int(max_value))
            n = v.shape[0]
            self.buf[:, s] = digits[v].view(np.uint8).reshape(n, 8)[:, 8 - width:]
            valid = valid[v].view(bool).reshape(n, 8)[:, 8 - width:]
        else:
            groups = -(-width // 4)
            self.buf[:, s] = _digit_matrix(v, groups)[:, 4 * groups - width:]
            valid = np.arange(width)[None, :] >= (width - int_digits(v))[:, None]
        if where is not None:
            valid = valid & np.asarray(where, dtype=bool)[:, None]
        self.mask[:, s] = valid

    def field(self, buf: np.ndarray, mask: np.ndarray) -> None:
        """A pre-formatted field (e.g. from :func:`decimal_field`, rows already gathered).

        Parameters
        ----------
        buf : ndarray of uint8 (n, w)
        mask : ndarray of bool (n, w)
        """
        s = self._take(buf.shape[1])
        self.buf[:, s] = buf
        self.mask[:, s] = mask

    def tobytes(self) -> bytes:
        """The lines, compacted (the bytes whose mask is true, line after line)."""
        c = self.col
        return self.buf[:, :c][self.mask[:, :c]].tobytes()

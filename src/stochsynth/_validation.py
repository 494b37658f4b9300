"""The one validation helper: matrices, vectors and arrays checked and made read-only.

Messages name the argument and both shapes (``B must have shape (2, *), got shape (3, 2)``).
"""

from __future__ import annotations

from numbers import Integral, Real

import numpy as np
from numpy.typing import DTypeLike

from .errors import InvalidValueError, ShapeError

__all__ = ["as_int", "as_matrix", "as_positive_definite", "as_real", "as_vector", "check_cells", "check_index",
           "check_index_range", "check_threshold", "readonly_array", "require_finite"]


def require_finite(name: str, array) -> None:
    """Raise :class:`InvalidValueError` when ``array`` holds NaN or inf."""
    a = np.asarray(array)
    if a.dtype.kind in "fc" and not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise InvalidValueError(
            f"{name} must be finite, but entry {tuple(int(i) for i in bad)} is {a[tuple(bad)]}"
        )


def readonly_array(a, dtype: DTypeLike = float) -> np.ndarray:
    """A read-only copy of ``a`` (the immutable data types store arrays this way).

    Parameters
    ----------
    a : array_like
    dtype : data-type
        Data type of the copy (default float).
    """
    a = np.array(a, dtype=dtype, copy=True)
    a.setflags(write=False)
    return a


def as_matrix(name: str, value, shape: tuple[int | None, int | None] | None = None) -> np.ndarray:
    """Convert ``value`` to a read-only 2-D float array, checking its shape.

    ``shape`` entries that are ``None`` are not checked.  Scalars and 1-D arrays are *not*
    promoted silently: a matrix must be given as a matrix.
    """
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be a numeric matrix, got {value!r}") from exc
    if a.ndim != 2:
        want = "(rows, cols)" if shape is None else f"({_dim(shape[0])}, {_dim(shape[1])})"
        raise ShapeError(f"{name} must be a 2-D matrix of shape {want}, got shape {a.shape}")
    if shape is not None:
        for axis, expected in enumerate(shape):
            if expected is not None and a.shape[axis] != expected:
                raise ShapeError(
                    f"{name} must have shape ({_dim(shape[0])}, {_dim(shape[1])}), "
                    f"got shape {a.shape}"
                )
    require_finite(name, a)
    return readonly_array(a)


def as_vector(name: str, value, length: int | None = None) -> np.ndarray:
    """Convert ``value`` to a read-only 1-D float array of the given length."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name} must be a numeric vector, got {value!r}") from exc
    if a.ndim == 0:
        a = a.reshape(1)
    if a.ndim != 1:
        raise ShapeError(f"{name} must be a 1-D vector, got shape {a.shape}")
    if length is not None and a.shape[0] != length:
        raise ShapeError(f"{name} must have length {length}, got length {a.shape[0]}")
    require_finite(name, a)
    a.setflags(write=False)  # np.array made a copy of its own
    return a


def as_positive_definite(name: str, value, n: int) -> np.ndarray:
    """A read-only symmetric positive definite ``(n, n)`` matrix (weighting matrices D, Dw).

    Raises :class:`InvalidValueError` naming the matrix when it is asymmetric or not positive
    definite (with its smallest eigenvalue).
    """
    M = as_matrix(name, value, (n, n))
    scale = max(1.0, float(np.max(np.abs(M))))
    if not np.allclose(M, M.T, rtol=0, atol=1e-10 * scale):
        raise InvalidValueError(f"{name} must be symmetric, got an asymmetric matrix")
    M = 0.5 * (M + M.T)
    smallest = float(np.linalg.eigvalsh(M)[0])
    if smallest <= 0:
        raise InvalidValueError(f"{name} must be positive definite, its smallest eigenvalue is {smallest:.6g}")
    return readonly_array(M)


def as_int(name: str, value, *, minimum: int | None = None, expected: str | None = None) -> int:
    """``value`` as a Python int, checking it is an integer (not a bool) and ``>= minimum``.

    Parameters
    ----------
    name : str
        Named in the message.
    value : object
    minimum : int, optional
        Smallest value allowed.
    expected : str, optional
        What the message says was expected (default: ``"a positive int"`` for ``minimum=1``,
        ``"an int >= minimum"`` otherwise).

    Raises
    ------
    InvalidValueError
        ``"{name} must be {expected}, got {value!r}"``.
    """
    if expected is None:
        expected = ("an int" if minimum is None else
                    "a positive int" if minimum == 1 else f"an int >= {minimum}")
    if isinstance(value, bool) or not isinstance(value, (Integral, np.integer)):
        raise InvalidValueError(f"{name} must be {expected}, got {value!r}")
    if minimum is not None and int(value) < minimum:
        raise InvalidValueError(f"{name} must be {expected}, got {int(value)}")
    return int(value)


def as_real(name: str, value, *, expected: str = "a real number") -> float:
    """``value`` as a Python float, checking it is a real number: an int, a float or a numpy
    integer or floating scalar (not a bool, a string or an array).

    Parameters
    ----------
    name : str
        Named in the message.
    value : object
    expected : str
        What the message says was expected.

    Raises
    ------
    InvalidValueError
        ``"{name} must be {expected}, got {value!r}"``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (Real, np.integer, np.floating)):
        raise InvalidValueError(f"{name} must be {expected}, got {value!r}")
    return float(value)


def check_threshold(threshold) -> float:
    """``threshold`` (kernel entries at or below it are dropped into the sink) as a float in ``[0, 1)``.

    Parameters
    ----------
    threshold : float
    """
    t = as_real("threshold", threshold, expected="a float in [0, 1)")
    if not (0.0 <= t < 1.0):
        raise InvalidValueError(f"threshold must be a float in [0, 1), got {threshold!r}")
    return t


def check_index_range(name: str, values: np.ndarray, size: int) -> None:
    """Every one of ``values`` (an int array) in ``0..size - 1``, else InvalidValueError naming ``name``.

    Parameters
    ----------
    name : str
    values : ndarray of int
    size : int
    """
    if values.size and (values.min() < 0 or values.max() >= size):
        raise InvalidValueError(f"{name} indices must lie in 0..{size - 1}")


def check_cells(cells, n_cells: int) -> np.ndarray:
    """``cells`` as a 1-D int64 array of flat cell indices in ``0..n_cells - 1``.

    Parameters
    ----------
    cells : array_like of int
    n_cells : int
    """
    c = np.asarray(cells)
    if c.ndim != 1 or (c.size and c.dtype.kind not in "iu"):
        raise ShapeError(f"cells must be a 1-D array of int cell indices, got {c.dtype} {c.shape}")
    check_index_range("cell", c, n_cells)
    return c.astype(np.int64)


def check_index(name: str, value, size: int) -> int:
    """``value`` as an int index in ``0..size - 1`` (``name`` in the message).

    Parameters
    ----------
    name : str
    value : int
    size : int
    """
    if isinstance(value, bool) or not isinstance(value, (Integral, np.integer)):
        raise InvalidValueError(f"{name} must be an int index, got {value!r}")
    if not 0 <= int(value) < size:
        raise InvalidValueError(f"{name} index {int(value)} is outside 0..{size - 1}")
    return int(value)


def _dim(d: int | None) -> str:
    return "*" if d is None else str(d)

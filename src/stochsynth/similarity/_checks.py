"""Argument checks shared by the similarity entry points (one-line errors naming the argument)."""

from __future__ import annotations

import numpy as np

from .._validation import as_matrix, as_positive_definite, as_vector
from ..errors import InvalidValueError, ShapeError
from ..model import check_linear_system as check_system
from ._verify import UNIT_ROUNDOFF, dominate_output, exact_gram, output_gap, product_error

__all__ = [
    "abar_of",
    "check_D",
    "check_deviation",
    "check_eps",
    "check_K",
    "check_system",
    "default_D",
    "output_widths",
]


def check_deviation(system, deviation) -> np.ndarray:
    dev = as_vector("deviation", deviation, system.n)
    if np.any(dev < 0):
        i = int(np.flatnonzero(dev < 0)[0])
        raise InvalidValueError(
            f"deviation is a per-axis half width and must be >= 0, got deviation[{i}] = {dev[i]}"
        )
    return dev


def check_eps(eps) -> tuple[np.ndarray, bool]:
    """The precisions as a vector and whether a scalar was given."""
    try:
        a = np.asarray(eps, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"eps must be a number or a vector of numbers, got {eps!r}") from exc
    if a.ndim > 1:
        raise ShapeError(f"eps must be a scalar or a 1-D vector of precisions, got shape {a.shape}")
    scalar = a.ndim == 0
    vec = as_vector("eps", a.reshape(-1))
    if vec.size == 0:
        raise ShapeError("eps must hold at least one precision, got shape (0,)")
    bad = np.flatnonzero(vec <= 0)
    if bad.size:
        raise InvalidValueError(f"eps must be > 0, got eps[{int(bad[0])}] = {vec[bad[0]]}")
    return vec, scalar


def check_K(system, K) -> np.ndarray | None:
    if K is None:
        return None
    return as_matrix("K", K, (system.m, system.n))


def abar_of(system, K) -> tuple[np.ndarray, float]:
    """``A + B K`` as computed and a bound on its round-off (``A`` and 0 without K)."""
    if K is None:
        return np.asarray(system.A), 0.0
    Abar = system.A + system.B @ K
    err = product_error(system.B, K) + UNIT_ROUNDOFF * float(np.linalg.norm(Abar))
    return Abar, err


def check_D(system, D) -> np.ndarray:
    """A given D: shape (n, n), symmetric, positive definite and certainly ``C^T C <= D``."""
    D = as_positive_definite("D", D, system.n)
    gap = output_gap(D, system.C)
    if gap < 0:
        raise InvalidValueError(
            f"D must satisfy C^T C <= D (eq:LMI_D) so that ||y - yh|| <= eps; the smallest "
            f"eigenvalue of D - C^T C is {gap:.6g} after round-off (must be >= 0)"
        )
    return D


def default_D(system) -> np.ndarray | None:
    """``C^T C`` when it is positive definite (the paper's D = I for C = I), else None.

    When ``C^T C`` is not computed exactly it is lifted by a multiple of I above its
    round-off bound, so that ``C^T C <= D`` holds for the exact product.
    """
    G, _ = exact_gram(system.C)
    G = 0.5 * (G + G.T)
    if float(np.linalg.eigvalsh(G)[0]) <= 1e-9 * max(1.0, float(np.linalg.norm(G, 2))):
        return None
    return dominate_output(G, system.C)


def output_widths(system) -> np.ndarray:
    """``|C| width(X)``: per output axis, the width of the bounding box of ``{C x : x in X}`` (the
    output range of the state box; exact, as each output is a linear form on a box)."""
    width = np.asarray(system.states.upper, dtype=float) - np.asarray(system.states.lower, dtype=float)
    return np.abs(np.asarray(system.C, dtype=float)) @ width

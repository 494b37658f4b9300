"""Formulas of Lemma A.1 (App. A): delta <-> r and the deviation vertices.  Derivations:
``docs/theory/similarity.md``."""

from __future__ import annotations

import math

import numpy as np
from scipy.special import erf, erfinv

from ..errors import InvalidValueError
from ..model.geometry import box_corner_offsets

__all__ = [
    "delta_from_r",
    "deviation_vertices",
    "half_vertices",
    "r_from_delta",
]

#: Relative rounding of delta upwards (scipy's erf is accurate to a few ulps).
DELTA_ROUND_UP = 1e-12
#: Relative rounding of r (from a delta) downwards.
R_ROUND_DOWN = 1e-13


def delta_from_r(r: float) -> float:
    """``delta = 2 Phi(r/2) - 1`` (Lemma A.1 solved for delta), rounded up.

    Parameters
    ----------
    r : float
        Bound on the norm of the noise shift, ``r >= 0``.

    Returns
    -------
    float
        The total-variation distance of ``N(0, I)`` and ``N(gamma, I)`` for ``||gamma|| = r``,
        increased by a relative ``1e-12`` so that floating point never rounds it down.
    """
    if not r >= 0:
        raise InvalidValueError(f"r must be >= 0, got {r}")
    if r == 0:
        return 0.0
    value = float(erf(r / (2.0 * math.sqrt(2.0))))
    return min(1.0, value * (1.0 + DELTA_ROUND_UP) + 5e-324)


def r_from_delta(delta: float) -> float:
    """``r = |2 Phi^{-1}((1 - delta)/2)|`` (the paper's formula), rounded down.

    Parameters
    ----------
    delta : float in [0, 1)

    Returns
    -------
    float
        The largest shift radius a deviation ``delta`` pays for (rounded down by a relative
        ``1e-13``, so ``delta_from_r(r_from_delta(d)) >= d``).
    """
    if not 0 <= delta < 1:
        raise InvalidValueError(f"delta must lie in [0, 1), got {delta}")
    return float(2.0 * math.sqrt(2.0) * erfinv(delta)) * (1.0 - R_ROUND_DOWN)


def deviation_vertices(deviation) -> np.ndarray:
    """All distinct vertices of the box ``[-deviation, deviation]``, shape ``(k, n)``.

    Parameters
    ----------
    deviation : array_like, shape (n,)
        Per-axis half width, ``>= 0``.
    """
    return np.unique(box_corner_offsets(deviation), axis=0)


def half_vertices(deviation) -> np.ndarray:
    """One vertex of each pair ``{beta, -beta}``: the contraction LMI is the same for both.

    Keeps the vertices whose first non-zero coordinate is positive (the origin when the box
    is a point).

    Parameters
    ----------
    deviation : array_like, shape (n,)
    """
    verts = deviation_vertices(deviation)
    nonzero = verts != 0
    if not np.any(nonzero):
        return verts[:1]
    first = np.argmax(nonzero, axis=1)
    keep = verts[np.arange(verts.shape[0]), first] > 0
    return verts[keep]

"""One axis: sound interval masses of a normal variable, tail half-widths, the ellipse radius."""

from __future__ import annotations

import math

import numpy as np
from scipy import special

__all__ = ["NORMAL_CDF_MARGIN", "ellipse_radius", "normal_interval_mass", "standard_normal_mass_upper", "tail_difference",
           "tail_halfwidth"]

#: Relative error allowance of the normal CDF, subtracted (times the larger tail value) per cell.
NORMAL_CDF_MARGIN = 1e-14
_SMALLEST_NORMAL = 2.0**-1022


# --------------------------------------------------------------------------------------------
# one axis
# --------------------------------------------------------------------------------------------
def tail_difference(za: np.ndarray, zb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``Phi(zb) - Phi(za)`` taken in the tail where both values are at most 1/2, and the larger one.

    ``sf(za) - sf(zb)`` for ``za > 0``, else ``cdf(zb) - cdf(za)`` (``scipy.special.ndtr``,
    exactly ``scipy.stats.norm.sf`` / ``cdf``); the larger value scales the error of the
    difference.

    Parameters
    ----------
    za, zb : ndarray
        Standardised interval ends, ``za <= zb``.

    Returns
    -------
    diff, larger : ndarray
    """
    sf_a, sf_b = special.ndtr(-za), special.ndtr(-zb)
    cdf_a, cdf_b = special.ndtr(za), special.ndtr(zb)
    use_upper = za > 0.0
    return np.where(use_upper, sf_a - sf_b, cdf_b - cdf_a), np.where(use_upper, sf_a, cdf_b)


def normal_interval_mass(a, b, sigma: float) -> np.ndarray:
    """``P(a <= w < b)`` for ``w ~ N(0, sigma^2)``, never more than the true value.

    Parameters
    ----------
    a, b : array_like
        Interval ends (broadcast together), ``a <= b``.
    sigma : float
        Standard deviation; ``0`` is the point mass at 0.

    Returns
    -------
    ndarray
        The difference is taken in the tail where both values are at most 1/2 and lowered by
        :data:`NORMAL_CDF_MARGIN` times the larger tail value, clipped at 0.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if sigma == 0.0:
        return ((a <= 0.0) & (0.0 < b)).astype(float)
    diff, larger = tail_difference(a / sigma, b / sigma)
    return np.maximum(diff - NORMAL_CDF_MARGIN * larger, 0.0)


def standard_normal_mass_upper(za: np.ndarray, zb: np.ndarray) -> np.ndarray:
    """``P(za <= w < zb)`` for ``w ~ N(0, 1)``, never less than the true value (clipped at 1): the
    upper counterpart of :func:`normal_interval_mass` (an interval MDP's upper masses).

    Parameters
    ----------
    za, zb : ndarray
        Standardised interval ends, ``za <= zb``.
    """
    diff, larger = tail_difference(za, zb)
    return np.minimum(np.maximum(diff, 0.0) + NORMAL_CDF_MARGIN * larger + _SMALLEST_NORMAL, 1.0)


def tail_halfwidth(sigma: float, h: float, truncation: float) -> int:
    """Half-width ``L`` (cells) with ``P(|w| > L h) <= truncation`` for ``w ~ N(0, sigma^2)``.

    Parameters
    ----------
    sigma : float
        Standard deviation of the axis.
    h : float
        Cell width.
    truncation : float
        Tail mass allowed outside ``[-L h, L h]``.
    """
    if sigma == 0.0:
        return 0
    z = -special.ndtri(truncation / 2.0)
    return int(math.ceil(z * sigma / h))


def ellipse_radius(truncation: float) -> float:
    """Mahalanobis radius ``r`` of a 2-D Gaussian with ``P(|w|_Sigma > r) = truncation``.

    Parameters
    ----------
    truncation : float
        Mass allowed outside the ellipse (``exp(-r^2 / 2)`` for two degrees of freedom).
    """
    return math.sqrt(2.0 * math.log(1.0 / truncation))

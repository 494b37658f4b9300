"""Directed rounding of the exported probabilities: ``1 - s`` and sums rounded down or up
(``docs/theory/export.md``)."""

from __future__ import annotations

import numpy as np

from .._numerics import UNIT_ROUNDOFF

__all__ = ["one_minus_down", "one_minus_up", "sum_down", "sum_up"]


def one_minus_down(s: np.ndarray) -> np.ndarray:
    """A float ``<= 1 - s`` (exactly) for floats ``s in [0, 1]``, at most one ulp below.

    ``1 - s`` is exact for ``s >= 1/2`` (Sterbenz) and within half an ulp of ``1 - s`` below.

    Parameters
    ----------
    s : ndarray
    """
    r = 1.0 - s
    return np.where(s < 0.5, np.nextafter(r, -np.inf), r)


def one_minus_up(s: np.ndarray) -> np.ndarray:
    """A float ``>= 1 - s`` (exactly) for floats ``s in [0, 1]`` (see :func:`one_minus_down`).

    Parameters
    ----------
    s : ndarray
    """
    r = 1.0 - s
    return np.where(s < 0.5, np.nextafter(r, np.inf), r)


def sum_up(total: np.ndarray, terms: np.ndarray) -> np.ndarray:
    """An upper bound of the exact sum of ``terms`` non-negative floats summed to ``total``.

    Any summation order errs by at most ``(n - 1) u`` times the sum (``u = 2^-53``).

    Parameters
    ----------
    total : ndarray
        Float sums.
    terms : ndarray of int
        Number of terms of each sum.
    """
    return np.nextafter(total * (1.0 + 2.0 * (terms + 1) * UNIT_ROUNDOFF), np.inf)


def sum_down(total: np.ndarray, terms: np.ndarray) -> np.ndarray:
    """A lower bound of the exact sum of ``terms`` non-negative floats summed to ``total``.

    Parameters
    ----------
    total : ndarray
    terms : ndarray of int
    """
    return np.maximum(np.nextafter(total * (1.0 - 2.0 * (terms + 1) * UNIT_ROUNDOFF), -np.inf), 0.0)

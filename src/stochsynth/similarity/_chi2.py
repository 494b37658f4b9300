"""Chi-squared tails from ``scipy.special``, the functions ``scipy.stats`` calls, without its
start-up (importing ``scipy.stats`` costs about 0.3 s of every run that builds a tube)."""

from __future__ import annotations

import numpy as np
from scipy import special

try:  # private: the ufunc scipy.stats.ncx2.sf calls
    from scipy.special._ufuncs import _ncx2_sf  # pyright: ignore[reportAttributeAccessIssue]
except ImportError:  # another scipy: ncx2_sf falls back on scipy.stats
    _ncx2_sf = None

__all__ = ["chi2_isf", "chi2_sf", "ncx2_sf"]


def chi2_sf(x, df):
    """``P(chi2_df > x)`` (``scipy.stats.chi2.sf``), 1 for ``x <= 0``.

    Parameters
    ----------
    x : array_like
    df : int
    """
    x = np.asarray(x, dtype=float)
    return np.where(x > 0.0, special.chdtrc(df, np.maximum(x, 0.0)), 1.0)[()]


def chi2_isf(q: float, df: int) -> float:
    """The ``x`` with ``P(chi2_df > x) = q`` (``scipy.stats.chi2.isf``).

    Parameters
    ----------
    q : float
        In ``(0, 1)``.
    df : int
    """
    return float(special.chdtri(df, q))


def ncx2_sf(x, df, nc):
    """``P(chi2_df(nc) > x)``, the non-central tail (``scipy.stats.ncx2.sf``: Boost's ufunc for
    ``nc != 0``, the central tail for ``nc = 0``), 1 for ``x <= 0`` and 0 at infinity.

    Parameters
    ----------
    x, nc : array_like
        Broadcast together; ``nc >= 0``.
    df : int
    """
    if _ncx2_sf is None:
        from scipy.stats import ncx2  # lazy: scipy.stats, ~0.3 s of every start-up (docs/architecture.md)

        return ncx2.sf(x, df, nc)
    x, nc = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(nc, dtype=float))
    inside = (x > 0.0) & np.isfinite(x)  # scipy.stats's support: 1 below it, 0 at infinity
    xs = np.where(inside, x, 1.0)
    with np.errstate(over="ignore"):
        tail = np.where(nc != 0.0, _ncx2_sf(xs, df, nc), special.chdtrc(df, xs))
    return np.where(inside, tail, np.where(x > 0.0, 0.0, 1.0))[()]

"""The bivariate normal CDF and sound rectangle masses on a corner lattice
(docs/theory/correlated_noise.md sections 3-5)."""

from __future__ import annotations

import math

import numpy as np
from scipy import special

from .._numerics import UNIT_ROUNDOFF
from ..errors import InvalidValueError

__all__ = ["BIVARIATE_CDF_ERROR", "BIVARIATE_MARGIN", "bivariate_normal_cdf", "bivariate_rectangle_masses", "correlation_error",
           "lattice_cdf"]

#: Absolute error bound of one :func:`bivariate_normal_cdf` value, argument rounding included.
BIVARIATE_CDF_ERROR = 4e-15
#: Subtracted from every bivariate rectangle mass: four corner errors plus the rounding of the
#: three subtractions of the inclusion-exclusion (for ``|rho| <= 0.99``; see
#: :func:`correlation_error` beyond).
BIVARIATE_MARGIN = 4 * BIVARIATE_CDF_ERROR + 3 * UNIT_ROUNDOFF
#: Units of round-off in ``rho`` and in the cancellation of ``k - rho h`` (Owen's formula), each
#: costing up to the density bound ``1 / (2 pi sqrt(1 - rho^2))`` per CDF value.
_CORRELATION_ULPS = 64
_ARG_CLIP = 40.0  # |h| > 40: Phi(-40) < 1e-300, clipping changes no value beyond the error bound
_PLACKETT_RHO = 0.925  # |rho| below: Gauss-Legendre on the Plackett integral; above: Owen's T
_PLACKETT_NODES = ((0.3, 6), (0.75, 12), (_PLACKETT_RHO, 20))
_CHUNK = 4096


# --------------------------------------------------------------------------------------------
# bivariate normal CDF
# --------------------------------------------------------------------------------------------
def bivariate_normal_cdf(h, k, rho: float) -> np.ndarray:
    """``Phi2(h, k; rho) = P(X <= h, Y <= k)`` for standard normals of correlation ``rho``.

    Vectorised.  For ``|rho| < 0.925``: Plackett's identity
    ``Phi2 = Phi(h) Phi(k) + (1 / 2 pi) int_0^asin(rho) exp(-(h^2 + k^2 - 2 h k sin t) / (2 cos^2 t)) dt``
    with 6, 12 or 20 Gauss-Legendre nodes (Drezner-Wesolowsky); otherwise Owen's formula with
    :func:`scipy.special.owens_t`.  Absolute error at most :data:`BIVARIATE_CDF_ERROR`
    (``docs/theory/correlated_noise.md``).

    Parameters
    ----------
    h, k : array_like
        Upper limits (broadcast together); clipped to ``[-40, 40]``.
    rho : float
        Correlation, ``|rho| < 1``.

    Returns
    -------
    ndarray
        Broadcast shape of ``h`` and ``k``.
    """
    rho = float(rho)
    if not abs(rho) < 1.0:
        raise InvalidValueError(f"rho must lie in (-1, 1), got {rho!r}")
    h, k = np.broadcast_arrays(np.asarray(h, dtype=float), np.asarray(k, dtype=float))
    shape = h.shape
    h = np.clip(h, -_ARG_CLIP, _ARG_CLIP).ravel() + 0.0  # + 0.0 turns -0.0 into +0.0
    k = np.clip(k, -_ARG_CLIP, _ARG_CLIP).ravel() + 0.0
    return _phi2(h, k, rho, special.ndtr(h), special.ndtr(k)).reshape(shape)


def _phi2(h: np.ndarray, k: np.ndarray, rho: float, ndtr_h: np.ndarray, ndtr_k: np.ndarray) -> np.ndarray:
    """``Phi2`` of flat clipped arguments, given their normal CDF values ``ndtr_h``, ``ndtr_k``."""
    if abs(rho) < _PLACKETT_RHO:
        return _phi2_plackett(h, k, rho, ndtr_h * ndtr_k)
    return _phi2_owen(h, k, rho, ndtr_h, ndtr_k)


def lattice_cdf(h, k, rho: float, corners=None) -> np.ndarray:
    """:func:`bivariate_normal_cdf` on the corner lattice ``(h[..., :, None], k[..., None, :])``.

    The same values, with the normal CDF of each edge computed once (a 1-D table per edge
    array, gathered) instead of once per corner: ``Phi(h) Phi(k)`` of Plackett's identity and
    ``Phi(h)/2 + Phi(k)/2`` of Owen's formula are the same products and sums of the same numbers.

    Parameters
    ----------
    h, k : array_like (..., E0), (..., E1)
        Standardised edges (the same leading batch shape).
    rho : float
    corners : ndarray of bool (..., E0, E1), optional
        Corners to evaluate; the others are 0.  Default: all.

    Returns
    -------
    ndarray (..., E0, E1)
    """
    rho = float(rho)
    if not abs(rho) < 1.0:
        raise InvalidValueError(f"rho must lie in (-1, 1), got {rho!r}")
    h = np.clip(np.asarray(h, dtype=float), -_ARG_CLIP, _ARG_CLIP) + 0.0
    k = np.clip(np.asarray(k, dtype=float), -_ARG_CLIP, _ARG_CLIP) + 0.0
    shape = h.shape + k.shape[-1:]
    h2, k2 = h.reshape(-1, h.shape[-1]), k.reshape(-1, k.shape[-1])
    ph, pk = special.ndtr(h2), special.ndtr(k2)
    if corners is None:
        full = (h2.shape[0], h2.shape[1], k2.shape[1])
        H, K = np.broadcast_to(h2[:, :, None], full).ravel(), np.broadcast_to(k2[:, None, :], full).ravel()
        PH, PK = np.broadcast_to(ph[:, :, None], full).ravel(), np.broadcast_to(pk[:, None, :], full).ravel()
        return _phi2(H, K, rho, PH, PK).reshape(shape)
    # flat corner index (b E0 + i) E1 + j: row b E0 + i of the h table, b E1 + j of the k table
    E0, E1 = h2.shape[1], k2.shape[1]
    flat = np.flatnonzero(corners)
    row = flat // E1
    col = (row // E0) * E1 + (flat - row * E1)
    F = np.zeros(int(np.prod(shape, dtype=np.int64)))
    F[flat] = _phi2(np.take(h2, row), np.take(k2, col), rho, np.take(ph, row), np.take(pk, col))
    return F.reshape(shape)


def _plackett_rule(rho: float):
    n = next(nodes for bound, nodes in _PLACKETT_NODES if abs(rho) < bound)
    x, w = np.polynomial.legendre.leggauss(n)
    top = math.asin(rho)
    t = top * (x + 1.0) / 2.0
    c2 = np.cos(t) ** 2
    return np.sin(t) / c2, 0.5 / c2, w * top / (4.0 * math.pi)


def _phi2_plackett(h: np.ndarray, k: np.ndarray, rho: float, out: np.ndarray) -> np.ndarray:
    """``out`` (``Phi(h) Phi(k)``, overwritten) plus the Gauss-Legendre sum of the Plackett integral."""
    if rho == 0.0 or h.size == 0:
        return out
    a, b, w = _plackett_rule(rho)
    coef = np.stack([a, -b], axis=1)  # exponent at node i: a_i h k - b_i (h^2 + k^2)
    n = min(_CHUNK, h.size)
    X, B = np.empty((2, n)), np.empty((a.size, n))
    for s in range(0, h.size, _CHUNK):
        e = min(h.size, s + _CHUNK)
        Xs, Bs = X[:, : e - s], B[:, : e - s]
        np.multiply(h[s:e], k[s:e], out=Xs[0])
        np.multiply(h[s:e], h[s:e], out=Xs[1])
        Xs[1] += k[s:e] * k[s:e]
        np.matmul(coef, Xs, out=Bs)
        np.exp(Bs, out=Bs)
        out[s:e] += w @ Bs
    return out


def _phi2_owen(h: np.ndarray, k: np.ndarray, rho: float, ndtr_h: np.ndarray, ndtr_k: np.ndarray) -> np.ndarray:
    """Owen (1956): ``Phi2 = Phi(h)/2 + Phi(k)/2 - T(h, a_h) - T(k, a_k) - beta``."""
    s = math.sqrt((1.0 - rho) * (1.0 + rho))
    with np.errstate(divide="ignore", invalid="ignore"):
        ah = (k - rho * h) / (h * s)
        ak = (h - rho * k) / (k * s)
    both0 = (h == 0.0) & (k == 0.0)
    ah[both0] = 0.0
    ak[both0] = 0.0
    beta = np.where((h * k > 0.0) | ((h * k == 0.0) & (h + k >= 0.0)), 0.0, 0.5)
    out = 0.5 * ndtr_h + 0.5 * ndtr_k - special.owens_t(h, ah) - special.owens_t(k, ak) - beta
    out[both0] = 0.25 + math.asin(rho) / (2.0 * math.pi)
    return out


def bivariate_rectangle_masses(cov2, edges0, edges1, *, radius: float | None = None, used=None) -> np.ndarray:
    """Sound masses of ``N(0, cov2)`` on the rectangles between consecutive edges.

    One :func:`bivariate_normal_cdf` value per lattice corner (:func:`lattice_cdf`), shared by
    the four rectangles around it (inclusion-exclusion); every mass is lowered by
    :data:`BIVARIATE_MARGIN` and clipped at 0, so none exceeds the true mass.

    Parameters
    ----------
    cov2 : array_like (2, 2)
        Positive-definite covariance.
    edges0, edges1 : array_like (..., E0), (..., E1)
        Increasing edges per axis, relative to the mean (the same leading batch shape).
    radius : float, optional
        Rectangles entirely outside the ellipse ``w^T cov2^-1 w <= radius^2`` get mass 0 and
        their corners are not evaluated (together they hold at most ``exp(-radius^2 / 2)``).
    used : pair of (ndarray of bool (..., E0 - 1), (..., E1 - 1), or None), optional
        The cells wanted per axis (None: all); the other rectangles get mass 0 and their corners
        are not evaluated (a wanted rectangle's mass does not depend on the others).

    Returns
    -------
    ndarray (..., E0 - 1, E1 - 1)
    """
    cov2 = np.asarray(cov2, dtype=float)
    s0, s1 = math.sqrt(cov2[0, 0]), math.sqrt(cov2[1, 1])
    rho = (float(cov2[0, 1]) / s0) / s1  # not c01 / (s0 s1): that product may underflow
    h = np.asarray(edges0, dtype=float) / s0
    k = np.asarray(edges1, dtype=float) / s1
    batch = h.shape[:-1]
    if k.shape[:-1] != batch:
        raise InvalidValueError(f"edges0 and edges1 need the same batch shape, got {h.shape} and {k.shape}")
    if used is not None and used[0] is None and used[1] is None:
        used = None
    need = _needed_rectangles(h, k, rho, radius, used)
    if need is not None and (used is not None or need.mean() < 0.8):  # else evaluating every corner is cheaper
        corners = np.zeros(batch + (h.shape[-1], k.shape[-1]), dtype=bool)
        for a in (slice(None, -1), slice(1, None)):
            for b in (slice(None, -1), slice(1, None)):
                corners[..., a, b] |= need
        F = lattice_cdf(h, k, rho, corners)
    else:
        F = lattice_cdf(h, k, rho)
    masses = np.diff(np.diff(F, axis=-1), axis=-2)
    masses -= BIVARIATE_MARGIN + 4.0 * correlation_error(rho)
    np.maximum(masses, 0.0, out=masses)
    if need is not None:
        masses *= need
    return masses


def _needed_rectangles(h: np.ndarray, k: np.ndarray, rho: float, radius: float | None, used) -> np.ndarray | None:
    """The rectangles to compute: inside the ellipse (when ``radius`` is given) and wanted (``used``)."""
    need = None if radius is None else _inside_ellipse(h, k, rho, float(radius))
    if used is not None:
        u0 = np.ones(h[..., 1:].shape, dtype=bool) if used[0] is None else np.asarray(used[0], dtype=bool)
        u1 = np.ones(k[..., 1:].shape, dtype=bool) if used[1] is None else np.asarray(used[1], dtype=bool)
        wanted = u0[..., :, None] & u1[..., None, :]
        need = wanted if need is None else need & wanted
    return need


def correlation_error(rho: float) -> float:
    """Extra absolute error of one CDF value from the rounding of ``rho`` and the cancellation
    in ``k - rho h``: ``64 u / (2 pi sqrt(1 - rho^2))`` (``d Phi2 / d rho = phi2 <= 1 / (2 pi
    sqrt(1 - rho^2))``, docs/theory/correlated_noise.md section 3): ``1.3e-15`` at ``rho = 0.5``,
    ``8e-15`` at ``0.99``, and what keeps the masses sound as ``|rho| -> 1``.

    Parameters
    ----------
    rho : float
    """
    return float(_CORRELATION_ULPS * UNIT_ROUNDOFF / (2.0 * math.pi * math.sqrt((1.0 - rho) * (1.0 + rho))))


def _inside_ellipse(h: np.ndarray, k: np.ndarray, rho: float, radius: float) -> np.ndarray:
    """Rectangles (standard units) that may meet the ellipse of Mahalanobis radius ``radius``.

    ``|w| >= |c| - max_vertex |w - c|`` (triangle inequality of the Mahalanobis norm), so a
    rectangle whose centre ``c`` is farther than ``radius`` plus its own radius is outside.
    The own radius ``((a^2 + b^2 + 2 |rho| a b) / (1 - rho^2))^(1/2)`` of half-widths ``a, b``
    grows with both, so the largest half-widths of a row bound it for the whole row.
    """
    inv = 1.0 / ((1.0 - rho) * (1.0 + rho))
    ch, ck = (h[..., :-1] + h[..., 1:]) / 2.0, (k[..., :-1] + k[..., 1:]) / 2.0
    a = np.max(h[..., 1:] - h[..., :-1], axis=-1, keepdims=True) / 2.0
    b = np.max(k[..., 1:] - k[..., :-1], axis=-1, keepdims=True) / 2.0
    own = np.sqrt((a * a + b * b + 2.0 * abs(rho) * a * b) * inv)
    reach = ((radius * (1.0 + 1e-12) + own) ** 2 / inv)[..., None]  # compare (1 - rho^2) q(c)
    q = (ch * ch)[..., :, None] + (ck * ck)[..., None, :]
    q -= (2.0 * rho) * ch[..., :, None] * ck[..., None, :]
    return q <= reach

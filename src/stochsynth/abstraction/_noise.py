"""Gaussian noise on the grid axes: sound cell masses (docs/notes/method.md section 2, eq:model_MLAbsLTI).

Per-axis interval masses, bivariate rectangle masses from one CDF value per corner of a
rectangle lattice, independent covariance blocks, truncation half-widths, and lower bounds on
the rectangle masses of correlated blocks of three or more axes.  A computed mass never
exceeds the true one.  Derivations and error bounds: ``docs/theory/correlated_noise.md``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import sparse, special
from scipy.sparse.csgraph import connected_components

from .._numerics import UNIT_ROUNDOFF
from .._validation import readonly_array
from ..errors import InvalidValueError

__all__ = [
    "NoiseModel",
    "normal_interval_mass",
    "tail_difference",
    "tail_halfwidth",
    "ellipse_radius",
    "bivariate_normal_cdf",
    "bivariate_rectangle_masses",
    "noise_blocks",
    "NORMAL_CDF_MARGIN",
    "BIVARIATE_CDF_ERROR",
    "BIVARIATE_MARGIN",
    "CONDITIONING_TOLERANCE",
    "correlation_error",
]

#: Relative error allowance of the normal CDF, subtracted (times the larger tail value) per cell.
NORMAL_CDF_MARGIN = 1e-14
#: Absolute error bound of one :func:`bivariate_normal_cdf` value, argument rounding included.
BIVARIATE_CDF_ERROR = 4e-15
#: Subtracted from every bivariate rectangle mass: four corner errors plus the rounding of the
#: three subtractions of the inclusion-exclusion (for ``|rho| <= 0.99``; see
#: :func:`correlation_error` beyond).
BIVARIATE_MARGIN = 4 * BIVARIATE_CDF_ERROR + 3 * UNIT_ROUNDOFF
#: Units of round-off in ``rho`` and in the cancellation of ``k - rho h`` (Owen's formula), each
#: costing up to the density bound ``1 / (2 pi sqrt(1 - rho^2))`` per CDF value.
_CORRELATION_ULPS = 64
#: Predicted relative mass lost per conditioning level of a block of 3+ correlated axes.
CONDITIONING_TOLERANCE = 1e-4
#: Most extra nodes per row on a conditioning axis.
MAX_NODES = 4096

_ARG_CLIP = 40.0  # |h| > 40: Phi(-40) < 1e-300, clipping changes no value beyond the error bound
_PLACKETT_RHO = 0.925  # |rho| below: Gauss-Legendre on the Plackett integral; above: Owen's T
_PLACKETT_NODES = ((0.3, 6), (0.75, 12), (_PLACKETT_RHO, 20))
_CHUNK = 4096
_TINY = 2.0**-1074  # the smallest subnormal
# Relative error of one conditioning term P^(I) exp(chord), allowed: |log B| <= 745 for a positive
# double; with log and exp within 4 ulp (8 u) the chord (two logs, a difference, a product, a sum,
# the end chosen by the computed slope's sign) is off by at most 31 u 745, exp by 8 u, the product
# with P^(I) by u (docs/theory/correlated_noise.md, section 6).
_TERM_ERROR = (64.0 * 745.0 + 10.0) * UNIT_ROUNDOFF
_COND_ENCLOSURE = 1e-9  # slack of the conditional-mean position (see _conditional_position)
_ROW_CHUNK_ENTRIES = 1 << 22  # floats per chunk of the conditioning bound's temporaries
_PHI13 = (6.0 * math.pi) ** 1.5 / math.sqrt(2.0 * math.pi)  # (int phi^(1/3))^3
_NODE_RANGE = 8.0  # equidistributed nodes within +-8 sigma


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
    if abs(rho) < _PLACKETT_RHO:
        out = _phi2_plackett(h, k, rho)
    else:
        out = _phi2_owen(h, k, rho)
    return out.reshape(shape)


def _plackett_rule(rho: float):
    n = next(nodes for bound, nodes in _PLACKETT_NODES if abs(rho) < bound)
    x, w = np.polynomial.legendre.leggauss(n)
    top = math.asin(rho)
    t = top * (x + 1.0) / 2.0
    c2 = np.cos(t) ** 2
    return np.sin(t) / c2, 0.5 / c2, w * top / (4.0 * math.pi)


def _phi2_plackett(h: np.ndarray, k: np.ndarray, rho: float) -> np.ndarray:
    out = special.ndtr(h) * special.ndtr(k)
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


def _phi2_owen(h: np.ndarray, k: np.ndarray, rho: float) -> np.ndarray:
    """Owen (1956): ``Phi2 = Phi(h)/2 + Phi(k)/2 - T(h, a_h) - T(k, a_k) - beta``."""
    s = math.sqrt((1.0 - rho) * (1.0 + rho))
    with np.errstate(divide="ignore", invalid="ignore"):
        ah = (k - rho * h) / (h * s)
        ak = (h - rho * k) / (k * s)
    both0 = (h == 0.0) & (k == 0.0)
    ah[both0] = 0.0
    ak[both0] = 0.0
    beta = np.where((h * k > 0.0) | ((h * k == 0.0) & (h + k >= 0.0)), 0.0, 0.5)
    out = 0.5 * special.ndtr(h) + 0.5 * special.ndtr(k) - special.owens_t(h, ah) - special.owens_t(k, ak) - beta
    out[both0] = 0.25 + math.asin(rho) / (2.0 * math.pi)
    return out


def bivariate_rectangle_masses(cov2, edges0, edges1, *, radius: float | None = None) -> np.ndarray:
    """Sound masses of ``N(0, cov2)`` on the rectangles between consecutive edges.

    One :func:`bivariate_normal_cdf` value per lattice corner, shared by the four rectangles
    around it (inclusion-exclusion); every mass is lowered by :data:`BIVARIATE_MARGIN` and
    clipped at 0, so none exceeds the true mass.

    Parameters
    ----------
    cov2 : array_like (2, 2)
        Positive-definite covariance.
    edges0, edges1 : array_like (..., E0), (..., E1)
        Increasing edges per axis, relative to the mean (the same leading batch shape).
    radius : float, optional
        Rectangles entirely outside the ellipse ``w^T cov2^-1 w <= radius^2`` get mass 0 and
        their corners are not evaluated (together they hold at most ``exp(-radius^2 / 2)``).

    Returns
    -------
    ndarray (..., E0 - 1, E1 - 1)
    """
    cov2 = np.asarray(cov2, dtype=float)
    s0, s1 = math.sqrt(cov2[0, 0]), math.sqrt(cov2[1, 1])
    rho = float(cov2[0, 1]) / (s0 * s1)
    h = np.asarray(edges0, dtype=float) / s0
    k = np.asarray(edges1, dtype=float) / s1
    batch = h.shape[:-1]
    if k.shape[:-1] != batch:
        raise InvalidValueError(f"edges0 and edges1 need the same batch shape, got {h.shape} and {k.shape}")
    corner_shape = batch + (h.shape[-1], k.shape[-1])
    need = None if radius is None else _inside_ellipse(h, k, rho, float(radius))
    if need is not None and need.mean() < 0.8:  # else evaluating every corner is cheaper
        corners = np.zeros(corner_shape, dtype=bool)
        for a in (slice(None, -1), slice(1, None)):
            for b in (slice(None, -1), slice(1, None)):
                corners[..., a, b] |= need
        F = np.zeros(corner_shape)
        H = np.broadcast_to(h[..., :, None], corner_shape)
        K = np.broadcast_to(k[..., None, :], corner_shape)
        F[corners] = bivariate_normal_cdf(H[corners], K[corners], rho)
    else:
        F = bivariate_normal_cdf(h[..., :, None], k[..., None, :], rho)
    masses = np.diff(np.diff(F, axis=-1), axis=-2)
    masses -= BIVARIATE_MARGIN + 4.0 * correlation_error(rho)
    np.maximum(masses, 0.0, out=masses)
    if need is not None:
        masses *= need
    return masses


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


# --------------------------------------------------------------------------------------------
# blocks of three or more correlated axes: conditioning bound
# --------------------------------------------------------------------------------------------
def _conditional_position(za: np.ndarray, zb: np.ndarray):
    """Position ``t = (E[z | za <= z < zb] - za) / (zb - za)`` of the conditional mean, enclosed.

    Returns ``(t_lo, t_hi)`` with ``t_lo <= t <= t_hi`` (standard normal ``z``): a three-term
    series for narrow intervals, else the ratio of density and CDF differences taken in the
    tail.  The enclosure covers the series remainder and the rounding of the ratio.
    """
    d = zb - za
    m = 0.5 * (za + zb)
    x = d * (1.0 + np.abs(m))
    narrow = x <= 0.05
    with np.errstate(divide="ignore", invalid="ignore"):
        series = 0.5 - m * d / 12.0 + d**3 * (m**3 + 2.0 * m) / 720.0
        mass = tail_difference(za, zb)[0]
        num = np.exp(-0.5 * za * za) - np.exp(-0.5 * zb * zb)
        ratio = (num / (math.sqrt(2.0 * math.pi) * mass) - za) / d
        slack = np.where(narrow, x**5, 64.0 * UNIT_ROUNDOFF * (1.0 + np.abs(m)) ** 2 / (d * d))
    t = np.where(narrow, series, ratio)
    bad = ~np.isfinite(t) | ~np.isfinite(slack) | (mass <= 0.0) & ~narrow
    t = np.where(bad, 0.5, t)
    slack = np.where(bad, 0.5, slack) + _COND_ENCLOSURE
    return np.clip(t - slack, 0.0, 1.0), np.clip(t + slack, 0.0, 1.0)


def _conditioning_plan(cov: np.ndarray, cells: tuple) -> list:
    """Axes to condition on, and the extra nodes per row, down to a 2-axis block.

    Returns a list of ``(axis, nodes)`` (axis in the current, shrinking block).  Besides the
    cell edges a row gets ``K`` nodes equidistributed for the density ``phi^(1/3)`` (the
    minimiser of ``sum_I P(I) |I|^2``); the chord-and-Jensen loss of the level is predicted as
    ``(2 / 12) kappa_j C / K^2`` relative mass with ``kappa_j = S_jj (S^-1)_jj - 1`` and
    ``C = (int phi^(1/3))^3 = (6 pi)^(3/2) / (2 pi)^(1/2)``; ``K`` is the smallest count meeting
    :data:`CONDITIONING_TOLERANCE` and the axis minimises the work of the level.
    """
    plan = []
    S = np.array(cov, dtype=float)
    counts = list(cells)
    while S.shape[0] > 2:
        kappa = np.maximum(np.diag(S) * np.diag(np.linalg.inv(S)) - 1.0, 0.0)
        extra = np.ceil(np.sqrt(kappa * 2.0 * _PHI13 / (12.0 * CONDITIONING_TOLERANCE)))
        extra = np.clip(extra, 1, MAX_NODES).astype(np.int64)
        others = np.array([np.prod([c + 1 for i, c in enumerate(counts) if i != j], dtype=float)
                           for j in range(S.shape[0])])
        work = (np.asarray(counts) + 1 + extra) * others
        j = int(np.argmin(work))
        plan.append((j, int(extra[j])))
        rest = [i for i in range(S.shape[0]) if i != j]
        S = S[np.ix_(rest, rest)] - np.outer(S[rest, j], S[j, rest]) / S[j, j]
        counts = [counts[i] for i in rest]
    return plan


def _conditioning_nodes(edges: np.ndarray, sigma: float, extra: int) -> tuple[np.ndarray, np.ndarray]:
    """Sorted nodes per row: the cell edges plus ``extra`` points equidistributed for ``phi^(1/3)``.

    Returns the nodes ``(R, E + extra)`` and the cell of each interval between consecutive
    nodes ``(R, E + extra - 1)``.  Points outside the window are clipped onto its ends (zero-width
    intervals, of mass 0).
    """
    R, E = edges.shape
    root3 = math.sqrt(3.0)
    u = np.linspace(special.ndtr(-_NODE_RANGE / root3), special.ndtr(_NODE_RANGE / root3), extra + 2)[1:-1]
    pts = np.clip(sigma * root3 * special.ndtri(u)[None, :], edges[:, :1], edges[:, -1:])
    nodes = np.concatenate([edges, pts], axis=1)
    is_edge = np.concatenate([np.ones((R, E), dtype=np.int64), np.zeros((R, extra), dtype=np.int64)], axis=1)
    order = np.argsort(nodes, axis=1, kind="stable")  # edges before equal points
    nodes = np.take_along_axis(nodes, order, axis=1)
    cell = np.cumsum(np.take_along_axis(is_edge, order, axis=1), axis=1)[:, :-1] - 1
    return nodes, np.clip(cell, 0, E - 2)


def _chord_terms(B: np.ndarray, P: np.ndarray, t_lo: np.ndarray, t_hi: np.ndarray) -> np.ndarray:
    """``P(I) min_{t in {t_lo, t_hi}} B(a)^(1 - t) B(b)^t`` per sub-interval ``I = [a, b]``.

    ``B`` is ``(R, nodes, ...)`` at the nodes, ``P``, ``t_lo`` and ``t_hi`` are ``(R, nodes - 1)``;
    a zero ``B`` gives 0.  Each computed term exceeds its exact value (for these inputs) by at most
    the relative :data:`_TERM_ERROR` plus ``8 * 2^-1074``.
    """
    extra_dims = (1,) * (B.ndim - 2)
    t_lo, t_hi = t_lo.reshape(t_lo.shape + extra_dims), t_hi.reshape(t_hi.shape + extra_dims)
    with np.errstate(divide="ignore"):
        logB = np.log(B)
    with np.errstate(invalid="ignore"):
        L0 = logB[:, :-1]
        slope = logB[:, 1:] - L0  # the chord is linear in t: its minimum is at an end
        chord = np.where(slope > 0.0, t_lo, t_hi) * slope
        chord += L0
        part = np.exp(chord, out=chord)
    part = np.fmax(part, 0.0, out=part)  # NaN (a zero node mass) -> 0
    part *= P.reshape(P.shape + extra_dims)
    return part


def _sum_down(terms: np.ndarray, starts: np.ndarray, term_error: float) -> np.ndarray:
    """Sums of the runs ``terms[starts[i]:starts[i + 1]]`` (axis 0), never above the exact sums.

    Each non-negative computed term may exceed its exact value by the relative ``term_error``
    plus ``8 * 2^-1074`` (ulps of a subnormal result).  A run of ``n`` terms, summed in any
    order, adds at most ``(n - 1) u / (1 - (n - 1) u)`` relative; the sum is multiplied by
    ``1 - 2 (term_error + (n + 4) u)`` (which also covers that product's and this factor's
    rounding), lowered by ``(8 n + 1) 2^-1074`` and clipped at 0
    (``docs/theory/correlated_noise.md``, section 6).
    Every run must be non-empty (``np.add.reduceat`` returns one term for an empty one).
    """
    summed = np.add.reduceat(terms, starts, axis=0)
    n = np.diff(starts, append=terms.shape[0]).astype(float)
    shape = (-1,) + (1,) * (terms.ndim - 1)
    summed *= (1.0 - 2.0 * (term_error + (n + 4.0) * UNIT_ROUNDOFF)).reshape(shape)
    summed -= ((8.0 * n + 1.0) * _TINY).reshape(shape)
    return np.fmax(summed, 0.0, out=summed)


def _conditioned_masses(cov: np.ndarray, edges: list, plan: list, radius: float) -> np.ndarray:
    """Lower bounds on the rectangle masses of ``N(0, cov)`` (3+ axes) by conditioning.

    ``P(w in Q) = int_{Q_j} p_j(v) B(v) dv`` with ``B(v)`` the mass of the other sides under the
    conditional law ``N(c v, S_c)``.  ``log B`` is concave, so on each sub-interval ``I`` of a
    cell ``B >= B(a)^(1-t) B(b)^t`` (chord of ``log B``) and, by Jensen,
    ``int_I p_j B >= P(I) B(a)^(1 - tbar) B(b)^tbar`` with ``tbar`` the position of the
    conditional mean (taken at the worse end of its enclosure).  ``B`` at the nodes is a lower
    bound itself (recursively, down to the exact bivariate masses).
    """
    n = cov.shape[0]
    if n == 2:
        return bivariate_rectangle_masses(cov, edges[0], edges[1], radius=radius)
    j, extra = plan[0]
    rest = [i for i in range(n) if i != j]
    Sjj = float(cov[j, j])
    sig = math.sqrt(Sjj)
    c = cov[rest, j] / Sjj
    Sc = cov[np.ix_(rest, rest)] - np.outer(cov[rest, j], cov[j, rest]) / Sjj
    ej = np.asarray(edges[j], dtype=float)
    R, E = ej.shape
    nodes, cell = _conditioning_nodes(ej, sig, extra)
    n_nodes = nodes.shape[1]
    inner_edges = [(np.asarray(edges[i], dtype=float)[:, None, :] - ci * nodes[:, :, None]).reshape(R * n_nodes, -1)
                   for i, ci in zip(rest, c)]
    inner = _conditioned_masses(Sc, inner_edges, plan[1:], radius)
    inner = inner.reshape((R, n_nodes) + inner.shape[1:])
    lo, hi = nodes[:, :-1], nodes[:, 1:]
    P = normal_interval_mass(lo, hi, sig)
    t_lo, t_hi = _conditional_position(lo / sig, hi / sig)
    part = _chord_terms(inner, P, t_lo, t_hi)
    # sum the sub-intervals of each cell: the cell index is monotone along a row
    w = E - 1
    key = (np.arange(R)[:, None] * w + cell).ravel()
    starts = np.searchsorted(key, np.arange(R * w))
    summed = _sum_down(part.reshape((R * (n_nodes - 1),) + inner.shape[2:]), starts, _TERM_ERROR)
    return np.moveaxis(summed.reshape((R, w) + inner.shape[2:]), 1, 1 + j)


# --------------------------------------------------------------------------------------------
# covariance blocks and the noise model
# --------------------------------------------------------------------------------------------
def noise_blocks(cov) -> list[tuple[int, ...]]:
    """Independent blocks (sorted axis tuples) of a covariance: components of its non-zero graph.

    Parameters
    ----------
    cov : array_like (n, n)
    """
    pattern = sparse.csr_matrix(np.asarray(cov) != 0.0)
    n_comp, labels = connected_components(pattern, directed=False)
    return [tuple(int(i) for i in np.flatnonzero(labels == c)) for c in range(n_comp)]


class NoiseModel:
    """The successor noise ``N(0, cov)`` in grid coordinates, split into independent blocks.

    Parameters
    ----------
    cov : array_like (d, d)
        Noise covariance ``Bw Bw^T``.
    truncation : float
        Per-axis tail mass allowed outside a window; correlated pairs also drop the rectangles
        outside the ellipse of mass ``truncation`` (:func:`ellipse_radius`).

    Attributes
    ----------
    cov : ndarray (d, d), read-only
    sigma : ndarray (d,), read-only
        Per-axis standard deviations.
    blocks : tuple of tuple of int
        Axes of the independent blocks (connected components of the non-zero pattern).
    truncation : float
    radius : float
        Mahalanobis radius of the ellipse for correlated pairs.
    """

    def __init__(self, cov, truncation: float):
        cov = np.asarray(cov, dtype=float)
        self.cov = readonly_array(cov)
        self.sigma = readonly_array(np.sqrt(np.clip(np.diag(cov), 0.0, None)))
        self.blocks = tuple(noise_blocks(cov))
        self.truncation = float(truncation)
        self.radius = ellipse_radius(self.truncation)
        for blk in self.blocks:
            if len(blk) >= 2:
                sub = cov[np.ix_(blk, blk)]
                if np.linalg.eigvalsh(sub).min() <= 0.0:
                    raise InvalidValueError(
                        f"noise covariance block on axes {blk} is singular; a correlated block must be "
                        "positive definite"
                    )

    @property
    def dim(self) -> int:
        return int(self.cov.shape[0])

    @property
    def is_diagonal(self) -> bool:
        """Whether every block is a single axis (a product of per-axis masses)."""
        return all(len(b) == 1 for b in self.blocks)

    def halfwidths(self, h) -> tuple[int, ...]:
        """Window half-width per axis (cells of width ``h``), see :func:`tail_halfwidth`.

        Parameters
        ----------
        h : array_like (d,)
            Cell widths.
        """
        return tuple(tail_halfwidth(float(self.sigma[i]), float(h[i]), self.truncation) for i in range(self.dim))

    def block_masses(self, block: tuple, edges: list) -> np.ndarray:
        """Sound rectangle masses of one block.

        Parameters
        ----------
        block : tuple of int
            One of :attr:`blocks`.
        edges : list of ndarray (R, E_a)
            Increasing cell edges relative to the mean, one array per axis of the block.

        Returns
        -------
        ndarray (R, E_a0 - 1, ...)
        """
        if len(block) == 1:
            e = np.asarray(edges[0], dtype=float)
            return normal_interval_mass(e[:, :-1], e[:, 1:], float(self.sigma[block[0]]))
        cov = self.cov[np.ix_(block, block)]
        if len(block) == 2:
            return bivariate_rectangle_masses(cov, edges[0], edges[1], radius=self.radius)
        edges = [np.asarray(e, dtype=float) for e in edges]
        cells = tuple(e.shape[1] - 1 for e in edges)
        plan = _conditioning_plan(cov, cells)
        R = edges[0].shape[0]
        per_row = max(1, self._conditioning_entries(plan, cells))
        step = max(1, _ROW_CHUNK_ENTRIES // per_row)
        parts = [_conditioned_masses(cov, [e[r:r + step] for e in edges], plan, self.radius)
                 for r in range(0, R, step)]
        return np.concatenate(parts, axis=0) if len(parts) > 1 else parts[0]

    def window_masses(self, edges: list) -> np.ndarray:
        """Rectangle masses of the whole window: the product over the blocks.

        Parameters
        ----------
        edges : list of ndarray (R, E_i)
            Cell edges relative to the mean, one array per grid axis.

        Returns
        -------
        ndarray (R, E_0 - 1, ..., E_{d-1} - 1)
        """
        d = self.dim
        R = np.asarray(edges[0]).shape[0]
        masses = np.ones((R,) + (1,) * d)
        for blk in self.blocks:
            part = self.block_masses(blk, [edges[a] for a in blk])
            shape = [R] + [1] * d
            for a in blk:
                shape[1 + a] = np.asarray(edges[a]).shape[1] - 1
            masses = masses * part.reshape(shape)
        return masses

    def cdf_evaluations(self, n_rows: int, cells) -> int:
        """Bivariate CDF evaluations of :meth:`window_masses` for ``n_rows`` rows (upper bound).

        Parameters
        ----------
        n_rows : int
            Rows (windows) computed.
        cells : sequence of int
            Window cells per axis.
        """
        total = 0
        for blk in self.blocks:
            sub = tuple(int(cells[a]) for a in blk)
            if len(blk) == 2:
                total += (sub[0] + 1) * (sub[1] + 1)
            elif len(blk) > 2:
                plan = _conditioning_plan(self.cov[np.ix_(blk, blk)], sub)
                total += self._conditioning_evaluations(plan, sub)
        return int(n_rows) * total

    def temporary_floats(self, n_rows: int, cells) -> int:
        """Floats alive at once while :meth:`window_masses` computes ``n_rows`` rows (estimate).

        Parameters
        ----------
        n_rows : int
        cells : sequence of int
            Window cells per axis.
        """
        total = 0
        for blk in self.blocks:
            sub = tuple(int(cells[a]) for a in blk)
            if len(blk) == 2:
                total += 3 * int(n_rows) * (sub[0] + 1) * (sub[1] + 1)  # corners, masks, masses
            elif len(blk) > 2:
                per_row = self._conditioning_entries(_conditioning_plan(self.cov[np.ix_(blk, blk)], sub), sub)
                total += min(int(n_rows) * per_row, max(per_row, _ROW_CHUNK_ENTRIES))  # chunked rows
        return total

    @staticmethod
    def _conditioning_evaluations(plan: list, cells: tuple) -> int:
        counts = list(cells)
        rows = 1
        for j, extra in plan:
            rows *= counts[j] + 1 + extra
            counts.pop(j)
        return rows * (counts[0] + 1) * (counts[1] + 1)

    @classmethod
    def _conditioning_entries(cls, plan: list, cells: tuple) -> int:
        """Floats alive per row of the conditioning bound (the deepest level dominates)."""
        return 4 * cls._conditioning_evaluations(plan, cells)

"""Blocks of three or more correlated axes: the conditioning lower bound of their rectangle
masses (docs/theory/correlated_noise.md section 6)."""

from __future__ import annotations

import math

import numpy as np
from scipy import special

from .._numerics import UNIT_ROUNDOFF, unit_scale
from ._bivariate import bivariate_rectangle_masses
from ._normal import normal_interval_mass, tail_difference

__all__ = ["CONDITIONING_TOLERANCE", "MAX_NODES", "conditioning_rounding_loss", "gaussian_tv_bound"]

#: Predicted relative mass lost per conditioning level of a block of 3+ correlated axes.
CONDITIONING_TOLERANCE = 1e-4
#: Most extra nodes per row on a conditioning axis.
MAX_NODES = 4096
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
    with np.errstate(divide="ignore"):
        logB = np.log(B)
    return _chord_of_logs(logB[:, :-1], logB[:, 1:], P.reshape(P.shape + extra_dims),
                          t_lo.reshape(t_lo.shape + extra_dims), t_hi.reshape(t_hi.shape + extra_dims))


def _chord_of_logs(L0: np.ndarray, L1: np.ndarray, P: np.ndarray, t_lo: np.ndarray, t_hi: np.ndarray) -> np.ndarray:
    """:func:`_chord_terms` from ``log B`` at the two ends (``P``, ``t_lo``, ``t_hi`` broadcast)."""
    with np.errstate(invalid="ignore"):
        slope = L1 - L0  # the chord is linear in t: its minimum is at an end
        chord = np.where(slope > 0.0, t_lo, t_hi) * slope
        chord += L0
        part = np.exp(chord, out=chord)
    part = np.fmax(part, 0.0, out=part)  # NaN (a zero node mass) -> 0
    part *= P
    return part


def _sum_down(terms: np.ndarray, starts: np.ndarray, term_error: float, counts=None) -> np.ndarray:
    """Sums of the runs ``terms[starts[i]:starts[i + 1]]`` (axis 0), never above the exact sums.

    Each non-negative computed term may exceed its exact value by the relative ``term_error``
    plus ``8 * 2^-1074`` (ulps of a subnormal result).  A run of ``n`` terms, summed in any
    order, adds at most ``(n - 1) u / (1 - (n - 1) u)`` relative; the sum is multiplied by
    ``1 - 2 (term_error + (n + 4) u)`` (which also covers that product's and this factor's
    rounding), lowered by ``(8 n + 1) 2^-1074`` and clipped at 0
    (``docs/theory/correlated_noise.md``, section 6).
    Every run must be non-empty (``np.add.reduceat`` returns one term for an empty one).
    ``counts`` (default: the run lengths) is the ``n`` of each run where terms known to be exactly 0
    were left out of it.
    """
    summed = np.add.reduceat(terms, starts, axis=0)
    n = np.diff(starts, append=terms.shape[0]).astype(float) if counts is None else np.asarray(counts, dtype=float)
    shape = (-1,) + (1,) * (terms.ndim - 1)
    summed *= (1.0 - 2.0 * (term_error + (n + 4.0) * UNIT_ROUNDOFF)).reshape(shape)
    summed -= ((8.0 * n + 1.0) * _TINY).reshape(shape)
    return np.fmax(summed, 0.0, out=summed)


def gaussian_tv_bound(cov: np.ndarray, error: np.ndarray) -> float:
    """An upper bound on the total variation between ``N(0, cov)`` and ``N(0, cov + D)`` for every
    ``|D| <= error`` (entrywise): ``1.5 min(1, ||D||_F / lambda)`` (Devroye, Mehrabian and Reddad,
    2018, Thm. 1.1, with ``||S^-1/2 D S^-1/2||_F <= ||D||_F / lambda_min(S)``), ``lambda`` a lower
    bound of the smallest eigenvalue of either (that of ``cov`` less ``||D||_F`` and the
    eigensolver's ``8 m u ||cov||_F``); 1.5 when no positive ``lambda`` is certain.

    Parameters
    ----------
    cov : ndarray (m, m)
        Symmetric.
    error : ndarray (m, m)
        Entrywise bound on the difference of the two covariances.
    """
    m = cov.shape[0]
    if not np.any(error):
        return 0.0
    # the bound is the same for cov and error scaled together: scale by a power of two to unit
    # size, so that the squares neither underflow nor overflow
    scale = unit_scale(float(np.max(np.abs(cov))))
    cov, error = cov * scale, error * scale
    drift = float(np.sqrt(np.sum(np.square(error)))) * (1.0 + 8.0 * UNIT_ROUNDOFF)
    if not drift > 0.0:  # error below the subnormals after the scaling: it cannot be represented
        drift = m * _TINY
    size = float(np.sqrt(np.sum(np.square(cov))))
    lam = float(np.linalg.eigvalsh(cov)[0]) - drift - 8.0 * m * UNIT_ROUNDOFF * size
    if not lam > 0.0:
        return 1.5
    return min(1.5, 1.5 * drift / lam * (1.0 + 8.0 * UNIT_ROUNDOFF))


def conditioning_rounding_loss(cov: np.ndarray, j: int, Sc: np.ndarray, c: np.ndarray, edges: list,
                               nodes: np.ndarray) -> np.ndarray:
    """How far a rectangle mass of the computed conditional law may lie above the exact one, per node window.

    The level conditions ``N(0, cov)`` on axis ``j``: exactly, ``w_rest | w_j = v ~ N(c v, S_c)``
    with ``c = cov[rest, j] / cov[j, j]`` and ``S_c`` the Schur complement.  The computed ``Sc``
    (``cov_rr - c cov_jr``) differs from ``S_c`` by at most ``4 u (|cov_rr| + |c| |cov_jr|) + 3 *
    2^-1074`` entrywise (the quotient ``c``, a product and a difference), which moves a rectangle's mass by at most the total
    variation :func:`gaussian_tv_bound`; the computed edges ``e_i - c_i v`` lie within
    ``eps_i = u (|e_i| + 3.01 |c_i| |v|)`` of the exact ones (``c_i``, the product and the
    difference each rounded once), and moving a face by ``eps_i`` moves the mass by at most
    ``eps_i`` times the marginal density bound ``1 / sqrt(2 pi S_c,ii)``.  Returns the sum over
    the two faces of every axis and the total variation, rounded up (``inf``: no positive
    ``S_c,ii`` is certain).  docs/theory/correlated_noise.md, section 6.

    Parameters
    ----------
    cov : ndarray (n, n)
        The level's covariance, taken as exact.
    j : int
        The axis conditioned on.
    Sc, c : ndarray
        The computed Schur complement ``(n - 1, n - 1)`` and regression coefficients ``(n - 1,)``.
    edges : list of ndarray (..., E_i)
        The cell edges of each window, one array per axis of the level (``edges[j]`` not used).
    nodes : ndarray (...)
        The conditioning node ``v`` of each window (broadcast against the edges' leading shape).

    Returns
    -------
    ndarray
        The loss per window (the broadcast leading shape).
    """
    n = cov.shape[0]
    rest = [i for i in range(n) if i != j]
    a = np.abs(cov[rest, j])
    # c (one quotient), its product with S_jr and the difference: u each, relative, and an ulp of a
    # subnormal each where a result underflows
    error = 4.0 * UNIT_ROUNDOFF * (np.abs(cov[np.ix_(rest, rest)]) + np.outer(a / float(cov[j, j]), a)) + 3.0 * _TINY
    tv = gaussian_tv_bound(Sc, error)
    v = np.abs(np.asarray(nodes, dtype=float))
    faces = np.zeros(())
    for k, i in enumerate(rest):
        e_max = np.max(np.abs(np.asarray(edges[i], dtype=float)), axis=-1, initial=0.0)
        eps = UNIT_ROUNDOFF * (e_max + 3.01 * abs(float(c[k])) * v) + _TINY
        variance = float(Sc[k, k]) - float(error[k, k])
        if not variance > 0.0:
            return np.full(np.shape(faces + eps), math.inf)
        faces = faces + 2.0 * eps / math.sqrt(2.0 * math.pi * variance)
    return (tv + faces) * (1.0 + 8.0 * UNIT_ROUNDOFF) + 4.0 * UNIT_ROUNDOFF


def _conditioned_masses(cov: np.ndarray, edges: list, plan: list, radius: float, used=None) -> np.ndarray:
    """Lower bounds on the rectangle masses of ``N(0, cov)`` (3+ axes) by conditioning.

    ``P(w in Q) = int_{Q_j} p_j(v) B(v) dv`` with ``B(v)`` the mass of the other sides under the
    conditional law ``N(c v, S_c)``.  ``log B`` is concave, so on each sub-interval ``I`` of a
    cell ``B >= B(a)^(1-t) B(b)^t`` (chord of ``log B``) and, by Jensen,
    ``int_I p_j B >= P(I) B(a)^(1 - tbar) B(b)^tbar`` with ``tbar`` the position of the
    conditional mean (taken at the worse end of its enclosure).  ``B`` at the nodes is a lower
    bound itself (recursively, down to the exact bivariate masses).  ``used`` (per axis, the
    cells wanted per row) restricts the work to the wanted cells (the others get 0): a cell's
    bound reads only its own sub-intervals and inner rectangles.  ``B`` is computed once per
    distinct node window (the node and the row's inner edges and wanted cells).
    """
    n = cov.shape[0]
    if n == 2:
        return bivariate_rectangle_masses(cov, edges[0], edges[1], radius=radius, used=used)
    step = _ConditioningStep(cov, plan[0], [np.asarray(e, dtype=float) for e in edges], used)
    inner = _conditioned_masses(step.Sc, step.inner_edges, plan[1:], radius, step.inner_used)
    # masses of the computed conditional law -> lower bounds for the exact one (the rounding of
    # Sc, c and the shifted edges)
    loss = conditioning_rounding_loss(cov, step.j, step.Sc, step.c, step.window_edges, step.window_nodes)
    inner = np.fmax(inner - loss.reshape(loss.shape + (1,) * (inner.ndim - 1)), 0.0)
    return np.moveaxis(step.cell_sums(inner), 1, 1 + step.j)


def _conditioned_evaluations(cov: np.ndarray, edges: list, plan: list, used=None) -> int:
    """Bivariate CDF values :func:`_conditioned_masses` computes (ellipse trimming aside): the corners
    of the wanted rectangles of every distinct node window of the last level."""
    if cov.shape[0] == 2:
        return pair_corners(edges[0].shape, edges[1].shape, used)
    step = _ConditioningStep(cov, plan[0], [np.asarray(e, dtype=float) for e in edges], used)
    if cov.shape[0] == 3:  # the pair's count reads the shapes only
        shapes = [(step.window_rows.size, edges[i].shape[1]) for i in step.rest]
        return pair_corners(shapes[0], shapes[1], step.inner_used)
    return _conditioned_evaluations(step.Sc, step.inner_edges, plan[1:], step.inner_used)


def pair_corners(shape0: tuple, shape1: tuple, used=None) -> int:
    """Corners of the wanted rectangles of a batch of pair windows (edges of shapes ``shape0``,
    ``shape1``; ``used`` as in :func:`bivariate_rectangle_masses`, all when omitted)."""
    if used is None or all(u is None for u in used):
        return int(np.prod(shape0[:-1], dtype=np.int64)) * shape0[-1] * shape1[-1]
    per_axis = []
    for u, shape in zip(used, (shape0, shape1)):
        u = np.ones(shape[:-1] + (shape[-1] - 1,), dtype=bool) if u is None else np.asarray(u, dtype=bool)
        edge = np.zeros(u.shape[:-1] + (u.shape[-1] + 1,), dtype=bool)
        edge[..., :-1] |= u
        edge[..., 1:] |= u
        per_axis.append(edge.sum(axis=-1, dtype=np.int64))
    return int(np.sum(per_axis[0] * per_axis[1]))


class _ConditioningStep:
    """One level of the conditioning bound: the axis ``j``, the conditional law, the nodes per row,
    the wanted sub-intervals and the distinct node windows whose inner masses are needed.

    Parameters
    ----------
    cov : ndarray (n, n)
    axis_plan : tuple (int, int)
        The axis conditioned on and its extra nodes (:func:`_conditioning_plan`).
    edges : list of ndarray (R, E_i)
    used : list of (ndarray of bool (R, E_i - 1) or None), optional
        The wanted cells per axis (None: all).
    """

    def __init__(self, cov: np.ndarray, axis_plan: tuple, edges: list, used):
        j, extra = axis_plan
        n = cov.shape[0]
        self.j, self.edges = j, edges
        rest = [i for i in range(n) if i != j]
        Sjj = float(cov[j, j])
        self.sig = math.sqrt(Sjj)
        self.c = cov[rest, j] / Sjj
        self.Sc = cov[np.ix_(rest, rest)] - np.outer(self.c, cov[j, rest])  # c first: no product of two small entries
        ej = edges[j]
        self.R, E = ej.shape
        self.nodes, self.cell = _conditioning_nodes(ej, self.sig, extra)
        # sub-intervals of positive width in wanted cells (the others' terms are exactly 0 or not wanted)
        self.wanted = self.nodes[:, 1:] > self.nodes[:, :-1]
        used = [None] * n if used is None else list(used)
        if used[j] is not None:
            self.wanted &= np.take_along_axis(np.asarray(used[j], dtype=bool), self.cell, axis=1)
        inner_used = None if all(used[i] is None for i in rest) else [
            np.ones(edges[i][:, 1:].shape, dtype=bool) if used[i] is None else np.asarray(used[i], dtype=bool)
            for i in rest]
        groups = _row_groups([edges[i] for i in rest] + (inner_used or []))
        rows, v, self.window = _node_windows(self.nodes, self.wanted, groups)
        # per distinct window: its row and its node (the rounding loss of the window, the inner edges)
        self.window_rows, self.window_nodes, self.rest = rows, v, rest
        self.inner_used = None if inner_used is None else [u[rows] for u in inner_used]

    @property
    def window_edges(self) -> list:
        """The edges of each distinct window's row, per axis (the conditioning axis's left empty)."""
        return [np.zeros((self.window_rows.size, 0)) if i == self.j else e[self.window_rows]
                for i, e in enumerate(self.edges)]

    @property
    def inner_edges(self) -> list:
        """The edges of each distinct window's conditional law, ``e_i - c_i v`` per other axis."""
        v = self.window_nodes[:, None]
        return [self.edges[i][self.window_rows] - ci * v for i, ci in zip(self.rest, self.c)]

    def cell_sums(self, inner: np.ndarray) -> np.ndarray:
        """The bound per (row, cell of axis ``j``) from the inner masses of the distinct windows:
        ``(R, E_j - 1) + inner.shape[1:]``, 0 outside the wanted cells."""
        R, w = self.R, self.edges[self.j].shape[1] - 1
        out = np.zeros((R * w,) + inner.shape[1:])
        ri, mi = np.nonzero(self.wanted)
        if ri.size == 0:
            return out.reshape((R, w) + inner.shape[1:])
        part = self._terms(inner, ri, mi)
        # sum the sub-intervals of each cell (the cell index is monotone along a row); a cell's n
        # counts all its sub-intervals, those of zero width (terms exactly 0) included
        key_all = np.arange(R)[:, None] * w + self.cell
        counts = np.bincount(key_all.ravel(), minlength=R * w)
        present, starts = np.unique(key_all[ri, mi], return_index=True)
        out[present] = _sum_down(part, starts, _TERM_ERROR, counts[present])
        return out.reshape((R, w) + inner.shape[1:])

    def _terms(self, inner: np.ndarray, ri: np.ndarray, mi: np.ndarray) -> np.ndarray:
        """The chord terms of the wanted sub-intervals ``(ri, mi)`` (row, position), each distinct pair of
        end windows once: equal end windows have equal nodes, hence equal ``P(I)``, ``tbar`` and ``B``."""
        a, b = self.window[ri, mi], self.window[ri, mi + 1]
        pair, first, inverse = np.unique(a * inner.shape[0] + b, return_index=True, return_inverse=True)
        if pair.size > 0.8 * a.size:  # hardly any shared: the gather would cost more than it saves
            first, inverse = np.arange(a.size), None
        lo, hi = self.nodes[ri[first], mi[first]], self.nodes[ri[first], mi[first] + 1]
        P = normal_interval_mass(lo, hi, self.sig)
        t_lo, t_hi = _conditional_position(lo / self.sig, hi / self.sig)
        with np.errstate(divide="ignore"):
            logB = np.log(inner)
        extra_dims = (1,) * (inner.ndim - 1)
        part = _chord_of_logs(logB[a[first]], logB[b[first]], P.reshape(P.shape + extra_dims),
                              t_lo.reshape(t_lo.shape + extra_dims), t_hi.reshape(t_hi.shape + extra_dims))
        return part if inverse is None else part[inverse.reshape(-1)]


def _row_groups(arrays: list) -> np.ndarray:
    """Equal ids for the rows (axis 0) that are bitwise equal in every array."""
    R = arrays[0].shape[0]
    if R <= 1:
        return np.zeros(R, dtype=np.int64)
    flat = np.concatenate([np.ascontiguousarray(a).reshape(R, -1).view(np.uint8) for a in arrays], axis=1)
    flat = np.ascontiguousarray(flat)
    keys = flat.view(np.dtype((np.void, flat.shape[1]))).ravel()
    return np.unique(keys, return_inverse=True)[1].reshape(R).astype(np.int64)


def _node_windows(nodes: np.ndarray, wanted: np.ndarray, groups: np.ndarray):
    """The distinct node windows an ``(R, nodes)`` level needs: the ends of its wanted sub-intervals,
    one window per distinct (row group, node value) pair.

    Returns the row and the node value of each distinct window, and ``(R, nodes)`` its index at
    every node (``-1`` where no wanted sub-interval ends).
    """
    need = np.zeros(nodes.shape, dtype=bool)
    need[:, :-1] |= wanted
    need[:, 1:] |= wanted
    rows, cols = np.nonzero(need)
    v = nodes[rows, cols]
    bits = v.view(np.int64)
    order = np.lexsort((bits, groups[rows]))
    g, b = groups[rows][order], bits[order]
    first = np.ones(order.size, dtype=bool)
    first[1:] = (g[1:] != g[:-1]) | (b[1:] != b[:-1])
    inverse = np.empty(order.size, dtype=np.int64)
    inverse[order] = np.cumsum(first) - 1
    window = np.full(nodes.shape, -1, dtype=np.int64)
    window[rows, cols] = inverse
    reps = order[first]
    return rows[reps], v[reps], window

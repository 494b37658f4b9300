"""The covariance tube of the waypoint layer (``tube="covariance"``): exit bounds and radii.

The error ``e_k = Abar^k e_0 + N(0, Sigma_k)`` from a worst-case start ``||e_0||_Dw <= eps_w``: a
certified bound on the exit probability of a shifted Gaussian from a ball (:func:`_exit_bound`),
the smallest radius within a budget (:func:`_tube_radius`) and the radii of an edge of ``n_s``
steps (:func:`_covariance_tube`).  Derivations: ``docs/theory/waypoints.md``, section 3.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InvalidValueError
from ._chi2 import chi2_isf, chi2_sf, ncx2_sf

#: Relative inflation of every computed radius (covers floating-point error in norms/eigenvalues).
_RADIUS_ROUNDING = 1e-9
#: A computed exit probability must be below its budget by this relative margin (ncx2 accuracy).
_PROBABILITY_MARGIN = 1e-7
#: Bins of the quadrature over the anisotropic part of the noise (see _exit_bound).
_QUADRATURE_BINS = 256
#: Default noise mass left out of that quadrature (callers with a budget pass a share of it).
_QUADRATURE_TAIL = 1e-12
#: Share of the exit budget left out of the quadrature by _tube_radius.
_TAIL_SHARE = 1e-3
#: Radii evaluated per bracketing pass of _tube_radius.
_BRACKET_POINTS = 48


def _exit_bound(r, a: float, s: np.ndarray, n: int, *, tail: float = _QUADRATURE_TAIL):
    """Upper bound on ``sup_{||mu|| <= a} P(||mu + nu||_2 > r)``, ``nu ~ N(0, S)``, eig(S) = s.

    ``r`` may be an array.  The minimum of two bounds (docs/theory/waypoints.md, sec. 3):

    * triangle: ``P(||nu|| > r - a) <= P(s_max chi2_n > (r - a)^2)``;
    * split ``nu = sqrt(s_min) g + nu_b`` (independent, ``||nu_b||^2 <= (s_max - s_min) chi2_{n-1}``
      pointwise), the exact isotropic worst case ``ncx2_sf(r^2/s_min, n, (a + t)^2/s_min)``
      given ``||nu_b|| = t`` (Anderson's theorem), integrated over ``t`` by an upper Riemann sum
      up to the ``tail`` quantile of the dominating law (the mass beyond counts as exits).

    Monotone non-increasing in ``r``; each radius gets the value it gets alone (the quadrature
    nodes depend on ``tail`` only, not on ``r``).
    """
    r = np.atleast_1d(np.asarray(r, dtype=float))
    s = np.maximum(np.asarray(s, dtype=float), 0.0)
    s_lo, s_hi = float(s.min()), float(s.max())
    gap = np.maximum(r - a, 0.0)
    tri = np.where(r > a, chi2_sf(gap**2 / s_hi, n), 1.0)
    if s_lo <= 1e-9 * s_hi:
        return tri
    scaled_r = r**2 / s_lo
    c2 = s_hi - s_lo
    if n == 1 or c2 <= 1e-13 * s_hi:
        mix = ncx2_sf(scaled_r, n, a**2 / s_lo)
        # c2 > 0 below 1e-13 s_hi: the anisotropy moves the probability by O(1e-13), far below
        # the margin the callers keep (_PROBABILITY_MARGIN).
    else:
        q_max = float(chi2_isf(max(float(tail), 1e-300), n - 1))
        t = np.sqrt(c2 * q_max) * np.linspace(0.0, 1.0, _QUADRATURE_BINS + 1)
        sf = chi2_sf(t**2 / c2, n - 1)
        mass = sf[:-1] - sf[1:]  # P(t_i < ||nu_b|| <= t_{i+1}) of the dominating law
        h = ncx2_sf(scaled_r[:, None], n, (a + t[None, 1:]) ** 2 / s_lo)  # h at the bin's upper end
        mix = h @ mass + sf[-1]
    return np.minimum(np.minimum(tri, mix), 1.0)


def _tube_radius(a: float, s: np.ndarray, n: int, budget: float, *, rtol: float = 1e-10) -> tuple[float, float]:
    """Smallest ``r`` with ``_exit_bound(r) <= budget``, up to ``rtol``, from the feasible side.

    Bracketing on vectorised grids of ``_BRACKET_POINTS`` radii.  Returns ``(r, bound)``.
    """
    target = budget * (1.0 - _PROBABILITY_MARGIN)
    tail = _TAIL_SHARE * budget
    s_hi = float(np.max(s))
    hi = (a + math.sqrt(s_hi * float(chi2_isf(target, n)))) * (1.0 + 1e-12)  # the triangle bound
    while float(_exit_bound(hi, a, s, n, tail=tail)[0]) > target:  # guard against rounding in chi2.isf
        hi *= 1.0 + 1e-9
    lo = a  # below ``a`` the worst mean already lies outside the ball
    while hi - lo > rtol * hi:
        grid = np.linspace(lo, hi, _BRACKET_POINTS)
        ok = _exit_bound(grid, a, s, n, tail=tail) <= target
        first = int(np.argmax(ok))  # ok[-1] holds (hi is feasible); the bound is monotone in r
        if first == 0:
            hi = lo = grid[0]
            break
        lo, hi = grid[first - 1], grid[first]
    bound = float(_exit_bound(hi, a, s, n, tail=tail)[0])
    if bound > target:  # cannot happen for a monotone bound; keep the feasible side regardless
        raise InvalidValueError(f"tube radius search failed to stay feasible (bound {bound:.3g} > {target:.3g})")
    return hi * (1.0 + _RADIUS_ROUNDING), bound


def _covariance_ingredients(system, K, roots, steps):
    """``||Abar^k||_Dw`` and eig(Dw^{1/2} Sigma_k Dw^{1/2}) for k = 1..steps (``roots``:
    ``Dw^{1/2}, Dw^{-1/2}``)."""
    Abar = system.A + system.B @ K
    n = system.n
    root, inv_root = roots
    gains, eigs = [], []
    power = np.eye(n)
    sigma = np.zeros((n, n))
    for _ in range(steps):
        sigma = Abar @ sigma @ Abar.T + system.Bw @ system.Bw.T  # Sigma_k = Abar Sigma_{k-1} Abar^T + Bw Bw^T
        power = Abar @ power
        gains.append(float(np.linalg.norm(root @ power @ inv_root, 2)) * (1.0 + 1e-12))
        S = root @ sigma @ root
        eigs.append(np.linalg.eigvalsh(0.5 * (S + S.T)))
    return np.array(gains), eigs


def _covariance_tube(system, K, delta_w, roots, steps, eps_w=None, *, rtol=1e-10):
    """``(eps_w, radii (steps+1,), bounds (steps,), endpoint slack)`` of the covariance tube
    (``roots``: ``Dw^{1/2}, Dw^{-1/2}``)."""
    n = system.n
    gains, eigs = _covariance_ingredients(system, K, roots, steps)
    budgets = delta_w * (1.0 - delta_w) ** np.arange(steps)  # sum_{j<=k} = 1 - (1 - delta_w)^k
    if gains[-1] >= 1.0:
        raise InvalidValueError(
            f"the covariance tube needs ||(A + B K)^n_s||_Dw < 1, but it is {gains[-1]:.6g} for "
            f"n_s = {steps}; choose K (or more steps) so that the closed loop contracts over an edge"
        )

    def final_radius(eps):
        return _tube_radius(gains[-1] * eps, eigs[-1], n, budgets[-1], rtol=rtol)[0]

    if eps_w is None:
        # rho(eps) = final_radius(eps) is non-decreasing; from a feasible eps (rho(eps) <= eps) the
        # iterates eps <- rho(eps) stay feasible and decrease to the smallest feasible eps.
        eps_w = final_radius(0.0) / max(1.0 - gains[-1], 1e-3)
        rho = final_radius(eps_w)
        while rho > eps_w:
            eps_w *= 1.5
            rho = final_radius(eps_w)
        for _ in range(200):
            if eps_w - rho <= rtol * eps_w:
                break
            eps_w = rho
            rho = final_radius(eps_w)
    else:
        rho = final_radius(eps_w)
        if rho > eps_w:
            raise InvalidValueError(
                f"eps_w = {eps_w!r} is too small for the covariance tube: an edge of {steps} steps "
                f"ends within radius {rho:.6g} only; use eps_w >= the value of waypoint_bound(..., "
                f"tube='covariance') or leave eps_w unset"
            )
    slack = float(eps_w) - rho / (1.0 + _RADIUS_ROUNDING)  # rho = final_radius(eps_w): >= 1e-9 rho_{n_s}
    radii, bounds = [float(eps_w)], []
    for k in range(steps - 1):
        r, b = _tube_radius(gains[k] * eps_w, eigs[k], n, budgets[k], rtol=rtol)
        radii.append(r)
        bounds.append(b)
    radii.append(float(eps_w))  # rho_{n_s} = eps_w (the waypoint ellipsoid)
    bounds.append(float(_exit_bound(eps_w, gains[-1] * eps_w, eigs[-1], n, tail=_TAIL_SHARE * budgets[-1])[0]))
    return float(eps_w), tuple(radii), tuple(bounds), max(0.0, 0.999 * slack)

"""Precision of the waypoint (discretization-free) layer: the tube radii (app:deriveEps).

Tracking ``u = v_k + K (x - z_k)`` gives the error ``e+ = (A + B K) e + Bw w``; from every start in
``E(x_w) = {x : ||x - x_w||_Dw <= eps_w}`` the tubes ``||e_j||_Dw <= rho_j``, ``j = 1..k``, hold
with probability ``>= (1 - Delta_w)**k`` for ``k <= n_s``, and ``rho_{n_s} = eps_w``:
``tube="appendix_b"`` (the paper's triangle bound, every ``rho_j = eps_w``) or
``tube="covariance"`` (the exact error covariance with a worst-case start).
Derivations and proofs: ``docs/theory/waypoints.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special

from .._options import DEFAULT_INPUT_RESERVE, DEFAULT_TUBE, TUBES, Tube
from .._validation import as_int, as_matrix, as_positive_definite
from ..errors import InvalidValueError
from ..model import LinearStochasticSystem
from ._checks import check_system
from ._chi2 import chi2_isf, chi2_sf, ncx2_sf
from ._verify import UNIT_ROUNDOFF, certified_operator_norm, product_error

__all__ = [
    "TUBES",
    "WaypointPrecision",
    "waypoint_bound",
    "waypoint_gain",
    "waypoint_precision",
    "waypoint_shape",
    "induced_norm",
]

#: Relative inflation of every computed radius (covers floating-point error in norms/eigenvalues).
_RADIUS_ROUNDING = 1e-9
#: A computed exit probability must be below its budget by this relative margin (ncx2 accuracy).
_PROBABILITY_MARGIN = 1e-7
#: Relative enlargement of chdtri's quantile where it enters a certified margin (cephes' chdtri
#: is accurate to a few ulps; 1e-12 leaves a wide margin).
_QUANTILE_ROUNDING = 1e-12
#: Share of App. B's certified contraction margin an edge may use to miss its target.
_SLACK_SHARE = 0.999
#: Bins of the quadrature over the anisotropic part of the noise (see _exit_bound).
_QUADRATURE_BINS = 256
#: Default noise mass left out of that quadrature (callers with a budget pass a share of it).
_QUADRATURE_TAIL = 1e-12
#: Share of the exit budget left out of the quadrature by _tube_radius.
_TAIL_SHARE = 1e-3
#: Radii evaluated per bracketing pass of _tube_radius.
_BRACKET_POINTS = 48


def _sqrt_and_inverse_sqrt(Dw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vals, vecs = np.linalg.eigh(Dw)
    return (vecs * np.sqrt(vals)) @ vecs.T, (vecs / np.sqrt(vals)) @ vecs.T


def induced_norm(M, Dw=None) -> float:
    """Induced norm ``||M||_Dw = ||Dw^{1/2} M Dw^{-1/2}||_2`` of a square matrix.

    Parameters
    ----------
    M : array_like, shape (n, n)
    Dw : array_like, shape (n, n), optional
        Symmetric positive definite; identity by default.
    """
    M = np.asarray(M, dtype=float)
    if Dw is None:
        return float(np.linalg.norm(M, 2))
    root, inv_root = _sqrt_and_inverse_sqrt(np.asarray(Dw, dtype=float))
    return float(np.linalg.norm(root @ M @ inv_root, 2))


def _check_Dw(n: int, Dw) -> np.ndarray:
    """A given Dw (symmetric positive definite), the identity for ``None``."""
    if Dw is None:
        return np.eye(n)
    return as_positive_definite("Dw", Dw, n)


@dataclass(frozen=True)
class WaypointPrecision:
    """The waypoint precision, its tube and its ingredients.

    Attributes
    ----------
    eps_w : float
        Radius of the waypoint ellipsoids (rounded up).
    closed_loop_norm : float
        ``||A + B K||_Dw``.
    noise_gain : float
        ``||Dw^{1/2} Bw||_2``.
    chi2_quantile : float
        ``r_w = chi2inv(1 - Delta_w, n_w)`` (App. B's noise quantile; informative for the
        covariance tube).
    delta_w : float
        Per-step exit budget: the tubes ``1..k`` hold with probability ``>= (1 - delta_w)**k``.
    tube : str
        ``"appendix_b"`` or ``"covariance"``.
    steps : int or None
        ``n_s`` the tube radii are for (``None``: App. B without steps, every radius is eps_w).
    tube_radii : tuple of float or None
        ``(rho_0, ..., rho_{n_s})``: ``rho_0 = rho_{n_s} = eps_w`` (waypoint ellipsoids),
        ``rho_k`` the radius of the intermediate tube ``E(z_k)``.
    exit_bounds : tuple of float or None
        Certified ``sup_{e_0 in E(0)} P(||e_k||_Dw > rho_k)`` for ``k = 1..n_s`` (App. B: the
        one-step bound ``delta_w``, conditional on the previous tube).
    endpoint_slack : float
        Dw-norm distance by which the last nominal state of an edge may miss its target
        waypoint: the state at the end of the tube then still lies in ``E(x_w')``.
    """

    eps_w: float
    closed_loop_norm: float
    noise_gain: float
    chi2_quantile: float
    delta_w: float
    tube: Tube = DEFAULT_TUBE
    steps: int | None = None
    tube_radii: tuple[float, ...] | None = None
    exit_bounds: tuple[float, ...] | None = None
    endpoint_slack: float = 0.0

    def radii(self, steps: int) -> np.ndarray:
        """Tube radii ``(rho_0, ..., rho_steps)`` as an array (App. B: all ``eps_w``).

        Parameters
        ----------
        steps : int
            ``n_s``; must equal ``self.steps`` when the radii were computed for a number of
            steps.
        """
        if self.tube_radii is None:
            return np.full(int(steps) + 1, self.eps_w)
        if int(steps) != self.steps:
            raise InvalidValueError(
                f"steps must be {self.steps} (the tube radii were computed for n_s = {self.steps}), got {steps!r}"
            )
        return np.array(self.tube_radii, dtype=float)

    def __str__(self) -> str:
        if self.tube == "covariance":
            radii = ", ".join(f"{r:.4g}" for r in (self.tube_radii or ()))  # set for the covariance tube
            return (
                f"waypoint precision eps_w = {self.eps_w:.6g} (covariance tube, n_s = {self.steps}, "
                f"radii {radii}), per-step exit budget {self.delta_w:g}"
            )
        return (
            f"waypoint precision eps_w = {self.eps_w:.6g} = {self.noise_gain:.6g} * "
            f"sqrt({self.chi2_quantile:.6g}) / (1 - {self.closed_loop_norm:.6g}), "
            f"per-step exit probability {self.delta_w:g}"
        )


# ----------------------------------------------------------------------------------------------
# Worst-case exit probability of a shifted Gaussian from a ball
# ----------------------------------------------------------------------------------------------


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


# ----------------------------------------------------------------------------------------------
# Public functions
# ----------------------------------------------------------------------------------------------


def _check_steps(steps, tube) -> int | None:
    if steps is None:
        if tube == "covariance":
            raise InvalidValueError("steps (n_s) is required for tube='covariance'")
        return None
    return as_int("steps", steps, minimum=1, expected="an integer >= 1")


def _appendix_b_bounds(system, K, Dw, delta_w) -> tuple[float, float]:
    """Certified upper bounds on ``||A + B K||_Dw`` and on ``||Dw^{1/2} Bw||_2 sqrt(r_w)``.

    The closed loop's round-off (the product ``B K`` and the sum) enters as a bound on
    ``||fl(A + B K) - (A + B K)||_F``; the quantile is enlarged by ``_QUANTILE_ROUNDING``.

    Raises
    ------
    InvalidValueError
        The bound on ``||A + B K||_Dw`` is not below 1.
    """
    K = np.asarray(K, dtype=float)
    BK = system.B @ K
    closed_loop = system.A + BK
    error = product_error(system.B, K) + UNIT_ROUNDOFF * float(np.linalg.norm(closed_loop)) * (1.0 + 2.0 * UNIT_ROUNDOFF)
    norm_ub = certified_operator_norm(closed_loop, Dw, Dw, m_error=error)
    if norm_ub >= 1.0:
        raise InvalidValueError(
            f"the waypoint layer needs a contractive closed loop, but ||A + B K||_Dw <= {norm_ub:.6g} "
            f"is all that can be certified; choose K so that A + B K is a contraction in the Dw-norm"
        )
    gain_ub = certified_operator_norm(system.Bw, Dw)
    root_ub = math.sqrt(float(special.chdtri(system.nw, delta_w)) * (1.0 + _QUANTILE_ROUNDING))
    return norm_ub, gain_ub * root_ub * (1.0 + 4.0 * UNIT_ROUNDOFF)


def _appendix_b_slack(norm_ub: float, step_ub: float, eps: float) -> float:
    """``_SLACK_SHARE`` times a lower bound on App. B's margin ``eps - ||Abar|| eps - ||Bw|| sqrt(r_w)``.

    From ``||e||_Dw <= eps`` one step reaches ``||Abar|| eps + ||Bw|| sqrt(r_w)`` (probability
    ``1 - delta_w``), so an edge whose last nominal state misses its target by at most this
    value still ends in ``E(x_w')``.  Negative when App. B does not back ``eps``.
    """
    u = UNIT_ROUNDOFF
    margin = eps * (1.0 - norm_ub) * (1.0 - 3.0 * u) - step_ub * (1.0 + 2.0 * u)  # each operation rounded down
    return _SLACK_SHARE * margin * (1.0 - 2.0 * u if margin > 0 else 1.0 + 2.0 * u)


def appendix_b_slack(system, K, Dw, delta_w: float, eps: float) -> float:
    """Certified endpoint slack App. B leaves at radius ``eps`` (Dw-norm); negative when App. B
    does not back ``eps``.

    The one place the slack of an App. B tube is computed (:func:`waypoint_bound`, the roadmap
    for a given radius and the certification of a roadmap use it).

    Parameters
    ----------
    system : LinearStochasticSystem
    K : array_like, shape (m, n)
    Dw : array_like, shape (n, n) or None
        Identity when ``None``.
    delta_w : float in (0, 1)
    eps : float
        The waypoint radius.

    Raises
    ------
    InvalidValueError
        ``||A + B K||_Dw`` cannot be certified below 1.
    """
    norm_ub, step_ub = _appendix_b_bounds(system, K, _check_Dw(system.n, Dw), delta_w)
    return _appendix_b_slack(norm_ub, step_ub, float(eps))


def waypoint_bound(system, K, delta_w: float, *, Dw=None, tube: Tube = DEFAULT_TUBE, steps: int | None = None,
                   eps_w: float | None = None) -> WaypointPrecision:
    """Waypoint precision and tube radii.

    Parameters
    ----------
    system : LinearStochasticSystem
    K : array_like, shape (m, n)
        Tracking gain of ``u = v + K (x - z)``.
    delta_w : float in (0, 1)
        Per-step exit budget (the paper's ``Delta_w = 1e-4``).
    Dw : array_like, shape (n, n), optional
        Shape of the ellipsoids; identity by default (the paper's choice).
    tube : {"appendix_b", "covariance"}
        App. B's one-step triangle bound (default, the paper's value) or the exact-covariance
        worst-case-start tube (module docstring).
    steps : int, optional
        ``n_s``; required for ``"covariance"``; with ``"appendix_b"`` it only sets
        ``tube_radii``.
    eps_w : float, optional
        With ``"covariance"``: compute the intermediate radii for this waypoint radius instead
        of the smallest one (it must be at least the smallest).  Not allowed with App. B.

    Returns
    -------
    WaypointPrecision

    Raises
    ------
    InvalidValueError
        ``||A + B K||_Dw >= 1`` (App. B) or ``||(A + B K)^n_s||_Dw >= 1`` (covariance),
        delta_w outside (0, 1), a bad tube name, steps or eps_w.
    ShapeError
        K or Dw of the wrong shape.
    """
    check_system(system)
    if tube not in TUBES:
        raise InvalidValueError(f"tube must be one of {TUBES}, got {tube!r}")
    K = as_matrix("K", K, (system.m, system.n))
    delta_w = _check_delta_w(delta_w)
    steps = _check_steps(steps, tube)
    Dw = _check_Dw(system.n, Dw)
    roots = _sqrt_and_inverse_sqrt(Dw)
    closed_loop = system.A + system.B @ K
    norm = float(np.linalg.norm(roots[0] @ closed_loop @ roots[1], 2))  # induced_norm(closed_loop, Dw)
    gain = float(np.linalg.norm(roots[0] @ system.Bw, 2))  # ||Dw^{1/2} Bw||_2
    quantile = float(special.chdtri(system.nw, delta_w))  # exactly chi2.isf(delta_w, nw)
    if tube == "covariance":
        if eps_w is not None and not (np.isfinite(eps_w) and eps_w > 0):
            raise InvalidValueError(f"eps_w must be finite and > 0, got {eps_w!r}")
        eps, radii, bounds, slack = _covariance_tube(system, K, delta_w, roots, steps,
                                                     None if eps_w is None else float(eps_w))
        return WaypointPrecision(eps, norm, gain, quantile, delta_w, tube, steps, radii, bounds, slack)
    if eps_w is not None:
        raise InvalidValueError("eps_w can only be given with tube='covariance' (App. B computes it)")
    if norm >= 1:
        raise InvalidValueError(
            f"the waypoint layer needs a contractive closed loop, but ||A + B K||_Dw = {norm:.6g} "
            f">= 1; choose K so that A + B K is a contraction in the Dw-norm"
        )
    exact = gain * math.sqrt(quantile) / (1.0 - norm)
    eps = exact * (1.0 + _RADIUS_ROUNDING)  # round up (norms via SVD are accurate to ~1e-16)
    norm_ub, step_ub = _appendix_b_bounds(system, K, Dw, delta_w)
    if _appendix_b_slack(norm_ub, step_ub, eps) < 0.0:  # the computed norms were off by more than the rounding
        eps = step_ub / (1.0 - norm_ub) * (1.0 + _RADIUS_ROUNDING)
    slack = _appendix_b_slack(norm_ub, step_ub, eps)
    radii = None if steps is None else (eps,) * (steps + 1)
    bounds = None if steps is None else (delta_w,) * steps
    return WaypointPrecision(eps, norm, gain, quantile, delta_w, tube, steps, radii, bounds, slack)


def waypoint_precision(system, K, delta_w: float, *, Dw=None) -> float:
    """``eps_w = ||Bw||_Dw sqrt(chi2inv(1 - Delta_w, n_w)) / (1 - ||A + B K||_Dw)`` (App. B).

    Parameters
    ----------
    system : LinearStochasticSystem
    K : array_like, shape (m, n)
        Interface gain of ``u = u_w + K (x - x_w)``.
    delta_w : float in (0, 1)
        Probability of leaving the ellipsoid in one step (the paper's ``Delta_w = 1e-4``).
    Dw : array_like, shape (n, n), optional
        Weighting matrix of the ellipsoids; identity by default (the paper's choice).

    Returns
    -------
    float
        ``eps_w``, rounded up.  With probability ``>= 1 - delta_w`` every ``x`` with
        ``||x - x_w||_Dw <= eps_w`` is mapped into ``||x' - x_w'||_Dw <= eps_w``.

    Raises
    ------
    InvalidValueError
        When ``||A + B K||_Dw >= 1`` (the message gives the value), delta_w is outside (0, 1),
        or Dw is not symmetric positive definite.
    ShapeError
        K or Dw of the wrong shape.
    """
    return waypoint_bound(system, K, delta_w, Dw=Dw).eps_w


def waypoint_shape(system, K) -> np.ndarray:
    """``Dw`` from the stationary error covariance: ``Dw = Sigma^{-1}`` normalised to mean eigenvalue 1.

    ``Sigma = Abar Sigma Abar^T + Bw Bw^T`` (discrete Lyapunov equation, ``Abar = A + B K``), so
    that the stationary tracking error is isotropic in the Dw-norm.

    Parameters
    ----------
    system : LinearStochasticSystem
    K : array_like, shape (m, n)

    Returns
    -------
    ndarray, shape (n, n), symmetric positive definite

    Raises
    ------
    InvalidValueError
        ``A + B K`` is not Schur stable, or the stationary covariance is singular (``Bw`` does
        not excite every state through the loop).
    """
    from scipy.linalg import solve_discrete_lyapunov

    check_system(system)
    K = as_matrix("K", K, (system.m, system.n))
    Abar = system.A + system.B @ K
    rho = float(np.max(np.abs(np.linalg.eigvals(Abar))))
    if rho >= 1.0:
        raise InvalidValueError(f"waypoint_shape needs A + B K Schur stable, its spectral radius is {rho:.6g}")
    sigma = solve_discrete_lyapunov(Abar, system.Bw @ system.Bw.T)
    sigma = 0.5 * (sigma + sigma.T)
    vals, vecs = np.linalg.eigh(sigma)
    if vals[0] <= 1e-12 * vals[-1]:
        raise InvalidValueError(
            "the stationary tracking-error covariance is singular; waypoint_shape cannot invert it "
            "(give Dw explicitly)"
        )
    Dw = (vecs / vals) @ vecs.T
    Dw = 0.5 * (Dw + Dw.T)
    return Dw / float(np.mean(np.linalg.eigvalsh(Dw)))


def _input_margin(K, Dw, radii_in) -> np.ndarray:
    """Largest ``|(K e)_i|`` over ``||e||_Dw <= rho`` for the given radii (per input axis)."""
    Dw_inv = np.linalg.inv(Dw)
    support = np.sqrt(np.einsum("ij,jk,ik->i", K, Dw_inv, K))
    return support * float(np.max(radii_in))


def waypoint_gain(system, *, delta_w: float, steps: int, tube: Tube = DEFAULT_TUBE, Dw=None,
                  input_reserve: float = DEFAULT_INPUT_RESERVE, weights=None) -> np.ndarray:
    """A tracking gain ``K`` minimising the waypoint radius under the input bounds.

    Searches the LQR gains ``K(rho) = -(rho I + B^T P B)^{-1} B^T P A`` (``P`` the stabilising
    solution of the discrete Riccati equation with state weight ``Q = Dw`` and input weight
    ``rho I``) over ``rho`` (a log-spaced sweep, then a golden-section refinement), keeping those
    whose tube inputs ``K E(rho_k)`` leave at least ``input_reserve`` of each input's range to
    the nominal inputs, and returns the one with the smallest ``eps_w``.

    Parameters
    ----------
    system : LinearStochasticSystem
    delta_w : float in (0, 1)
    steps : int
        ``n_s``.
    tube : {"appendix_b", "covariance"}
        Tube whose radius is minimised.
    Dw : array_like, shape (n, n), optional
        Ellipsoid shape (identity by default); also the LQR state weight.
    input_reserve : float in (0, 1)
        Share of each input's half range kept for the nominal inputs ``v``.
    weights : array_like, optional
        The ``rho`` values swept (default ``logspace(-6, 4, 26)`` times ``trace(B^T B) / m``).

    Returns
    -------
    ndarray, shape (m, n)

    Raises
    ------
    InvalidValueError
        No swept gain gives a contractive tube that fits the input bounds (the message gives the
        best input use found), or bad options.
    """
    check_system(system)
    _check_tracking_options(tube, input_reserve)
    _check_delta_w(delta_w)
    n_s = _check_steps(steps, tube)
    Dw = _check_Dw(system.n, Dw)
    roots = _sqrt_and_inverse_sqrt(Dw)  # the same for every trial gain
    weights = _swept_weights(system.B, system.m, weights)
    half_range = 0.5 * (system.inputs.upper - system.inputs.lower)
    trials = _TrackingTrials(system, delta_w, tube, n_s, Dw, roots, (1.0 - float(input_reserve)) * half_range)
    results = [trials.evaluate(rho) for rho in weights]
    radii = np.array([r[0] for r in results])
    if not np.any(np.isfinite(radii)):
        best_use = min((r[2] for r in results), default=math.inf)
        raise InvalidValueError(
            f"waypoint_gain found no LQR gain whose tube fits the input bounds with input_reserve = "
            f"{input_reserve}; the smallest tube input use is {best_use:.3g} of the allowed range"
        )
    best = _golden_section_refinement(trials, weights, results, int(np.argmin(radii)))
    K = np.array(best[1], dtype=float)
    K.setflags(write=False)
    return K


def _check_delta_w(delta_w) -> float:
    """``delta_w`` as a float in (0, 1), else InvalidValueError."""
    value = float(delta_w)
    if not 0 < value < 1:
        raise InvalidValueError(f"delta_w must lie in (0, 1), got {delta_w}")
    return value


def _check_tracking_options(tube, input_reserve) -> None:
    """Raise InvalidValueError for an unknown tube or an input reserve outside (0, 1)."""
    if tube not in TUBES:
        raise InvalidValueError(f"tube must be one of {TUBES}, got {tube!r}")
    if not (0.0 < float(input_reserve) < 1.0):
        raise InvalidValueError(f"input_reserve must lie in (0, 1), got {input_reserve!r}")


def _swept_weights(B: np.ndarray, m: int, weights) -> np.ndarray:
    """The input weights ``rho`` swept by :func:`waypoint_gain` (default: ``logspace(-6, 4, 26)``
    times ``trace(B^T B) / m``), checked to be finite and > 0."""
    scale = float(np.trace(B.T @ B)) / m
    if weights is None:
        weights = np.logspace(-6, 4, 26) * scale
    weights = np.asarray(weights, dtype=float).ravel()
    if weights.size == 0 or np.any(~np.isfinite(weights)) or np.any(weights <= 0):
        raise InvalidValueError(f"weights must be finite numbers > 0, got {weights!r}")
    return weights


#: One trial of :func:`waypoint_gain`: the radius (inf when the tube does not fit the inputs or
#: fails), the gain (None when the Riccati equation or the tube failed) and the input use.
_Trial = tuple[float, np.ndarray | None, float]
_FAILED: _Trial = (math.inf, None, math.inf)


@dataclass(frozen=True)
class _TrackingTrials:
    """What every LQR gain tried by :func:`waypoint_gain` is measured with: the tube, the shape
    ``Dw`` (with its square roots) and the input range ``allowed`` to the feedback per axis."""

    system: LinearStochasticSystem
    delta_w: float
    tube: Tube
    steps: int | None
    Dw: np.ndarray
    roots: tuple[np.ndarray, np.ndarray]
    allowed: np.ndarray

    def evaluate(self, rho) -> _Trial:
        """The LQR gain for ``Q = Dw``, ``R = rho I`` with its radius and input use."""
        K = self._lqr_gain(rho)
        if K is None:
            return _FAILED
        try:
            eps, radii = self._tube_radii(K)
        except InvalidValueError:
            return _FAILED
        use = float(np.max(_input_margin(K, self.Dw, radii[: max(1, len(radii) - 1)]) / self.allowed))
        return (eps if use <= 1.0 else math.inf), K, use

    def _lqr_gain(self, rho) -> np.ndarray | None:
        """``K(rho) = -(rho I + B^T P B)^{-1} B^T P A`` (P the stabilising DARE solution), or None."""
        from scipy.linalg import solve_discrete_are

        A, B, m = self.system.A, self.system.B, self.system.m
        try:
            P = solve_discrete_are(A, B, self.Dw, rho * np.eye(m))
        except (np.linalg.LinAlgError, ValueError):
            return None
        return -np.linalg.solve(rho * np.eye(m) + B.T @ P @ B, B.T @ P @ A)

    def _tube_radii(self, K: np.ndarray) -> tuple[float, tuple[float, ...]]:
        """``eps_w`` and the tube radii of the gain K (InvalidValueError when its tube fails)."""
        if self.tube == "covariance":
            eps, radii, _, _ = _covariance_tube(self.system, K, self.delta_w, self.roots, self.steps, rtol=1e-6)
            return eps, radii
        eps = waypoint_bound(self.system, K, self.delta_w, Dw=self.Dw).eps_w
        return eps, (eps,)


def _golden_section_refinement(trials: _TrackingTrials, weights: np.ndarray, results: list[_Trial], i: int) -> _Trial:
    """The best trial met by a golden-section search over ``log rho`` between the neighbours of
    the best swept weight ``weights[i]`` (12 steps), the swept ``results[i]`` included."""
    lo = math.log(weights[max(i - 1, 0)])
    hi = math.log(weights[min(i + 1, weights.size - 1)])
    best = results[i]
    golden = (math.sqrt(5.0) - 1.0) / 2.0
    x1, x2 = hi - golden * (hi - lo), lo + golden * (hi - lo)
    f1, f2 = trials.evaluate(math.exp(x1)), trials.evaluate(math.exp(x2))
    for _ in range(12):
        if f1[0] <= f2[0]:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - golden * (hi - lo)
            f1 = trials.evaluate(math.exp(x1))
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + golden * (hi - lo)
            f2 = trials.evaluate(math.exp(x2))
        for f in (f1, f2):
            if f[0] < best[0]:
                best = f
    return best

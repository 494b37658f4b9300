"""Precision of the waypoint (discretization-free) layer: the tube radii (app:deriveEps).

Tracking ``u = v_k + K (x - z_k)`` gives the error ``e+ = (A + B K) e + Bw w``; from every start in
``E(x_w) = {x : ||x - x_w||_Dw <= eps_w}`` the tubes ``||e_j||_Dw <= rho_j``, ``j = 1..k``, hold
with probability ``>= (1 - Delta_w)**k`` for ``k <= n_s``, and ``rho_{n_s} = eps_w``:
``tube="appendix_b"`` (the paper's triangle bound, every ``rho_j = eps_w``; here) or
``tube="covariance"`` (the exact error covariance with a worst-case start; its radii in
``_covariance_tube``).  The tracking gain and the ellipsoids' shape: ``_tube_gain``.
Derivations and proofs: ``docs/theory/waypoints.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._options import DEFAULT_TUBE, TUBES, Tube
from .._validation import as_int, as_matrix, as_positive_definite
from ..errors import InvalidValueError
from ._checks import check_system
from ._chi2 import chi2_isf
from ._covariance_tube import _RADIUS_ROUNDING, _covariance_tube
from ._verify import UNIT_ROUNDOFF, certified_operator_norm, product_error

__all__ = [
    "TUBES",
    "WaypointPrecision",
    "appendix_b_slack",
    "induced_norm",
    "waypoint_bound",
    "waypoint_precision",
]

#: Relative enlargement of chdtri's quantile where it enters a certified margin (cephes' chdtri
#: is accurate to a few ulps; 1e-12 leaves a wide margin).
_QUANTILE_ROUNDING = 1e-12
#: Share of App. B's certified contraction margin an edge may use to miss its target.
_SLACK_SHARE = 0.999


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


def _check_steps(steps, tube) -> int | None:
    if steps is None:
        if tube == "covariance":
            raise InvalidValueError("steps (n_s) is required for tube='covariance'")
        return None
    return as_int("steps", steps, minimum=1, expected="an integer >= 1")


def _check_delta_w(delta_w) -> float:
    """``delta_w`` as a float in (0, 1), else InvalidValueError."""
    value = float(delta_w)
    if not 0 < value < 1:
        raise InvalidValueError(f"delta_w must lie in (0, 1), got {delta_w}")
    return value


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
    root_ub = math.sqrt(chi2_isf(delta_w, system.nw) * (1.0 + _QUANTILE_ROUNDING))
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
    quantile = chi2_isf(delta_w, system.nw)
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

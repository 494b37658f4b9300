"""Precision of the waypoint (discretization-free) layer, paper Appendix B (app:deriveEps).

Interface ``u = u_w + K (x - x_w)``, closed loop ``Abar = A + B K``.  Waypoint ellipsoids
``E(x_w) = {x : ||x - x_w||_Dw <= eps_w}`` with ``||v||_Dw = sqrt(v^T Dw v)``.  For
``x in E(x_w)`` the next state satisfies

    ||x' - x_w'||_Dw = ||Abar (x - x_w) + Bw w||_Dw
                     <= ||Abar||_Dw eps_w + ||Dw^{1/2} Bw||_2 ||w||_2,

and ``||w||_2^2 <= chi2inv(1 - Delta_w, n_w)`` with probability ``1 - Delta_w``, so the smallest
``eps_w`` keeping every next state in ``E(x_w')`` with that probability is

    eps_w = ||Dw^{1/2} Bw||_2 sqrt(r_w) / (1 - ||Abar||_Dw),   r_w = chi2inv(1 - Delta_w, n_w),

which needs ``||Abar||_Dw < 1``.

Norms.  ``||M||_Dw = ||Dw^{1/2} M Dw^{-1/2}||_2`` is the norm induced by ``||.||_Dw`` on the
state space; the noise lives in the Euclidean space of ``w``, so its gain is the mixed norm
``||Bw||_{2->Dw} = ||Dw^{1/2} Bw||_2``.  For ``Dw = I`` (the paper's case) both are spectral
norms and the formula is the paper's; the paper's ``Dw = d_w I`` with an extra ``1/d_w`` factor
is not used: with the norms above, scaling Dw by c scales eps_w by sqrt(c) and describes the
*same* ellipsoid, which is the consistent reading.  Here ``Delta_w`` is the probability of
leaving the tube in one step (the paper's ``1e-4``: the chi-square quantile at ``1 - 1e-4``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from ..errors import InvalidValueError
from ..model.system import LinearStochasticSystem, as_matrix, as_positive_definite

__all__ = ["WaypointPrecision", "waypoint_bound", "waypoint_precision", "weighted_norm"]


def _sqrt_and_inverse_sqrt(Dw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vals, vecs = np.linalg.eigh(Dw)
    return (vecs * np.sqrt(vals)) @ vecs.T, (vecs / np.sqrt(vals)) @ vecs.T


def weighted_norm(M, Dw=None) -> float:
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


def _noise_gain(Bw: np.ndarray, Dw: np.ndarray | None) -> float:
    """``||Dw^{1/2} Bw||_2``: largest Dw-norm of ``Bw w`` for ``||w||_2 = 1``."""
    if Dw is None:
        return float(np.linalg.norm(Bw, 2))
    root, _ = _sqrt_and_inverse_sqrt(Dw)
    return float(np.linalg.norm(root @ Bw, 2))


def _check_Dw(n: int, Dw) -> np.ndarray | None:
    if Dw is None:
        return None
    return as_positive_definite("Dw", Dw, n)


@dataclass(frozen=True)
class WaypointPrecision:
    """The waypoint precision and its ingredients (Appendix B).

    Attributes
    ----------
    eps_w : float
        Radius of the waypoint ellipsoids (rounded up).
    closed_loop_norm : float
        ``||A + B K||_Dw`` (< 1).
    noise_gain : float
        ``||Dw^{1/2} Bw||_2``.
    chi2_quantile : float
        ``r_w = chi2inv(1 - Delta_w, n_w)``.
    delta_w : float
        Probability of leaving the ellipsoid tube in one step.
    """

    eps_w: float
    closed_loop_norm: float
    noise_gain: float
    chi2_quantile: float
    delta_w: float

    def __str__(self) -> str:
        return (
            f"waypoint precision eps_w = {self.eps_w:.6g} = {self.noise_gain:.6g} * "
            f"sqrt({self.chi2_quantile:.6g}) / (1 - {self.closed_loop_norm:.6g}), "
            f"per-step exit probability {self.delta_w:g}"
        )


def waypoint_bound(system, K, delta_w: float, *, Dw=None) -> WaypointPrecision:
    """Waypoint precision with its ingredients; see :func:`waypoint_precision`."""
    if not isinstance(system, LinearStochasticSystem):
        raise InvalidValueError(
            f"system must be a LinearStochasticSystem, got {type(system).__name__}"
        )
    K = as_matrix("K", K, (system.m, system.n))
    delta_w = float(delta_w)
    if not 0 < delta_w < 1:
        raise InvalidValueError(f"delta_w must lie in (0, 1), got {delta_w}")
    Dw = _check_Dw(system.n, Dw)
    closed_loop = system.A + system.B @ K
    norm = weighted_norm(closed_loop, Dw)
    if norm >= 1:
        raise InvalidValueError(
            f"the waypoint layer needs a contractive closed loop, but ||A + B K||_Dw = {norm:.6g} "
            f">= 1; choose K so that A + B K is a contraction in the Dw-norm"
        )
    gain = _noise_gain(system.Bw, Dw)
    quantile = float(chi2.ppf(1.0 - delta_w, system.nw))
    eps_w = gain * math.sqrt(quantile) / (1.0 - norm)
    eps_w = eps_w * (1.0 + 1e-12) + 5e-324  # round up (norms via SVD are accurate to ~1e-16)
    return WaypointPrecision(eps_w, norm, gain, quantile, delta_w)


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

"""The tracking gain and the ellipsoids' shape of the waypoint layer.

:func:`waypoint_gain`: the LQR gain (a sweep of input weights, then a golden-section search)
with the smallest waypoint radius whose tube leaves room in the input bounds;
:func:`waypoint_shape`: ``Dw`` from the stationary error covariance.
Derivations: ``docs/theory/waypoints.md``, section 4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

from .._options import DEFAULT_INPUT_RESERVE, DEFAULT_TUBE, TUBES, Tube
from .._validation import as_matrix
from ..errors import InvalidValueError
from ..model import LinearStochasticSystem
from ._checks import check_system
from ._covariance_tube import _covariance_tube
from ._tube import _check_delta_w, _check_Dw, _check_steps, _sqrt_and_inverse_sqrt, waypoint_bound

__all__ = ["waypoint_gain", "waypoint_shape"]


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

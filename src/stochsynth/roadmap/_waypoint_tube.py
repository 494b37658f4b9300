"""The tube of the waypoint layer as an option object, and what it resolves to for one system.

:class:`WaypointTube` holds what fixes the tubes of a roadmap's edges: the tracking gain ``K``,
the steps ``n_s`` of an edge, the per-step exit budget ``delta_w``, the waypoint radius
``eps_w``, the ellipsoids' shape ``Dw``, the construction (App. B or the covariance tube) and,
for a gain chosen by the tool, the input reserve.  It is checked when it is made;
:func:`resolve_tube` turns it into the gain, the shape and the radii for one system
(``waypoint_gain``, ``waypoint_shape``, ``waypoint_bound``).  Theory: ``docs/theory/waypoints.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._options import DEFAULT_INPUT_RESERVE, DEFAULT_TUBE, TUBES, Tube
from .._validation import as_matrix
from ..errors import InvalidValueError
from ..model import LinearStochasticSystem
from ..similarity import WaypointPrecision, appendix_b_slack, waypoint_bound, waypoint_gain, waypoint_shape
from ._samplers import positive_int
from ._wp_geometry import check_shape_matrix

__all__ = ["ResolvedTube", "WaypointTube", "resolve_tube"]


@dataclass(frozen=True, eq=False, kw_only=True)
class WaypointTube:
    """The tube of the waypoint layer: gain, steps per edge, exit budget, radius, shape, construction.

    Checked when it is made (the shapes of ``K`` and ``Dw`` against the system by
    :func:`~stochsynth.roadmap.build_roadmap`).  A :class:`~stochsynth.similarity.WaypointPrecision`
    is the *result* of a tube for a known gain and shape; it may be given as ``eps_w``.

    Parameters
    ----------
    K : array_like, shape (m, n), or "auto"
        Tracking gain of ``u = v + K (x - z)``; ``"auto"``: ``waypoint_gain`` (the LQR gain
        minimising eps_w under the input bounds, keeping ``input_reserve`` of each input range
        for the nominal inputs).
    steps : int
        ``n_s``, steps per edge (``>= 1``).
    delta_w : float in [0, 1)
        Per-step exit budget of the tubes: the tubes ``1..k`` hold with probability at least
        ``(1 - delta_w)**k``.
    eps_w : float or WaypointPrecision, optional
        Waypoint radius.  ``None`` (default): computed by
        ``stochsynth.similarity.waypoint_bound`` with ``tube``.  A number with
        ``tube="appendix_b"`` is used for every tube as given (the paper's 2.6825); with
        ``"covariance"`` the intermediate radii are computed for it.  A ``WaypointPrecision``
        (computed for this ``delta_w`` and ``steps``) brings its own tube radii.  Edges end
        within ``endpoint_slack`` (Dw-norm) of their target, the margin the tube leaves (a given
        App. B radius below App. B's value is trusted as given, with a 1e-12 relative endpoint
        tolerance).
    Dw : array_like, shape (n, n), None or "stationary"
        Ellipsoid shape; identity by default; ``"stationary"``: inverse stationary covariance of
        the tracking error (``waypoint_shape``).
    tube : {"appendix_b", "covariance"}
        Tube construction when ``eps_w`` is not a ``WaypointPrecision``.
    input_reserve : float in (0, 1)
        With ``K="auto"``: share of each input's half range kept for the nominal inputs.
    """

    K: Any
    steps: int
    delta_w: float
    eps_w: float | WaypointPrecision | None = None
    Dw: Any = None
    tube: Tube = DEFAULT_TUBE
    input_reserve: float = DEFAULT_INPUT_RESERVE

    def __post_init__(self):
        if not (0.0 <= self.delta_w < 1.0):
            raise InvalidValueError(f"delta_w must lie in [0, 1), got {self.delta_w!r}")
        object.__setattr__(self, "steps", positive_int("steps", self.steps))
        object.__setattr__(self, "delta_w", float(self.delta_w))
        if isinstance(self.K, str) and self.K != "auto":
            raise InvalidValueError(f"K must be an (m, n) matrix or 'auto', got {self.K!r}")
        if isinstance(self.Dw, str) and self.Dw != "stationary":
            raise InvalidValueError(f"Dw must be an (n, n) matrix, None or 'stationary', got {self.Dw!r}")
        if self.tube not in TUBES:
            raise InvalidValueError(f"tube must be one of {TUBES}, got {self.tube!r}")
        if not (0.0 < float(self.input_reserve) < 1.0):
            raise InvalidValueError(f"input_reserve must lie in (0, 1), got {self.input_reserve!r}")
        self._check_radius()

    def _check_radius(self) -> None:
        eps_w = self.eps_w
        if isinstance(eps_w, WaypointPrecision):
            if eps_w.delta_w != self.delta_w:
                raise InvalidValueError(
                    f"eps_w was computed for delta_w = {eps_w.delta_w}, but delta_w = {self.delta_w} was given"
                )
            eps_w.radii(self.steps)  # radii computed for another n_s are refused
        elif eps_w is not None:
            eps = float(eps_w)
            if not np.isfinite(eps) or eps <= 0:
                raise InvalidValueError(f"eps_w must be finite and > 0, got {eps_w!r}")
            object.__setattr__(self, "eps_w", eps)


@dataclass(frozen=True, eq=False)
class ResolvedTube:
    """A :class:`WaypointTube` for one system: the gain, the shape, the waypoint radius, the radii of
    steps ``0..n_s``, the construction and the endpoint slack."""

    K: np.ndarray
    Dw: np.ndarray
    eps_w: float
    radii: np.ndarray
    tube: Tube
    slack: float


def resolve_tube(system: LinearStochasticSystem, options: WaypointTube) -> ResolvedTube:
    """The gain, the shape and the radii of ``options`` for ``system`` (checked beforehand).

    Raises
    ------
    InvalidValueError
        A gain or a tube that cannot be computed.
    ShapeError
        ``K`` or ``Dw`` of the wrong shape.
    """
    K, Dw = _gain_and_shape(system, options)
    steps, delta_w, eps_w = options.steps, options.delta_w, options.eps_w
    if isinstance(eps_w, WaypointPrecision):
        return ResolvedTube(K, Dw, float(eps_w.eps_w), eps_w.radii(steps), eps_w.tube, float(eps_w.endpoint_slack))
    if eps_w is None or options.tube == "covariance":
        prec = waypoint_bound(system, K, delta_w, Dw=Dw, tube=options.tube, steps=steps, eps_w=eps_w)
        return ResolvedTube(K, Dw, prec.eps_w, prec.radii(steps), options.tube, prec.endpoint_slack)
    return ResolvedTube(K, Dw, eps_w, np.full(steps + 1, eps_w), options.tube,
                        _given_radius_slack(system, K, Dw, eps_w, delta_w))


def _gain_and_shape(system, options: WaypointTube) -> tuple[np.ndarray, np.ndarray]:
    K, Dw = options.K, options.Dw
    if isinstance(K, str):  # "auto" (checked when the options were made)
        K = waypoint_gain(system, delta_w=options.delta_w, steps=options.steps, tube=options.tube,
                          Dw=None if isinstance(Dw, str) else Dw, input_reserve=options.input_reserve)
    K = as_matrix("K", K, (system.m, system.n))
    if isinstance(Dw, str):  # "stationary"
        Dw = waypoint_shape(system, K)
    return K, check_shape_matrix(Dw, system.n)


def _given_radius_slack(system, K, Dw, eps, delta_w) -> float:
    """App. B's certified endpoint slack of a given radius (``appendix_b_slack``); a radius App. B
    does not back is trusted as given, with a relative endpoint tolerance of 1e-12 (such a
    roadmap is not certified: ``SynthesisProblem`` reports the radius)."""
    slack = 0.0
    if 0.0 < delta_w < 1.0:
        try:
            slack = appendix_b_slack(system, K, Dw, delta_w, eps)
        except InvalidValueError:
            slack = 0.0
    return max(slack, 1e-12 * eps)

"""Case files: the ``[waypoints]`` section (the roadmap and its sampler)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import cast

import numpy as np

from .._options import (
    DEFAULT_MAX_ROUNDS,
    DEFAULT_SAMPLER,
    DEFAULT_TUBE,
    DEFAULT_WAYPOINT_OPERATOR,
    SAMPLERS,
    TUBES,
    WAYPOINT_OPERATORS,
    Sampler,
    Tube,
    WaypointOperator,
)
from .._validation import readonly_array
from ..model import LinearStochasticSystem
from ._config import WaypointConfig
from ._schema import (
    _WAYPOINTS,
    _choice,
    _matrix,
    _positive_int,
    _read_section,
    _required_int,
    _Where,
)

__all__: list[str] = []  # the section parsers serve _case only


_SAMPLER_INTS = ("n_entry", "seed_pool", "coverage_points", "max_waypoints", "patience")


def _parse_waypoints(
    table: Mapping, where: _Where, system: LinearStochasticSystem, *, has_grid: bool
) -> WaypointConfig:
    sec = _read_section(table, _WAYPOINTS, where)
    delta = _waypoint_delta(sec, where)
    K = _waypoint_gain(sec, where, system)
    Dw = _waypoint_weighting(sec, where, system)
    eps_w = _waypoint_eps_w(sec, where)
    options = _sampler_options(sec, where)
    return WaypointConfig(
        samples=_required_int(sec, "samples", where),
        steps=_required_int(sec, "steps", where),
        delta=delta,
        K=K,
        seed=_positive_int(sec, "seed", where, 0, minimum=0),
        operator=cast(WaypointOperator, _choice(sec, "operator", where, WAYPOINT_OPERATORS, DEFAULT_WAYPOINT_OPERATOR)),
        eps_w=eps_w,
        max_rounds=_positive_int(sec, "max_rounds", where, DEFAULT_MAX_ROUNDS),
        Dw=Dw,
        tube=cast(Tube, _choice(sec, "tube", where, TUBES, DEFAULT_TUBE)),
        sampler=cast(Sampler, _choice(sec, "sampler", where, SAMPLERS, "goal" if has_grid else DEFAULT_SAMPLER)),
        start_states=_choice(sec, "start_states", where, ("lattice", "x0"), "lattice"),
        options=options,
    )


def _waypoint_delta(sec: Mapping, where: _Where) -> float:
    """``[waypoints] delta``: Delta_w in (0, 1)."""
    delta = float(sec["delta"])
    if not 0 < delta < 1:
        raise where.error("delta", f"expected Delta_w in (0, 1), got {delta}")
    return delta


def _waypoint_gain(sec: Mapping, where: _Where, system: LinearStochasticSystem) -> np.ndarray | str:
    """``[waypoints] K``: a matrix or ``"auto"`` (default: the zero gain)."""
    if "K" not in sec:
        return readonly_array(np.zeros((system.m, system.n)))
    if sec["K"] == "auto":
        return "auto"
    return _matrix(where, "K", sec["K"], (system.m, system.n))


def _waypoint_weighting(sec: Mapping, where: _Where, system: LinearStochasticSystem) -> np.ndarray | str | None:
    """``[waypoints] Dw``: the ellipsoid shape, a matrix, ``"stationary"`` or ``None`` (the identity)."""
    Dw = sec.get("Dw")
    if Dw is not None and Dw != "stationary":
        Dw = _matrix(where, "Dw", Dw, (system.n, system.n))
    return Dw


def _waypoint_eps_w(sec: Mapping, where: _Where) -> float | None:
    """``[waypoints] eps_w``: the waypoint radius > 0 the case gives (``None``: the computed one)."""
    eps_w = sec.get("eps_w")
    if eps_w is not None and eps_w <= 0:
        raise where.error("eps_w", f"expected a number > 0, got {eps_w}")
    return None if eps_w is None else float(eps_w)


def _sampler_options(sec: Mapping, where: _Where) -> tuple[tuple[str, int | float], ...]:
    """The roadmap sampler's options the case names, sorted by key: its counts, then its shares."""
    options: dict[str, int | float] = {}
    for key in _SAMPLER_INTS:
        if key in sec:
            options[key] = _required_int(sec, key, where)
    for key in ("goal_bias", "input_reserve"):
        if key in sec:
            options[key] = _sampler_share(sec, key, where)
    return tuple(sorted(options.items()))


def _sampler_share(sec: Mapping, key: str, where: _Where) -> float:
    """``goal_bias`` in [0, 1] or ``input_reserve`` in (0, 1)."""
    value = float(sec[key])
    if not 0.0 <= value <= 1.0 or (key == "input_reserve" and not 0.0 < value < 1.0):
        raise where.error(key, f"expected a number in {'(0, 1)' if key == 'input_reserve' else '[0, 1]'}, got {value}")
    return value

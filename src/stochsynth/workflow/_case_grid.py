"""Case files: the ``[grid]`` section (the grid layers, their relation and start)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import cast

import numpy as np

from .._options import (
    DEFAULT_KERNEL,
    DEFAULT_RELATION,
    DEFAULT_START,
    DEFAULT_STEP_LOSS,
    DEFAULT_SUBLATTICE,
    DEFAULT_SWITCHING,
    KERNELS,
    RELATIONS,
    START_MODES,
    SWITCHINGS,
    Kernel,
    Relation,
    StartMode,
    Switching,
)
from .._validation import readonly_array
from ..model import Box, NonlinearStochasticSystem
from ._config import GridConfig
from ._schema import (
    _GRID,
    _NONLINEAR_GRID,
    _check_kind,
    _choice,
    _int_vector,
    _matrix,
    _positive_int,
    _read_box,
    _read_section,
    _Where,
)

__all__: list[str] = []  # the section parsers serve _case only


def _grid_relation(table: Mapping, where: _Where) -> Relation:
    """``[grid] relation``: checked before the keys it makes required; naming eps means ``"lmi"``."""
    if "relation" not in table:
        return "lmi" if "eps" in table else DEFAULT_RELATION
    _check_kind(table["relation"], "string", where, "relation")
    return cast(Relation, _choice(table, "relation", where, RELATIONS, DEFAULT_RELATION))


#: Keys of the (eps, delta) relations that a delta = 0 relation does not use.
_LMI_ONLY = ("eps", "delta", "deviation", "optimize_D", "switching", "surrogate_cells")


def _parse_grid(table: Mapping, where: _Where, system) -> GridConfig:
    if isinstance(system, NonlinearStochasticSystem):
        return _parse_nonlinear_grid(table, where, system)
    if "step_loss" in table:
        raise where.error("step_loss", "only for a nonlinear system (f): the loss of its robust abstraction")
    relation = _grid_relation(table, where)
    keys = _GRID if relation == "lmi" else {**_GRID, "eps": ("vector", False)}
    sec = _read_section(table, keys, where)
    n, m = system.n, system.m
    cells = _int_vector(sec, "cells", where, length=n, what="state axis")
    inputs = _int_vector(sec, "inputs", where, length=m, what="input axis")
    region = _grid_region(sec, where, system)
    _refuse_lmi_only_keys(sec, where, relation)
    start = _grid_start(sec, where, relation)
    eps, delta = _grid_precisions(sec, where, relation)
    deviation = _grid_deviation(sec, where, n=n)
    K = _grid_gain(sec, where, relation, shape=(m, n))
    switching, surrogate = _grid_switching(sec, where, n=n)
    return GridConfig(
        cells=cells,
        inputs=inputs,
        region=region,
        kernel=cast(Kernel, _choice(sec, "kernel", where, KERNELS, DEFAULT_KERNEL)),
        relation=relation,
        eps=eps,
        delta=delta,
        deviation=deviation,
        K=K,
        optimize_D=bool(sec.get("optimize_D", False)),
        switching=switching,
        surrogate_cells=surrogate,
        sublattice=_positive_int(sec, "sublattice", where, DEFAULT_SUBLATTICE),
        start=start,
    )


def _refuse_lmi_only_keys(sec: Mapping, where: _Where, relation: Relation) -> None:
    """A delta = 0 relation (``"auto"``, ``"reach"``) refuses the keys of the (eps, delta) ones (``_LMI_ONLY``)."""
    if relation == "lmi":
        return
    for key in _LMI_ONLY:
        if key in sec:
            raise where.error(key, f"not used with relation = {relation!r} (delta = 0; its label margins are "
                                   "computed from the kernel's deviation); name eps only with relation = 'lmi'")


def _grid_start(sec: Mapping, where: _Where, relation: Relation) -> StartMode:
    """``[grid] start``: ``"point"`` needs a delta = 0 relation."""
    start = cast(StartMode, _choice(sec, "start", where, START_MODES, DEFAULT_START))
    if start == "point" and relation == "lmi":
        raise where.error("start", "'point' needs a delta = 0 relation ('auto' or 'reach': the sub-problem from "
                                   "x1 starts its error box at the half cell)")
    return start


def _grid_precisions(sec: Mapping, where: _Where, relation: Relation) -> tuple[np.ndarray, np.ndarray | None]:
    """``[grid] eps`` and ``delta``: one precision >= 0 per layer; with ``"lmi"``, a precision of 0 needs a delta."""
    eps = readonly_array(sec.get("eps", [0.0]))
    if eps.size == 0 or np.any(eps < 0):
        raise where.error("eps", f"expected one precision >= 0 per layer, got {sec['eps']}")
    delta = _grid_delta(sec, where, n_layers=eps.size)
    if delta is None and np.any(eps == 0) and relation == "lmi":
        raise where.error(
            "eps", "a precision of 0 needs an explicit [grid] delta (no guarantee is computed)"
        )
    return eps, delta


def _grid_deviation(sec: Mapping, where: _Where, *, n: int) -> np.ndarray | None:
    """``[grid] deviation``: the kernel's per-axis deviation bound given by the case (``None``: the kernel's own)."""
    if "deviation" not in sec:
        return None
    deviation = readonly_array(sec["deviation"])
    if deviation.size != n or np.any(deviation < 0):
        raise where.error("deviation", f"expected {n} entries >= 0, got {sec['deviation']}")
    return deviation


def _grid_gain(sec: Mapping, where: _Where, relation: Relation, *, shape: tuple[int, int]) -> np.ndarray | str | None:
    """``[grid] K``: a matrix or ``"auto"``; without it a delta = 0 relation chooses its gain, ``"lmi"`` has none."""
    if "K" not in sec:
        return None if relation == "lmi" else "auto"
    return "auto" if sec["K"] == "auto" else _matrix(where, "K", sec["K"], shape)


def _grid_switching(sec: Mapping, where: _Where, *, n: int) -> tuple[Switching, tuple | None]:
    """``[grid] switching`` and ``surrogate_cells`` (required by ``switching = "surrogate"``)."""
    switching = _choice(sec, "switching", where, SWITCHINGS, DEFAULT_SWITCHING)
    surrogate = None
    if "surrogate_cells" in sec:
        surrogate = _int_vector(sec, "surrogate_cells", where, length=n, what="state axis")
    if switching == "surrogate" and surrogate is None:
        raise where.error("surrogate_cells", "required when switching = 'surrogate'")
    return cast(Switching, switching), surrogate


def _parse_nonlinear_grid(table: Mapping, where: _Where, system: NonlinearStochasticSystem) -> GridConfig:
    """The robust abstraction of a nonlinear system: cells, inputs, region and step_loss only."""
    for key in table:
        if key in _GRID and key not in _NONLINEAR_GRID:
            raise where.error(key, "not used with a nonlinear system (f): its robust abstraction is its own "
                                   f"relation (the state is in its cell); valid keys are: {', '.join(_NONLINEAR_GRID)}")
    sec = _read_section(table, {k: _GRID[k] for k in _NONLINEAR_GRID}, where)
    loss = float(sec.get("step_loss", DEFAULT_STEP_LOSS))
    if not 0.0 < loss <= 0.1:
        raise where.error("step_loss", f"expected a number in (0, 0.1], got {sec['step_loss']}")
    return GridConfig(
        cells=_int_vector(sec, "cells", where, length=system.n, what="state axis"),
        inputs=_int_vector(sec, "inputs", where, length=system.m, what="input axis"),
        region=_grid_region(sec, where, system),
        kernel="exact", relation="auto", eps=readonly_array([0.0]), delta=None, deviation=None, K=None,
        optimize_D=False, switching="optimal", surrogate_cells=None, sublattice=1, step_loss=loss,
    )


def _grid_region(sec: Mapping, where: _Where, system) -> Box:
    if "region" not in sec:
        return system.states
    region = _read_box(sec["region"], where, "region", dim=system.n)
    if not region.sub_box_of(system.states):
        raise where.error(
            "region", f"expected a sub-box of the state space {system.states!r}, got {region!r}"
        )
    return region


def _grid_delta(sec: Mapping, where: _Where, *, n_layers: int) -> np.ndarray | None:
    if "delta" not in sec:
        return None
    delta = _matrix(where, "delta", sec["delta"], (n_layers, n_layers))
    if np.any(delta < 0) or np.any(delta >= 1):
        raise where.error("delta", f"expected entries in [0, 1), got {sec['delta']}")
    return delta

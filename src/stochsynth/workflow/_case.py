"""Case files: TOML descriptions of a system, its regions, a specification and the layers.

A case file is read into a frozen :class:`~stochsynth.workflow._config.Case` (the configuration
objects: ``_config``; the schema and its generic validator: ``_schema``).  Every mistake raises
:class:`~stochsynth.errors.CaseFileError` whose message starts with the file, then the section
and key, then what was expected (``cases/mine.toml: [system] B: B must have shape (2, *), got
shape (3, 2)``).  Sections, keys and defaults: ``docs/case_files.md``.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any, cast

import numpy as np

from .._options import (
    DEFAULT_EVALUATION,
    DEFAULT_KERNEL,
    DEFAULT_MAX_ROUNDS,
    DEFAULT_RELATION,
    DEFAULT_SAMPLER,
    DEFAULT_START,
    DEFAULT_STEP_LOSS,
    DEFAULT_SUBLATTICE,
    DEFAULT_SWITCHING,
    DEFAULT_TUBE,
    DEFAULT_WAYPOINT_OPERATOR,
    EVALUATIONS,
    KERNELS,
    RELATIONS,
    SAMPLERS,
    START_MODES,
    SWITCHINGS,
    TUBES,
    WAYPOINT_OPERATORS,
    Evaluation,
    Kernel,
    Relation,
    Sampler,
    StartMode,
    Switching,
    Tube,
    WaypointOperator,
)
from .._validation import readonly_array
from ..errors import CaseFileError, SpecificationError, StochsynthError, one_line
from ..model import Box, LinearStochasticSystem, NonlinearStochasticSystem, RegionSet
from ..spec import parse_scltl
from ._config import Case, GridConfig, ShippedCase, SimulateConfig, SynthesisConfig, WaypointConfig
from ._schema import (
    _BOX,
    _GRID,
    _NONLINEAR_GRID,
    _SIMULATE,
    _SPEC,
    _SYNTHESIS,
    _SYSTEM,
    _TOP,
    _WAYPOINTS,
    _check_kind,
    _choice,
    _describe,
    _int_vector,
    _matrix,
    _positive_int,
    _read_box,
    _read_section,
    _required_int,
    _Where,
)

__all__ = [
    "DEFAULT_CASE",
    "load_case",
    "parse_case",
    "shipped_cases",
    "shipped_case_path",
]

#: The case that ``stochsynth run`` runs when no CASE is given.
DEFAULT_CASE = "car_park"




def _parse_system(table: Mapping, where: _Where) -> LinearStochasticSystem | NonlinearStochasticSystem:
    if "f" in table:
        return _parse_nonlinear_system(table, where)
    if "parameters" in table:
        raise where.error("parameters", "parameters are the named constants of the expressions f; a linear "
                                        "system (A, B) has none")
    sec = _read_section(table, _SYSTEM, where)
    if ("Bw" in sec) == ("noise_cov" in sec):
        raise where.error(None, "give exactly one of 'Bw' and 'noise_cov'")
    A = _matrix(where, "A", sec["A"], None)
    if A.shape[0] != A.shape[1]:
        raise where.error("A", f"A must be square, got shape {A.shape}")
    n = A.shape[0]
    B = _matrix(where, "B", sec["B"], (n, None))
    noise_key = "Bw" if "Bw" in sec else "noise_cov"
    noise = _matrix(where, noise_key, sec[noise_key], (n, None) if noise_key == "Bw" else (n, n))
    C = _matrix(where, "C", sec["C"], (None, n)) if "C" in sec else None
    offset = None
    if "offset" in sec:
        if len(sec["offset"]) != n:
            raise where.error("offset", f"expected {n} entries (one per state), got {len(sec['offset'])}")
        offset = sec["offset"]
    states = _read_box(sec["states"], where, "states", dim=n)
    inputs = _read_box(sec["inputs"], where, "inputs", dim=B.shape[1])
    try:
        return LinearStochasticSystem(
            A, B, **{noise_key: noise}, C=C, states=states, inputs=inputs, offset=offset
        )
    except StochsynthError as exc:
        raise where.error(noise_key, str(exc)) from exc


def _parse_nonlinear_system(table: Mapping, where: _Where) -> NonlinearStochasticSystem:
    """``f = ["x1 + 0.1*x2", ...]`` (one expression per state), ``parameters``, no A or B."""
    schema = {k: v for k, v in _SYSTEM.items() if k not in ("A", "B", "offset")}
    schema["f"] = ("string_list", True)
    for key in ("A", "B", "offset"):
        if key in table:
            raise where.error(key, "not used with f (the dynamics x+ = f(x, u) + Bw w are the expressions)")
    sec = _read_section(table, schema, where)
    if ("Bw" in sec) == ("noise_cov" in sec):
        raise where.error(None, "give exactly one of 'Bw' and 'noise_cov'")
    n = len(sec["f"])
    if n == 0:
        raise where.error("f", "expected one expression per state, got none")
    states = _read_box(sec["states"], where, "states", dim=n)
    inputs_dim = len(sec["inputs"].get("lower", [])) if isinstance(sec["inputs"], dict) else 0
    inputs = _read_box(sec["inputs"], where, "inputs", dim=inputs_dim)
    noise_key = "Bw" if "Bw" in sec else "noise_cov"
    noise = _matrix(where, noise_key, sec[noise_key], (n, None) if noise_key == "Bw" else (n, n))
    C = _matrix(where, "C", sec["C"], (None, n)) if "C" in sec else None
    try:
        return NonlinearStochasticSystem(sec["f"], **{noise_key: noise}, C=C, states=states, inputs=inputs,
                                         parameters=sec.get("parameters"))
    except StochsynthError as exc:
        raise where.error("f", str(exc)) from exc


def _parse_regions(table: Mapping, where: _Where, *, dim: int) -> RegionSet:
    if not table:
        raise where.error(None, "expected at least one region (one per atomic proposition)")
    specs = {}
    for name, value in table.items():
        if not isinstance(value, dict):
            raise where.error(
                name, f"expected a table {{ lower, upper }} or {{ H, h }}, got {_describe(value)}"
            )
        schema = _REGION_POLYTOPE if ("H" in value or "h" in value) else _BOX
        specs[name] = _read_section(value, schema, where.sub(name))
    try:
        return RegionSet(specs, dim=dim)
    except StochsynthError as exc:
        raise where.error(None, str(exc)) from exc


_REGION_POLYTOPE = {"H": ("matrix", True), "h": ("vector", True)}


def _parse_spec(table: Mapping, where: _Where) -> tuple[str, int | None]:
    sec = _read_section(table, _SPEC, where)
    formula = sec["formula"].strip()
    if not formula:
        raise where.error("formula", "expected a non-empty scLTL formula")
    return formula, _positive_int(sec, "horizon", where)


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


def _parse_synthesis(table: Mapping, where: _Where) -> SynthesisConfig:
    sec = _read_section(table, _SYNTHESIS, where)
    tolerance = float(sec.get("tolerance", SynthesisConfig.tolerance))
    if not tolerance > 0:
        raise where.error("tolerance", f"expected a number > 0, got {tolerance}")
    discount = sec.get("discount")
    if discount is not None and not 0.0 < float(discount) <= 1.0:
        raise where.error("discount", f"expected a number in (0, 1], got {discount}")
    return SynthesisConfig(
        tolerance=tolerance,
        max_iterations=_positive_int(sec, "max_iterations", where, SynthesisConfig.max_iterations),
        progress=sec.get("progress"),
        threads=_positive_int(sec, "threads", where, None),
        discount=None if discount is None else float(discount),
        evaluation=cast(Evaluation, _choice(sec, "evaluation", where, EVALUATIONS, DEFAULT_EVALUATION)),
    )


def _parse_simulate(table: Mapping, where: _Where) -> SimulateConfig:
    sec = _read_section(table, _SIMULATE, where)
    return SimulateConfig(
        runs=_positive_int(sec, "runs", where, SimulateConfig.runs),
        horizon=_positive_int(sec, "horizon", where, SimulateConfig.horizon),
        seed=_positive_int(sec, "seed", where, SimulateConfig.seed, minimum=0),
    )


def _parse_x0(value, where: _Where, system: LinearStochasticSystem | NonlinearStochasticSystem) -> np.ndarray | None:
    if value is None:
        return None
    x0 = readonly_array(value)
    if x0.shape != (system.n,):
        raise where.error("x0", f"expected {system.n} entries (the state dimension), got {len(value)}")
    if not system.states.contains(x0):
        raise where.error("x0", f"expected a point of the state space {system.states!r}, got {value}")
    return x0


# --------------------------------------------------------------------------------------------
# Formula check (uses stochsynth.spec when it is available)
# --------------------------------------------------------------------------------------------

def _check_formula(formula: str, regions: RegionSet, where: _Where) -> None:
    """Check that ``formula`` is scLTL over the region names (syntax, co-safety, atoms)."""
    try:
        parse_scltl(formula, atoms=regions.atoms)
    except SpecificationError as exc:
        raise where.error("formula", one_line(str(exc))) from exc


# --------------------------------------------------------------------------------------------
# Public entry points
# --------------------------------------------------------------------------------------------


def parse_case(data: Mapping[str, Any], *, source: str = "<string>", path: Path | None = None) -> Case:
    """Validate a case given as a dict (as read from TOML) and build a :class:`Case`.

    Parameters
    ----------
    data : mapping
        The decoded TOML document.
    source : str, optional
        Name of the origin used in error messages.
    path : pathlib.Path, optional
        Stored as ``Case.path``.

    Raises
    ------
    CaseFileError
        Naming the source, the section and key, and what was expected.
    """
    top = _Where(source)
    doc = _read_section(data, _TOP, top)
    system = _parse_system(doc["system"], top.sub("system"))
    regions = _parse_regions(doc["regions"], top.sub("regions"), dim=system.p)
    formula, horizon = _parse_spec(doc["spec"], top.sub("spec"))
    _check_formula(formula, regions, top.sub("spec"))
    if "grid" not in doc and "waypoints" not in doc:
        raise top.error(None, "expected at least one of the sections [grid] and [waypoints]")
    grid = _parse_grid(doc["grid"], top.sub("grid"), system) if "grid" in doc else None
    if isinstance(system, NonlinearStochasticSystem):
        if "waypoints" in doc:
            raise top.error("waypoints", "not available for a nonlinear system (f): its tubes need a linear model")
        if grid is None:
            raise top.error(None, "a nonlinear system (f) needs a [grid] section (its robust abstraction)")
    waypoints = (
        _parse_waypoints(doc["waypoints"], top.sub("waypoints"), cast(LinearStochasticSystem, system),
                         has_grid="grid" in doc)
        if "waypoints" in doc
        else None
    )
    x0 = _parse_x0(doc.get("x0"), top, system)
    simulate = _parse_simulate(doc["simulate"], top.sub("simulate")) if "simulate" in doc else None
    if simulate is not None and x0 is None:
        raise top.error("x0", "required by the [simulate] section (the initial state of the runs)")
    if grid is not None and grid.start == "point":
        if x0 is None:
            raise top.error("x0", "required by [grid] start = 'point' (the first step is taken from x0)")
        if horizon is not None and horizon < 1:
            raise top.sub("spec").error("horizon", "[grid] start = 'point' needs a horizon of at least 1 step")
        if waypoints is not None:
            raise top.sub("grid").error("start", "'point' is for grid layers only, not with [waypoints]")
    return Case(
        name=doc["name"],
        path=path,
        x0=x0,
        system=system,
        regions=regions,
        formula=formula,
        horizon=horizon,
        grid=grid,
        waypoints=waypoints,
        synthesis=_parse_synthesis(doc.get("synthesis", {}), top.sub("synthesis")),
        simulate=simulate,
        description=doc.get("description", ""),
    )


def _cases_dir():
    return resources.files("stochsynth").joinpath("cases")


def _normalise_name(name: str) -> str:
    stem = name[:-5] if name.endswith(".toml") else name
    return stem.replace("-", "_")


def shipped_case_path(name: str) -> Path | None:
    """Path of the shipped case ``name`` (``car_park`` or ``car-park``), ``None`` if unknown.

    Parameters
    ----------
    name : str
        Case name, with or without ``.toml``; ``-`` and ``_`` are the same.
    """
    candidate = _cases_dir().joinpath(_normalise_name(name) + ".toml")
    return Path(str(candidate)) if candidate.is_file() else None


def shipped_cases() -> list[ShippedCase]:
    """The cases shipped with stochsynth, sorted by name.

    Returns
    -------
    list of ShippedCase
        ``name`` (file stem, usable with :func:`load_case`), ``description``, ``path``.
    """
    found = []
    for entry in sorted(_cases_dir().iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".toml"):
            try:
                description = tomllib.loads(entry.read_text(encoding="utf-8")).get("description", "")
            except tomllib.TOMLDecodeError:
                description = "(invalid TOML)"
            found.append(ShippedCase(entry.name[:-5], str(description), Path(str(entry))))
    return found


def _resolve(path_or_name) -> Path:
    path = Path(path_or_name)
    if path.is_file():
        return path
    shipped = None if isinstance(path_or_name, Path) else shipped_case_path(str(path_or_name))
    if shipped is not None:
        return shipped
    names = ", ".join(c.name for c in shipped_cases())
    raise CaseFileError(
        f"{path_or_name}: no such case file, and not a shipped case (shipped: {names})"
    )


def load_case(path_or_name) -> Case:
    """Read and validate a case file.

    Parameters
    ----------
    path_or_name : str or os.PathLike
        A path to a TOML file, or the name of a shipped case (``"car_park"``, ``"car-park"``).

    Returns
    -------
    Case

    Raises
    ------
    CaseFileError
        When the file does not exist, is not valid TOML (the message has the line number) or
        does not follow the schema.
    """
    path = _resolve(path_or_name)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CaseFileError(f"{path}: cannot read the case file: {exc.strerror or exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CaseFileError(f"{path}: invalid TOML: {exc}") from exc
    return parse_case(data, source=str(path), path=path)

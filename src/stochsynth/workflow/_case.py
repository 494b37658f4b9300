"""Case files: TOML descriptions of a system, its regions, a specification and the layers.

A case file is read into a frozen :class:`Case`.  Every mistake raises
:class:`~stochsynth.errors.CaseFileError` whose message starts with the file, then the section
and key, then what was expected (``cases/mine.toml: [system] B: B must have shape (2, *), got
shape (3, 2)``).  Sections, keys and defaults: ``docs/case_files.md``.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, cast, overload

import numpy as np

from .._options import (
    DEFAULT_EVALUATION,
    DEFAULT_KERNEL,
    DEFAULT_MAX_ITERATIONS,
    DEFAULT_MAX_ROUNDS,
    DEFAULT_RELATION,
    DEFAULT_SAMPLER,
    DEFAULT_START,
    DEFAULT_STEP_LOSS,
    DEFAULT_SUBLATTICE,
    DEFAULT_SWITCHING,
    DEFAULT_TOLERANCE,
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
from .._validation import as_matrix, readonly_array
from ..errors import CaseFileError, SpecificationError, StochsynthError, one_line
from ..model import Box, LinearStochasticSystem, NonlinearStochasticSystem, RegionSet
from ..spec import parse_scltl

__all__ = [
    "Case",
    "GridConfig",
    "WaypointConfig",
    "SynthesisConfig",
    "SimulateConfig",
    "ShippedCase",
    "DEFAULT_CASE",
    "load_case",
    "parse_case",
    "shipped_cases",
    "shipped_case_path",
]

#: The case that ``stochsynth run`` runs when no CASE is given.
DEFAULT_CASE = "car_park"


# --------------------------------------------------------------------------------------------
# Schema: section -> key -> (expected type, required).  The order is the order of the docs.
# --------------------------------------------------------------------------------------------

_TOP = {
    "name": ("string", True),
    "description": ("string", False),
    "x0": ("vector", False),
    "system": ("table", True),
    "regions": ("table", True),
    "spec": ("table", True),
    "grid": ("table", False),
    "waypoints": ("table", False),
    "synthesis": ("table", False),
    "simulate": ("table", False),
}
_SYSTEM = {
    "A": ("matrix", True),
    "B": ("matrix", True),
    "f": ("string_list", False),  # a nonlinear system instead of A, B (_parse_nonlinear_system)
    "parameters": ("number_table", False),
    "Bw": ("matrix", False),
    "noise_cov": ("matrix", False),
    "C": ("matrix", False),
    "offset": ("vector", False),
    "states": ("box", True),
    "inputs": ("box", True),
}
_SPEC = {"formula": ("string", True), "horizon": ("integer", False)}
_GRID = {
    "cells": ("int_vector", True),
    "inputs": ("int_vector", True),
    "region": ("box", False),
    "kernel": ("string", False),
    "eps": ("vector", True),  # not with relation = "reach" (_parse_grid)
    "relation": ("string", False),
    "delta": ("matrix", False),
    "deviation": ("vector", False),
    "K": ("matrix_or_auto", False),
    "optimize_D": ("boolean", False),
    "switching": ("string", False),
    "surrogate_cells": ("int_vector", False),
    "sublattice": ("integer", False),
    "start": ("string", False),
    "step_loss": ("number", False),  # nonlinear systems only
}
#: The [grid] keys of a nonlinear system (its robust abstraction is its own relation).
_NONLINEAR_GRID = ("cells", "inputs", "region", "step_loss")
_WAYPOINTS = {
    "samples": ("integer", True),
    "steps": ("integer", True),
    "delta": ("number", True),
    "K": ("matrix_or_auto", False),
    "Dw": ("matrix_or_stationary", False),
    "seed": ("integer", False),
    "operator": ("string", False),
    "eps_w": ("number", False),
    "tube": ("string", False),
    "sampler": ("string", False),
    "max_rounds": ("integer", False),
    "start_states": ("string", False),
    "n_entry": ("integer", False),
    "seed_pool": ("integer", False),
    "coverage_points": ("integer", False),
    "max_waypoints": ("integer", False),
    "goal_bias": ("number", False),
    "patience": ("integer", False),
    "input_reserve": ("number", False),
}
_SYNTHESIS = {
    "tolerance": ("number", False),
    "max_iterations": ("integer", False),
    "progress": ("boolean", False),
    "threads": ("integer", False),
    "discount": ("number", False),
    "evaluation": ("string", False),
}
_SIMULATE = {"runs": ("integer", False), "horizon": ("integer", False), "seed": ("integer", False)}
_BOX = {"lower": ("vector", True), "upper": ("vector", True)}

_TYPE_NAMES = {
    "string": "a string",
    "integer": "an integer",
    "number": "a number",
    "boolean": "a boolean (true or false)",
    "vector": "an array of numbers",
    "int_vector": "an array of integers",
    "matrix": "a matrix (an array of rows, each an array of numbers)",
    "matrix_or_auto": 'a matrix (an array of rows) or "auto"',
    "matrix_or_stationary": 'a matrix (an array of rows) or "stationary"',
    "table": "a table",
    "string_list": "an array of strings (one expression per state)",
    "number_table": "a table of numbers { name = value, ... }",
    "box": "a table { lower = [...], upper = [...] }",
}


# --------------------------------------------------------------------------------------------
# Configuration objects
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GridConfig:
    """Discretization-based layers (``[grid]``).

    Attributes
    ----------
    cells : tuple of int
        Grid cells per state axis.
    inputs : tuple of int
        Input grid points per input axis.
    region : Box
        The gridded box (the whole state space unless ``[grid] region`` is given).
    kernel : {"tensor", "exact"}
    relation : {"auto", "lmi", "reach"}
        ``"lmi"``: (eps, delta) relations of Lemma A.1 (the paper; the default when ``eps`` is
        named); ``"reach"``: delta = 0 with per-step error bounds, or an invariant error set for
        unbounded specifications (:func:`stochsynth.reach_relation`); ``"auto"`` (the default):
        the tightest the tool can prove, today the reach relation with a chosen gain.
    eps : ndarray, shape (NR,)
        One output precision per homogeneous layer (``[0.0]``, unused, with ``"reach"``).
    delta : ndarray, shape (NR, NR) or None
        Override of the computed probability deviations; ``None``: compute them.
    deviation : ndarray, shape (n,) or None
        Override of the kernel's per-axis deviation bound; ``None``: the kernel's own.  Certified
        only when at least the kernel's own.
    K : ndarray, shape (m, n), "auto" or None
        Interface gain of ``u = uhat + K (x - xhat)``; ``"auto"`` computes one (the default of
        the delta = 0 relations); ``None``: ``u = uhat``.
    optimize_D : bool
        Optimise the weighting matrix D of the relations (default: ``D = C^T C`` or the identity).
    switching : {"optimal", "surrogate"}
    surrogate_cells : tuple of int or None
        Cells of the surrogate grid (required for ``switching = "surrogate"``).
    sublattice : int
        Sub-lattice refinement of the tensor kernel (1 = the paper's kernel).
    start : {"cell", "point"}
        The bound at x0: its grid cell's, or an exact first step from x0 and a grid sub-problem
        from x1 on (delta = 0 relations only; the grid need not contain x0).
    step_loss : float or None
        A nonlinear system's robust abstraction: the interpolation loss per step
        (:func:`stochsynth.build_robust_abstraction`); ``None`` for a linear system.
    """

    cells: tuple[int, ...]
    inputs: tuple[int, ...]
    region: Box
    kernel: Kernel
    relation: Relation
    eps: np.ndarray
    delta: np.ndarray | None
    deviation: np.ndarray | None
    K: np.ndarray | str | None
    optimize_D: bool
    switching: Switching
    surrogate_cells: tuple[int, ...] | None
    sublattice: int
    start: StartMode = "cell"
    step_loss: float | None = None

    @property
    def n_layers(self) -> int:
        """Number of homogeneous grid layers ``NR``."""
        return int(self.eps.shape[0])

    @property
    def n_cells(self) -> int:
        """Total number of grid cells."""
        return int(np.prod(self.cells))


@dataclass(frozen=True, eq=False)
class WaypointConfig:
    """The discretization-free waypoint layer (``[waypoints]``).

    Attributes
    ----------
    samples : int
        Candidate waypoints drawn per round.
    steps : int
        Steps ``n_s`` of a nominal path between waypoints.
    delta : float
        ``Delta_w``: per-step probability that a tube is left.
    K : ndarray, shape (m, n), or "auto"
        Tracking gain of ``u = v + K (x - z)``; ``"auto"``: ``waypoint_gain``.
    Dw : ndarray, shape (n, n), "stationary" or None
        Ellipsoid shape (identity by default).
    seed : int
        Seed of the sampler.
    operator : {"multiplicative", "subtractive"}
        Bellman operator of the waypoint layer: ``p V`` or the paper's ``L(V - (1 - p))``.
    eps_w : float or None
        Override of the computed waypoint radius (certified only when at least the tube's own).
    tube : {"appendix_b", "covariance"}
        Tube construction (App. B's triangle bound, or the exact covariance with a worst-case start).
    sampler : {"uniform", "goal"}
        Alg. 1's uniform sampling, or the goal-directed roadmap (default with a ``[grid]``).
    max_rounds : int
        Bound on the sampling rounds.
    start_states : {"x0", "lattice"}
        ``"goal"``: grow until ``x0`` (the case's) or a lattice of X is covered.
    options : tuple of (str, int or float)
        Options of the goal-directed sampler given in the case file (``n_entry``, ``seed_pool``,
        ``coverage_points``, ``max_waypoints``, ``patience``: int; ``goal_bias``,
        ``input_reserve``: float), passed to ``stochsynth.roadmap.build_roadmap``.
    """

    samples: int
    steps: int
    delta: float
    K: np.ndarray | str
    seed: int
    operator: WaypointOperator
    eps_w: float | None
    max_rounds: int
    Dw: np.ndarray | str | None
    tube: Tube
    sampler: Sampler
    start_states: str
    options: tuple[tuple[str, int | float], ...]

    def roadmap_options(self) -> dict:
        """Keyword options of ``build_roadmap`` given in the case file."""
        return dict(self.options)


@dataclass(frozen=True)
class SynthesisConfig:
    """Value-iteration options (``[synthesis]``).

    Attributes
    ----------
    tolerance : float
    max_iterations : int
    progress : bool or None
        Progress bars; ``None``: when stderr is a terminal.
    threads : int or None
        BLAS threads of the hot loops; ``None``: the library's choice.
    discount : float or None
        Discount of the sweeps that choose an unbounded problem's policy; ``None``: the
        library's choice (:func:`stochsynth.synthesis.default_discount`).
    evaluation : {"accelerated", "sweeps"}
        How an unbounded problem's stored policy is evaluated (:func:`stochsynth.synthesize`).
    """

    tolerance: float = DEFAULT_TOLERANCE
    max_iterations: int = DEFAULT_MAX_ITERATIONS
    progress: bool | None = None
    threads: int | None = None
    discount: float | None = None
    evaluation: Evaluation = DEFAULT_EVALUATION


@dataclass(frozen=True)
class SimulateConfig:
    """Closed-loop Monte-Carlo from ``x0`` (``[simulate]``).

    Attributes
    ----------
    runs : int
        Number of runs.
    horizon : int
        Steps per run (the case's ``[spec] horizon`` takes precedence when given).
    seed : int
        Seed of the simulation's random generator.
    """

    runs: int = 1000
    horizon: int = 200
    seed: int = 0


@dataclass(frozen=True, eq=False)
class Case:
    """A validated case file.

    Attributes
    ----------
    name : str
    path : pathlib.Path or None
        The file read, ``None`` for :func:`parse_case` on an in-memory dict.
    x0 : ndarray, shape (n,) or None
        Initial state for the probability at ``x0`` and the simulation.
    system : LinearStochasticSystem or NonlinearStochasticSystem
    regions : RegionSet
        In the order of the ``[regions]`` table (this order defines the letter bits).
    formula : str
        scLTL specification over the region names.
    horizon : int or None
        Bounded horizon of the probability; ``None``: unbounded (value iteration to convergence).
    grid : GridConfig or None
    waypoints : WaypointConfig or None
    synthesis : SynthesisConfig
    simulate : SimulateConfig or None
    description : str
    """

    name: str
    path: Path | None
    x0: np.ndarray | None
    system: LinearStochasticSystem | NonlinearStochasticSystem
    regions: RegionSet
    formula: str
    horizon: int | None
    grid: GridConfig | None
    waypoints: WaypointConfig | None
    synthesis: SynthesisConfig
    simulate: SimulateConfig | None
    description: str = ""

    def __repr__(self):
        layers = []
        if self.grid is not None:
            layers.append(f"grid {list(self.grid.cells)} eps={self.grid.eps.tolist()}")
        if self.waypoints is not None:
            layers.append(f"waypoints {self.waypoints.samples}")
        return f"Case({self.name!r}, formula={self.formula!r}, layers={layers})"


@dataclass(frozen=True)
class ShippedCase:
    """A case file shipped with stochsynth (see :func:`shipped_cases`).

    Attributes
    ----------
    name : str
        File stem, usable with :func:`load_case`.
    description : str
        The case's ``description``.
    path : pathlib.Path
    """

    name: str
    description: str
    path: Path


# --------------------------------------------------------------------------------------------
# Error context and typed readers
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Where:
    """Where a value comes from: the file and the section (``""`` at top level)."""

    source: str
    section: str = ""

    def sub(self, section: str) -> _Where:
        return _Where(self.source, section if not self.section else f"{self.section}.{section}")

    def label(self, key: str | None = None) -> str:
        text = self.source
        if self.section:
            text += f": [{self.section}]"
        if key is not None:
            text += f" {key}" if self.section else f": {key}"
        return text

    def error(self, key: str | None, message: str) -> CaseFileError:
        return CaseFileError(f"{self.label(key)}: {message}")


def _describe(value) -> str:
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return f"array {value!r}"
    return f"{type(value).__name__} {value!r}"


def _type_error(where: _Where, key: str, kind: str, value) -> CaseFileError:
    return where.error(key, f"expected {_TYPE_NAMES[kind]}, got {_describe(value)}")


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_keys(table: Mapping, schema: Mapping, where: _Where) -> None:
    """Reject unknown keys (listing the valid ones) and report missing required keys."""
    unknown = [k for k in table if k not in schema]
    if unknown:
        valid = ", ".join(schema)
        what = "key" if len(unknown) == 1 else "keys"
        raise where.error(
            None, f"unknown {what} {', '.join(repr(k) for k in unknown)}; valid keys are: {valid}"
        )
    missing = [k for k, (_, required) in schema.items() if required and k not in table]
    if missing:
        raise where.error(None, f"missing required key(s) {', '.join(repr(k) for k in missing)}")


def _check_kind(value, kind: str, where: _Where, key: str) -> None:
    """Check the TOML type of ``value`` against the schema kind (not the shape)."""
    ok = {
        "string": lambda v: isinstance(v, str),
        "integer": _is_integer,
        "number": _is_number,
        "boolean": lambda v: isinstance(v, bool),
        "table": lambda v: isinstance(v, dict),
        "string_list": lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v),
        "number_table": lambda v: isinstance(v, dict) and all(_is_number(x) for x in v.values()),
        "box": lambda v: isinstance(v, dict),
        "vector": lambda v: isinstance(v, list) and all(_is_number(x) for x in v),
        "int_vector": lambda v: isinstance(v, list) and all(_is_integer(x) for x in v),
        "matrix": _is_matrix_literal,
        "matrix_or_auto": lambda v: v == "auto" or _is_matrix_literal(v),
        "matrix_or_stationary": lambda v: v == "stationary" or _is_matrix_literal(v),
    }[kind]
    if not ok(value):
        raise _type_error(where, key, kind, value)
    if kind.startswith("matrix") and not isinstance(value, str):
        lengths = [len(row) for row in value]
        if len(set(lengths)) > 1:
            raise where.error(key, f"rows of {key} have different lengths {lengths}")


def _is_matrix_literal(value) -> bool:
    return (
        isinstance(value, list)
        and len(value) > 0
        and all(isinstance(row, list) and all(_is_number(x) for x in row) for row in value)
    )


def _read_section(table: Mapping, schema: Mapping, where: _Where) -> dict:
    """Check keys and the type of every present value; return a plain dict."""
    _check_keys(table, schema, where)
    for key, value in table.items():
        _check_kind(value, schema[key][0], where, key)
    return dict(table)


def _read_box(value: Mapping, where: _Where, key: str, *, dim: int) -> Box:
    sub = where.sub(key)
    _read_section(value, _BOX, sub)
    try:
        box = Box(value["lower"], value["upper"], name=key)
    except StochsynthError as exc:
        raise where.error(key, str(exc)) from exc
    if box.dim != dim:
        raise where.error(key, f"expected dimension {dim}, got dimension {box.dim}")
    return box


@overload
def _positive_int(table: Mapping, key: str, where: _Where, default: int, *, minimum: int = 1) -> int: ...


@overload
def _positive_int(table: Mapping, key: str, where: _Where, default: None = None, *,
                  minimum: int = 1) -> int | None: ...


def _positive_int(table: Mapping, key: str, where: _Where, default: int | None = None, *,
                  minimum: int = 1) -> int | None:
    """The integer ``table[key]`` (``default`` when absent), checked ``>= minimum``."""
    value = table.get(key, default)
    if value is not None and value < minimum:
        raise where.error(key, f"expected an integer >= {minimum}, got {value}")
    return value


def _required_int(table: Mapping, key: str, where: _Where, *, minimum: int = 1) -> int:
    """The integer of a required key (present: the schema checked it), checked ``>= minimum``."""
    value = table[key]
    if value < minimum:
        raise where.error(key, f"expected an integer >= {minimum}, got {value}")
    return value


def _int_vector(table: Mapping, key: str, where: _Where, *, length: int, what: str) -> tuple:
    value = table[key]
    if len(value) != length:
        raise where.error(key, f"expected {length} entries (one per {what}), got {len(value)}")
    if any(v < 1 for v in value):
        raise where.error(key, f"expected integers >= 1, got {value}")
    return tuple(int(v) for v in value)


def _choice(table: Mapping, key: str, where: _Where, choices: tuple, default: str) -> str:
    value = table.get(key, default)
    if value not in choices:
        options = " or ".join(repr(c) for c in choices)
        raise where.error(key, f"expected {options}, got {value!r}")
    return value


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------


def _matrix(where: _Where, key: str, value, shape) -> np.ndarray:
    try:
        return as_matrix(key, value, shape)
    except StochsynthError as exc:
        raise where.error(key, str(exc)) from exc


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


def _parse_grid(table: Mapping, where: _Where, system) -> GridConfig:  # noqa: C901, PLR0912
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
    if relation != "lmi":
        for key in _LMI_ONLY:
            if key in sec:
                raise where.error(key, f"not used with relation = {relation!r} (delta = 0; its label margins are "
                                       "computed from the kernel's deviation); name eps only with relation = 'lmi'")
    start = cast(StartMode, _choice(sec, "start", where, START_MODES, DEFAULT_START))
    if start == "point" and relation == "lmi":
        raise where.error("start", "'point' needs a delta = 0 relation ('auto' or 'reach': the sub-problem from "
                                   "x1 starts its error box at the half cell)")
    eps = readonly_array(sec.get("eps", [0.0]))
    if eps.size == 0 or np.any(eps < 0):
        raise where.error("eps", f"expected one precision >= 0 per layer, got {sec['eps']}")
    delta = _grid_delta(sec, where, n_layers=eps.size)
    if delta is None and np.any(eps == 0) and relation == "lmi":
        raise where.error(
            "eps", "a precision of 0 needs an explicit [grid] delta (no guarantee is computed)"
        )
    deviation = None
    if "deviation" in sec:
        deviation = readonly_array(sec["deviation"])
        if deviation.size != n or np.any(deviation < 0):
            raise where.error("deviation", f"expected {n} entries >= 0, got {sec['deviation']}")
    K = None if relation == "lmi" else "auto"  # a delta = 0 relation chooses its gain unless given one
    if "K" in sec:
        K = "auto" if sec["K"] == "auto" else _matrix(where, "K", sec["K"], (m, n))
    switching = _choice(sec, "switching", where, SWITCHINGS, DEFAULT_SWITCHING)
    surrogate = None
    if "surrogate_cells" in sec:
        surrogate = _int_vector(sec, "surrogate_cells", where, length=n, what="state axis")
    if switching == "surrogate" and surrogate is None:
        raise where.error("surrogate_cells", "required when switching = 'surrogate'")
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
        switching=cast(Switching, switching),
        surrogate_cells=surrogate,
        sublattice=_positive_int(sec, "sublattice", where, DEFAULT_SUBLATTICE),
        start=start,
    )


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


def _parse_waypoints(  # noqa: C901
    table: Mapping, where: _Where, system: LinearStochasticSystem, *, has_grid: bool
) -> WaypointConfig:
    sec = _read_section(table, _WAYPOINTS, where)
    delta = float(sec["delta"])
    if not 0 < delta < 1:
        raise where.error("delta", f"expected Delta_w in (0, 1), got {delta}")
    if "K" not in sec:
        K = readonly_array(np.zeros((system.m, system.n)))
    elif sec["K"] == "auto":
        K = "auto"
    else:
        K = _matrix(where, "K", sec["K"], (system.m, system.n))
    Dw = sec.get("Dw")
    if Dw is not None and Dw != "stationary":
        Dw = _matrix(where, "Dw", Dw, (system.n, system.n))
    eps_w = sec.get("eps_w")
    if eps_w is not None and eps_w <= 0:
        raise where.error("eps_w", f"expected a number > 0, got {eps_w}")
    options: dict[str, int | float] = {}
    for key in _SAMPLER_INTS:
        if key in sec:
            options[key] = _required_int(sec, key, where)
    for key in ("goal_bias", "input_reserve"):
        if key in sec:
            value = float(sec[key])
            if not 0.0 <= value <= 1.0 or (key == "input_reserve" and not 0.0 < value < 1.0):
                raise where.error(key, f"expected a number in {'(0, 1)' if key == 'input_reserve' else '[0, 1]'}, got {value}")
            options[key] = value
    return WaypointConfig(
        samples=_required_int(sec, "samples", where),
        steps=_required_int(sec, "steps", where),
        delta=delta,
        K=K,
        seed=_positive_int(sec, "seed", where, 0, minimum=0),
        operator=cast(WaypointOperator, _choice(sec, "operator", where, WAYPOINT_OPERATORS, DEFAULT_WAYPOINT_OPERATOR)),
        eps_w=None if eps_w is None else float(eps_w),
        max_rounds=_positive_int(sec, "max_rounds", where, DEFAULT_MAX_ROUNDS),
        Dw=Dw,
        tube=cast(Tube, _choice(sec, "tube", where, TUBES, DEFAULT_TUBE)),
        sampler=cast(Sampler, _choice(sec, "sampler", where, SAMPLERS, "goal" if has_grid else DEFAULT_SAMPLER)),
        start_states=_choice(sec, "start_states", where, ("lattice", "x0"), "lattice"),
        options=tuple(sorted(options.items())),
    )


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

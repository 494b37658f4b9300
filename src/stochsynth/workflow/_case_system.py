"""Case files: the model and its specification ([system], [regions], [spec], x0)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .._validation import readonly_array
from ..errors import SpecificationError, StochsynthError, one_line
from ..model import LinearStochasticSystem, NonlinearStochasticSystem, RegionSet
from ..spec import parse_scltl
from ._schema import (
    _BOX,
    _SPEC,
    _SYSTEM,
    _describe,
    _matrix,
    _positive_int,
    _read_box,
    _read_section,
    _Where,
)

__all__: list[str] = []  # the section parsers serve _case only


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


def _check_formula(formula: str, regions: RegionSet, where: _Where) -> None:
    """Check that ``formula`` is scLTL over the region names (syntax, co-safety, atoms)."""
    try:
        parse_scltl(formula, atoms=regions.atoms)
    except SpecificationError as exc:
        raise where.error("formula", one_line(str(exc))) from exc


def _parse_x0(value, where: _Where, system: LinearStochasticSystem | NonlinearStochasticSystem) -> np.ndarray | None:
    if value is None:
        return None
    x0 = readonly_array(value)
    if x0.shape != (system.n,):
        raise where.error("x0", f"expected {system.n} entries (the state dimension), got {len(value)}")
    if not system.states.contains(x0):
        raise where.error("x0", f"expected a point of the state space {system.states!r}, got {value}")
    return x0

"""The case-file schema (section -> key -> type, required) and its generic TOML validator.

Every mistake raises :class:`~stochsynth.errors.CaseFileError` naming the file, the section and
the key, then what was expected (``docs/case_files.md``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import overload

import numpy as np

from .._validation import as_matrix
from ..errors import CaseFileError, StochsynthError
from ..model import Box

__all__: list[str] = []  # the schema and its validator serve the case-file parsers (_case*) only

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
    "optimum_bound": ("boolean", False),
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

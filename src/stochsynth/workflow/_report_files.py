"""The files of a :class:`RunReport`: its JSON document (schema version 2) and its ``.npz`` values."""

from __future__ import annotations

import json
from dataclasses import fields, is_dataclass
from pathlib import Path

import numpy as np

from ..errors import InvalidValueError
from ..synthesis import PointStart, ValueStats
from ._report import RunReport, SimulationSummary, SubProblemReport

__all__ = ["SCHEMA_VERSION", "report_to_json", "save_values", "write_json"]

#: The layout of :func:`report_to_json`: 2 nests one object per part (1 was flat).
SCHEMA_VERSION = 2


def _simulation_json(s: SimulationSummary) -> dict:
    return {"runs": s.runs, "successes": s.successes, "rate": s.rate, "ci_low": s.ci_low, "ci_high": s.ci_high,
            "confidence": s.confidence, "horizon": s.horizon,
            "in_relation": None if s.in_relation is None else dict(zip(("successes", "ci_low", "ci_high"),
                                                                       s.in_relation))}


def _plain(value):
    """``value`` in JSON types: a part as an object of its fields, tuples as lists."""
    if isinstance(value, SimulationSummary):
        return _simulation_json(value)
    if isinstance(value, ValueStats | SubProblemReport):
        return value.as_dict()
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def report_to_json(report: RunReport) -> dict:
    """The JSON document of a run (a plain dict of JSON types), one object per part.

    Parameters
    ----------
    report : RunReport

    Returns
    -------
    dict
        ``schema_version`` (2), ``certified``, ``not_certified_because``, ``probability_x0``, then
        one object per part of :class:`RunReport` with its fields as keys (``null`` for an absent
        part): ``case``, ``bound``, ``grid``, ``waypoints``, ``solver``, ``simulation``, ``cost``;
        and ``plots``.
    """
    r = report
    return {
        "schema_version": SCHEMA_VERSION,
        "certified": r.certified,
        "not_certified_because": list(r.not_certified_because),
        "probability_x0": r.probability_x0,
        "case": _plain(r.case),
        "bound": _plain(r.bound),
        "grid": _plain(r.grid),
        "waypoints": _plain(r.waypoints),
        "solver": _plain(r.solver),
        "simulation": _plain(r.simulation),
        "cost": _plain(r.cost),
        "plots": list(r.plots),
    }


def write_json(report: RunReport, path) -> Path:
    """Write :func:`report_to_json` to ``path`` (indented, UTF-8).

    Parameters
    ----------
    report : RunReport
    path : path-like
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report_to_json(report), indent=2) + "\n", encoding="utf-8")
    return path


def save_values(report: RunReport, path) -> Path:
    """Save the values to an ``.npz`` file.

    Keys: ``values`` (certified, grid layers x DFA states x cells), ``fixed_point_values`` (same
    shape), ``axis0``, ``axis1``, ... (cell centres per axis), ``dfa_states``; with waypoints
    ``waypoints`` (W, n), ``waypoint_values`` (certified, DFA states x W) and
    ``waypoint_fixed_point_values``.  A point start has no per-cell bound of the specification:
    its file holds ``point_start_x0``, ``point_start_bound``, ``point_start_input``,
    ``point_start_dfa_state``, ``note``, and the sub-problem's arrays under ``sub_problem_values``
    and ``sub_problem_fixed_point_values``.

    Parameters
    ----------
    report : RunReport
    path : path-like
    """

    result = report.result
    if result is None:
        raise InvalidValueError("save_values needs a report that holds its SynthesisResult (from run_case)")
    arrays: dict[str, np.ndarray] = {}
    prefix = ""
    if isinstance(result, PointStart):
        arrays.update(point_start_x0=np.asarray(result.x0), point_start_bound=np.asarray(result.bound),
                      point_start_input=np.asarray([] if result.u is None else result.u, dtype=float),
                      point_start_dfa_state=np.asarray(result.dfa.states[result.q]),
                      note=np.asarray(SubProblemReport.NOTE))
        result, prefix = result.sub_result, "sub_problem_"
    arrays["dfa_states"] = np.asarray(result.dfa.states)
    grid, roadmap = result.grid, result.problem.roadmap
    if result.values.grid is not None and grid is not None:
        shape = result.values.grid.shape[:2] + tuple(grid.cells)
        arrays[f"{prefix}values"] = np.asarray(result.values.grid).reshape(shape)
        arrays[f"{prefix}fixed_point_values"] = np.asarray(result.fixed_point_values.grid).reshape(shape)
        for i, axis in enumerate(grid.axes):
            arrays[f"axis{i}"] = np.asarray(axis)
    if result.values.waypoint is not None and roadmap is not None:
        arrays["waypoints"] = np.asarray(roadmap.points)
        arrays["waypoint_values"] = np.asarray(result.values.waypoint)
        arrays["waypoint_fixed_point_values"] = np.asarray(result.fixed_point_values.waypoint)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)  # pyright: ignore[reportArgumentType]  # numpy stubs match **arrays to allow_pickle
    return path

"""Controller files: writing one (:func:`save_controller`), whole or not at all."""

from __future__ import annotations

import json
import os
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from .._provenance import provenance
from ..errors import InvalidValueError
from ..synthesis import PointStart, SynthesisResult
from ._file_format import _HEADER, CONTROLLER_FORMAT, CONTROLLER_FORMAT_VERSION, _checksum, _json_document
from ._file_members import _Writer
from ._file_problem import _abstraction, _dfa, _regions, _relation, _system
from ._file_roadmap import _roadmap
from ._file_solution import _policy, _stats, _values

__all__ = ["save_controller"]


def _result(w: _Writer, result: SynthesisResult) -> dict:
    problem = result.problem
    accepting = np.asarray(problem.dfa.accepting_mask, dtype=bool)
    out = {"horizon": problem.horizon, "waypoint_operator": problem.waypoint_operator, "kind": problem.kind,
           "policy": _policy(w, result.policy), "values": _values(w, "values", result.values, accepting),
           "stats": _stats(result.stats), "certification": list(result.certification.reasons),
           "switching": result.switching, "dfa": _dfa(w, problem.dfa), "regions": _regions(w, problem.regions)}
    same = result.fixed_point_values is result.values
    out["fixed_point_is_values"] = same
    if not same:
        out["fixed_point"] = _values(w, "fixed_point", result.fixed_point_values, accepting)
    if problem.grid is not None:
        out["grid"] = _abstraction(w, problem.grid.abstraction)
        out["relation"] = _relation(w, problem.grid)
    if problem.roadmap is not None:
        out["roadmap"] = _roadmap(w, problem.roadmap)
    return out


def save_controller(result, path) -> Path:
    """Write ``result`` (a grid, waypoint or heterogeneous result, or a point start) to one file.

    Parameters
    ----------
    result : SynthesisResult or PointStart
    path : path-like
        The file (written whole or not at all).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    InvalidValueError
        Something the file cannot hold (a result on custom dynamics).
    """
    w = _Writer()
    point = result if isinstance(result, PointStart) else None
    base = result.sub_result if point is not None else result
    if not isinstance(base, SynthesisResult):
        raise InvalidValueError(f"save_controller needs a SynthesisResult or a PointStart, got {type(result).__name__}")
    system = _system(w, base.problem.system)
    header = {"format": CONTROLLER_FORMAT, "format_version": CONTROLLER_FORMAT_VERSION, "written_by": provenance(),
              "created": datetime.now(UTC).isoformat(timespec="seconds"), "system": system,
              "start": "cell" if point is None else "point", "result": _result(w, base)}
    header["kind"] = header["result"]["kind"]
    header["certification"] = list((result.certification if point is None else point.certification).reasons)
    if point is not None:
        w.put("point_start/x0", point.x0)
        if point.u is not None:
            w.put("point_start/u", point.u)
        header["point_start"] = {"bound": float(point.bound), "q": int(point.q), "u_index": int(point.u_index),
                                 "first_masses_total": float(point.first_masses_total), "horizon": point.horizon,
                                 "dfa_initial": point.dfa.initial}
    header = _json_document(header)
    header["checksum"] = _checksum(header, w.arrays)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    members = {_HEADER: np.frombuffer(json.dumps(header, sort_keys=True).encode("utf-8"), dtype=np.uint8), **w.arrays}
    with open(tmp, "wb") as fh:
        np.savez(fh, **members)  # pyright: ignore[reportArgumentType]  # numpy stubs match **members to allow_pickle
    os.replace(tmp, path)
    return path

"""Controller files: one self-contained, versioned file per result, read back without the kernel.

The file is a NumPy ``.npz`` archive.  Its member ``header`` holds a JSON document (the format
and its version, the package version and commit, every scalar parameter and a SHA-256 checksum
over the header and all arrays); the other members are arrays named by path (``system/A``,
``policy/grid_input``, ...).  Rows of the DFA-state axis that hold their default (a state whose
values a bounded problem never computes) are left out and restored.  Layout and guarantees:
``docs/controller_files.md``.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from .._options import EVALUATIONS
from .._provenance import provenance
from ..abstraction import Grid, GridAbstraction, InputGrid, RobustAbstraction
from ..abstraction.kernels import kernel_deviation
from ..errors import ControllerFileError, InvalidValueError, StochsynthError, one_line
from ..model import Box, BoxRegion, LinearStochasticSystem, NonlinearStochasticSystem, PolytopeRegion, RegionSet
from ..roadmap import RoadmapStats, WaypointEdges, WaypointRoadmap, roadmap_graph
from ..similarity import SimilarityResult, reach_relation
from ..spec import DFA
from ..synthesis import (
    Certification,
    Decisions,
    FixedHorizon,
    GridLayers,
    PointStart,
    SolverStats,
    StationaryPolicy,
    SynthesisProblem,
    SynthesisResult,
    TimeVaryingPolicy,
    Tolerance,
    Values,
)
from ._controller import RefinedController
from ._point_start import PointStartController

__all__ = ["CONTROLLER_FORMAT", "CONTROLLER_FORMAT_VERSION", "ControllerFile", "load_controller", "read_controller_file",
           "restore_result", "save_controller"]

CONTROLLER_FORMAT = "stochsynth-controller"
#: The layout this version writes and the newest it reads.
CONTROLLER_FORMAT_VERSION = 1
_HEADER = "header"


@dataclass(frozen=True, eq=False)
class ControllerFile:
    """What a controller file says about itself.

    Attributes
    ----------
    path : pathlib.Path
    header : dict
        The whole JSON header.
    format_version : int
    package_version : str
        The stochsynth that wrote it.
    commit : str or None
        Its git commit (``None`` when it was not run from a checkout).
    start : {"cell", "point"}
    certified : bool
        Whether the stored bound was certified when the file was written.
    """

    path: Path
    header: dict

    @property
    def format_version(self) -> int:
        return int(self.header["format_version"])

    @property
    def package_version(self) -> str:
        return str(self.header["written_by"]["version"])

    @property
    def commit(self) -> str | None:
        return self.header["written_by"]["commit"]

    @property
    def start(self) -> str:
        return str(self.header["start"])

    @property
    def certified(self) -> bool:
        return not self.header["certification"]

    def __str__(self) -> str:
        wb = self.header["written_by"]
        commit = "" if wb["commit"] is None else f", commit {wb['commit'][:12]}{' (dirty)' if wb['dirty'] else ''}"
        return (f"{self.path}: stochsynth controller (format {self.format_version}, written by stochsynth "
                f"{wb['version']}{commit} on {self.header['created']}), {self.header['kind']}, start "
                f"{self.start}, {'certified' if self.certified else 'NOT certified'}")


# -- writing ----------------------------------------------------------------------------------------


class _Writer:
    def __init__(self):
        self.arrays: dict[str, np.ndarray] = {}

    def put(self, name: str, value) -> None:
        self.arrays[name] = np.ascontiguousarray(value)


def _system(w: _Writer, system: LinearStochasticSystem | NonlinearStochasticSystem) -> dict:
    """The model's arrays; the header entry says which kind (a nonlinear one keeps its expressions)."""
    linear = isinstance(system, LinearStochasticSystem)
    if not linear and system.expressions is None:
        raise InvalidValueError("a controller file keeps a nonlinear system as its expressions; this one's f is a "
                                "Python function, which a file cannot hold")
    for name in ("A", "B", "Bw", "C", "offset") if linear else ("Bw", "C"):
        w.put(f"system/{name}", np.asarray(getattr(system, name), dtype=float))
    for box in ("states", "inputs"):
        w.put(f"system/{box}/lower", getattr(system, box).lower)
        w.put(f"system/{box}/upper", getattr(system, box).upper)
    if linear:
        return {"type": "linear"}
    assert isinstance(system, NonlinearStochasticSystem) and system.expressions is not None  # refused above
    return {"type": "nonlinear", "f": list(system.expressions), "parameters": dict(system.parameters)}


def _regions(w: _Writer, regions: RegionSet) -> list:
    out = []
    for i, r in enumerate(regions):
        if isinstance(r, BoxRegion):
            w.put(f"regions/{i}/lower", r.lower)
            w.put(f"regions/{i}/upper", r.upper)
            out.append({"name": r.name, "kind": "box"})
        else:
            w.put(f"regions/{i}/H", r.H)
            w.put(f"regions/{i}/h", r.h)
            out.append({"name": r.name, "kind": "polytope"})
    return out


def _dfa(w: _Writer, dfa: DFA) -> dict:
    w.put("dfa/table", np.asarray(dfa.table))
    return {"states": list(dfa.states), "initial": dfa.initial, "accepting": sorted(dfa.accepting),
            "atoms": list(dfa.atoms), "traps": sorted(dfa.traps), "labels": list(dfa.labels)}


def _abstraction(w: _Writer, ab: GridAbstraction | RobustAbstraction) -> dict:
    if isinstance(ab, RobustAbstraction):
        w.put("grid/lower", ab.grid.lower)
        w.put("grid/upper", ab.grid.upper)
        w.put("inputs/points", ab.inputs.points)
        for i, f in enumerate(ab.inputs.factors or ()):
            w.put(f"inputs/factor/{i}", f)
        return {"cells": [int(c) for c in ab.grid.cells], "kernel": "robust", "step_loss": float(ab.loss_target),
                "input_factors": 0 if ab.inputs.factors is None else len(ab.inputs.factors)}
    if ab.dynamics is not None:
        raise InvalidValueError("a result on custom dynamics f(x, u) cannot be saved: the file stores the linear model")
    w.put("grid/lower", ab.grid.lower)
    w.put("grid/upper", ab.grid.upper)
    w.put("grid/deviation", ab.deviation)
    w.put("inputs/points", ab.inputs.points)
    for i, f in enumerate(ab.inputs.factors or ()):
        w.put(f"inputs/factor/{i}", f)
    return {"cells": [int(c) for c in ab.grid.cells], "kernel": ab.kernel, "sublattice": int(ab.sublattice),
            "truncation": float(ab.truncation), "halfwidth": [int(h) for h in ab.halfwidth],
            "input_factors": 0 if ab.inputs.factors is None else len(ab.inputs.factors)}


def _relation(w: _Writer, layers: GridLayers) -> dict:
    w.put("layers/delta", layers.delta)
    w.put("layers/eps", layers.eps)
    w.put("layers/D", layers.D)
    if layers.K is not None:
        w.put("layers/K", layers.K)
    if layers.masks is not None:
        w.put("layers/masks", layers.masks)
    if layers.robust:
        return {"kind": "robust"}
    given = layers.reach_given
    if given is not None:
        w.put("relation/deviation", given.deviation)
        w.put("relation/initial", given.initial)
        if given.K is not None:
            w.put("relation/K", given.K)
        return {"kind": "reach", "steps": None if given.unbounded else int(given.steps)}
    sim = layers.similarity
    if sim is None:
        return {"kind": "explicit"}
    for name in ("precisions", "delta_matrix", "alpha", "D", "F", "r", "lam", "deviation"):
        w.put(f"relation/{name}", getattr(sim, name))
    if sim.K is not None:
        w.put("relation/K", sim.K)
    w.put("relation/abstract_inputs/lower", sim.abstract_inputs.lower)
    w.put("relation/abstract_inputs/upper", sim.abstract_inputs.upper)
    return {"kind": "lmi", "status": [list(r) for r in sim.status], "solver": [list(r) for r in sim.solver],
            "input_share": float(sim.input_share), "D_source": sim.D_source, "scalar": bool(sim.scalar),
            "notes": list(sim.notes), "system": sim.system is not None}


_DECISIONS = tuple(f.name for f in fields(Decisions))


def _decision_default(field_name: str, arr: np.ndarray) -> np.ndarray:
    """The value synthesis leaves where it computes nothing (``arr``'s shape and dtype)."""
    if field_name == "grid_layer":  # stay in the own layer: axis -3 is the layer
        nr = arr.shape[-3]
        return np.broadcast_to(np.arange(nr, dtype=arr.dtype).reshape((nr, 1, 1)), arr.shape[-3:])
    if field_name == "grid_input":
        return np.zeros(arr.shape[-3:], dtype=arr.dtype)
    return np.full(arr.shape[-2:] if field_name.startswith("waypoint") else arr.shape[-3:], -1, dtype=arr.dtype)


def _row_view(arr: np.ndarray, q_axis: int, timed: bool) -> np.ndarray:
    """``arr`` with its DFA-state axis first, or (``timed``) its (time, state) pairs as one axis."""
    if not timed:
        return np.moveaxis(arr, q_axis, 0)
    moved = np.moveaxis(arr, q_axis, 1)  # (T, Q, ...)
    return moved.reshape((moved.shape[0] * moved.shape[1],) + moved.shape[2:])


def _put_rows(w: _Writer, name: str, arr: np.ndarray, default: np.ndarray, q_axis: int, timed: bool = False) -> None:
    """``arr`` with the rows of the DFA-state axis ``q_axis`` (per time step when ``timed``) that
    equal ``default`` left out."""
    rows = _row_view(arr, q_axis, timed)
    base = _row_view(np.broadcast_to(default, arr.shape), q_axis, timed)
    keep = np.array([not np.array_equal(rows[k], base[k]) for k in range(rows.shape[0])], dtype=bool)
    w.put(f"{name}/rows", np.flatnonzero(keep).astype(np.int64))
    w.put(f"{name}/data", rows[keep])
    w.put(f"{name}/shape", np.asarray(arr.shape, dtype=np.int64))


def _decisions(w: _Writer, prefix: str, d: Decisions, timed: bool = False) -> list[str]:
    present = []
    for name in _DECISIONS:
        arr = getattr(d, name)
        if arr is None:
            continue
        arr = np.asarray(arr)
        present.append(name)
        q_axis = arr.ndim - 2  # (..., Q, N) or (..., Q, W)
        _put_rows(w, f"{prefix}/{name}", arr, _decision_default(name, arr), q_axis, timed)
    return present


def _value_default(values: np.ndarray, accepting: np.ndarray, q_axis: int) -> np.ndarray:
    shape = [1] * values.ndim
    shape[q_axis] = values.shape[q_axis]
    return np.broadcast_to(accepting.astype(float).reshape(shape), values.shape)


def _values(w: _Writer, prefix: str, values: Values, accepting: np.ndarray) -> list[str]:
    present = []
    if values.grid is not None:
        g = np.asarray(values.grid)
        _put_rows(w, f"{prefix}/grid", g, _value_default(g, accepting, 1), 1)
        present.append("grid")
    if values.waypoint is not None:
        v = np.asarray(values.waypoint)
        _put_rows(w, f"{prefix}/waypoint", v, _value_default(v, accepting, 0), 0)
        present.append("waypoint")
    return present


def _policy(w: _Writer, policy) -> dict:
    if isinstance(policy, StationaryPolicy):
        return {"type": "stationary", "fields": _decisions(w, "policy", policy.decisions)}
    return {"type": "time_varying", "horizon": int(policy.horizon),
            "fields": _decisions(w, "policy/by_step", policy.by_step, timed=True),
            "after": _decisions(w, "policy/after", policy.after)}


def _stats(stats: SolverStats) -> dict:
    term = stats.termination
    termination = ({"type": "horizon", "steps": int(term.steps)} if isinstance(term, FixedHorizon) else
                   {"type": "tolerance", "tolerance": float(term.tolerance), "max_sweeps": int(term.max_sweeps)})
    return {"termination": termination, "sweeps": int(stats.sweeps), "converged": bool(stats.converged),
            "final_change": float(stats.final_change), "evaluation_sweeps": int(stats.evaluation_sweeps),
            "evaluation_converged": stats.evaluation_converged, "policy_gap": stats.policy_gap,
            "timings": {k: float(v) for k, v in stats.timings.items()}, "discount": float(stats.discount),
            "evaluation_method": stats.evaluation_method}


def _roadmap(w: _Writer, rm: WaypointRoadmap) -> dict:
    for name in ("points", "Dw", "K", "letters", "tube_radii", "goal", "goal_connected"):
        w.put(f"roadmap/{name}", getattr(rm, name))
    for name in ("source", "target", "inputs", "states", "letters"):
        w.put(f"roadmap/edges/{name}", getattr(rm.edges, name))
    stats = {f.name: getattr(rm.stats, f.name) for f in fields(RoadmapStats)}
    if stats["start_states_covered"] is not None:
        stats["start_states_covered"] = [bool(b) for b in stats["start_states_covered"]]
    return {"eps_w": float(rm.eps_w), "steps": int(rm.steps), "delta_w": float(rm.delta_w), "atoms": list(rm.atoms),
            "strongly_connected": bool(rm.strongly_connected), "n_components": int(rm.n_components), "tube": rm.tube,
            "endpoint_slack": float(rm.endpoint_slack), "stats": _json_document(stats),
            "system": rm.system is not None, "regions": rm.regions is not None}


def _json_document(header: dict) -> dict:
    """``header`` with numpy scalars made plain and non-finite floats ``None`` (JSON has no NaN)."""
    out = _jsonable(header)
    assert isinstance(out, dict)  # a dict stays a dict
    return out


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return None if not np.isfinite(obj) else float(obj)  # JSON has no NaN
    if isinstance(obj, (np.integer, np.bool_)):
        return obj.item()
    return obj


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


def _checksum(header: dict, arrays: dict[str, np.ndarray]) -> str:
    digest = hashlib.sha256(json.dumps(header, sort_keys=True, allow_nan=False).encode("utf-8"))
    for name in sorted(arrays):
        a = arrays[name]
        digest.update(f"{name}|{a.dtype.str}|{a.shape}".encode())
        digest.update(a.tobytes())
    return digest.hexdigest()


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


# -- reading ----------------------------------------------------------------------------------------


class _Reader:
    def __init__(self, path: Path, arrays: dict[str, np.ndarray]):
        self.path, self.arrays = path, arrays

    def get(self, name: str) -> np.ndarray:
        try:
            return self.arrays[name]
        except KeyError:
            raise ControllerFileError(f"{self.path}: damaged controller file: member {name!r} is missing") from None

    def maybe(self, name: str) -> np.ndarray | None:
        return self.arrays.get(name)

    def shape(self, name: str) -> tuple[int, ...]:
        raw = self.get(f"{name}/shape")
        if raw.ndim != 1 or raw.dtype.kind not in "iu" or np.any(raw < 0):
            raise ControllerFileError(f"{self.path}: damaged controller file: {name!r} has a bad shape")
        return tuple(int(s) for s in raw)

    def rows(self, name: str, default: np.ndarray, q_axis: int, timed: bool = False) -> np.ndarray:
        shape = self.shape(name)
        data = self.get(f"{name}/data")
        index = self.get(f"{name}/rows")
        count = shape[q_axis] * (shape[0] if timed else 1)
        row_shape = tuple(s for k, s in enumerate(shape) if k != q_axis and not (timed and k == 0))
        if (index.ndim != 1 or index.dtype.kind not in "iu" or np.any(index < 0) or np.any(index >= count)
                or np.unique(index).size != index.size or data.shape != (index.size,) + row_shape):
            raise ControllerFileError(f"{self.path}: damaged controller file: {name!r} has rows that do not fit")
        full = np.empty(shape, dtype=data.dtype)
        np.copyto(full, np.broadcast_to(default, shape))
        if timed:  # row k is (time k // Q, state k % Q)
            n_q = shape[q_axis]
            np.moveaxis(full, q_axis, 1)[index // n_q, index % n_q] = data
        else:
            np.moveaxis(full, q_axis, 0)[index] = data
        full.setflags(write=False)
        return full


def read_controller_file(path) -> tuple[ControllerFile, dict[str, np.ndarray]]:
    """The header and the arrays of a controller file, checked (format, version, checksum).

    Parameters
    ----------
    path : path-like

    Raises
    ------
    ControllerFileError
        A missing, foreign, damaged, altered or newer-format file (one line, naming the file).
    """
    path = Path(path)
    if not path.is_file():
        raise ControllerFileError(f"{path}: no such controller file")
    arrays = _read_members(path)
    header = _decode_header(path, arrays.pop(_HEADER))
    _check_format(path, header)
    _check_checksum(path, header, arrays)
    _check_header(path, header)
    return ControllerFile(path, header), arrays


def _read_members(path: Path) -> dict[str, np.ndarray]:
    """Every member of the archive at ``path``, the header included (refused: not an archive, no header, no arrays)."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            if _HEADER not in archive.files:
                raise ControllerFileError(f"{path}: not a stochsynth controller file (no header)")
            arrays = {name: archive[name] for name in archive.files}
    except ControllerFileError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, AttributeError, TypeError) as exc:
        raise ControllerFileError(f"{path}: not a stochsynth controller file, or a damaged one ({exc})") from None
    if not all(isinstance(a, np.ndarray) for a in arrays.values()):
        raise ControllerFileError(f"{path}: damaged controller file: a member is not an array")
    return arrays


def _decode_header(path: Path, raw: np.ndarray):
    """The JSON document of the ``header`` member (any JSON value: :func:`_check_format` checks it is a dict)."""
    try:
        return json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, AttributeError) as exc:
        raise ControllerFileError(f"{path}: damaged controller file: its header is not JSON ({exc})") from None


def _check_format(path: Path, header) -> None:
    """The header names this format, in a version this stochsynth reads."""
    if not isinstance(header, dict) or header.get("format") != CONTROLLER_FORMAT:
        what = header.get("format") if isinstance(header, dict) else type(header).__name__
        raise ControllerFileError(f"{path}: not a stochsynth controller file (format {what!r})")
    version = header.get("format_version")
    if not isinstance(version, int) or version < 1:
        raise ControllerFileError(f"{path}: damaged controller file: format_version {version!r}")
    if version > CONTROLLER_FORMAT_VERSION:
        written_by = header.get("written_by")
        by = written_by.get("version", "?") if isinstance(written_by, dict) else "?"
        raise ControllerFileError(f"{path}: written in controller-file format {version} (stochsynth {by}); this "
                                  f"stochsynth reads format {CONTROLLER_FORMAT_VERSION} and older: upgrade it")


def _check_checksum(path: Path, header: dict, arrays: dict[str, np.ndarray]) -> None:
    """The stored checksum is the one of the header and the arrays (it stays in ``header``, as its last key)."""
    stored = header.pop("checksum", None)
    try:
        computed = _checksum(header, arrays)
    except (ValueError, TypeError) as exc:  # e.g. NaN in the header, which JSON cannot hold
        raise ControllerFileError(f"{path}: damaged controller file: its header cannot be checked ({exc})") from None
    if stored != computed:
        raise ControllerFileError(f"{path}: checksum mismatch: the file was damaged or edited after it was written")
    header["checksum"] = stored


#: Keys of the header and their JSON types (checked before anything is read from them).
_HEADER_KEYS = {"written_by": dict, "created": str, "start": str, "kind": str, "certification": list, "result": dict}


def _check_header(path: Path, header: dict) -> None:
    for key, kind in _HEADER_KEYS.items():
        if not isinstance(header.get(key), kind):
            raise ControllerFileError(f"{path}: damaged controller file: header key {key!r} is missing or not a "
                                      f"{kind.__name__}")
    wb = header["written_by"]
    if not isinstance(wb.get("version"), str) or not all(k in wb for k in ("commit", "dirty")):
        raise ControllerFileError(f"{path}: damaged controller file: header key 'written_by' lacks version/commit/dirty")
    if header["start"] not in ("cell", "point") or (header["start"] == "point") != isinstance(header.get("point_start"), dict):
        raise ControllerFileError(f"{path}: damaged controller file: start {header['start']!r} without its point_start")
    if not all(isinstance(r, str) for r in header["certification"]):
        raise ControllerFileError(f"{path}: damaged controller file: certification must be a list of reasons")


def _restore_system(r: _Reader, spec: dict) -> LinearStochasticSystem | NonlinearStochasticSystem:
    """The model (``spec`` is the header's ``system``; files without one hold a linear model)."""
    g = r.get
    if spec.get("type", "linear") == "nonlinear":
        return NonlinearStochasticSystem(list(spec["f"]), g("system/Bw"), C=g("system/C"),
                                         parameters=dict(spec["parameters"]),
                                         states=(g("system/states/lower"), g("system/states/upper")),
                                         inputs=(g("system/inputs/lower"), g("system/inputs/upper")))
    if spec.get("type", "linear") != "linear":
        raise ControllerFileError(f"{r.path}: damaged controller file: unknown system type {spec.get('type')!r}")
    return LinearStochasticSystem(g("system/A"), g("system/B"), g("system/Bw"), C=g("system/C"), offset=g("system/offset"),
                                  states=(g("system/states/lower"), g("system/states/upper")),
                                  inputs=(g("system/inputs/lower"), g("system/inputs/upper")))


def _restore_regions(r: _Reader, spec: list) -> RegionSet:
    out = []
    for i, item in enumerate(spec):
        if item["kind"] == "box":
            out.append(BoxRegion(item["name"], r.get(f"regions/{i}/lower"), r.get(f"regions/{i}/upper")))
        else:
            out.append(PolytopeRegion(item["name"], r.get(f"regions/{i}/H"), r.get(f"regions/{i}/h")))
    return RegionSet(out)


def _restore_dfa(r: _Reader, spec: dict) -> DFA:
    return DFA(states=spec["states"], initial=spec["initial"], accepting=spec["accepting"], atoms=spec["atoms"],
               table=r.get("dfa/table"), traps=spec["traps"], labels=spec["labels"])


def _restore_layers(r: _Reader, spec: dict, system) -> GridLayers:
    grid_spec, rel = spec["grid"], spec["relation"]
    grid = Grid(Box(r.get("grid/lower"), r.get("grid/upper")), grid_spec["cells"])
    factors = [r.get(f"inputs/factor/{i}") for i in range(grid_spec["input_factors"])] or None
    if (rel["kind"] == "robust") != isinstance(system, NonlinearStochasticSystem) or (
            rel["kind"] == "robust") != (grid_spec["kernel"] == "robust"):
        raise ControllerFileError(f"{r.path}: damaged controller file: a robust abstraction belongs to a nonlinear "
                                  "system, and only there")
    if rel["kind"] == "robust":
        ab_robust = RobustAbstraction.restored(system, grid, InputGrid(r.get("inputs/points"), factors),
                                               step_loss=grid_spec["step_loss"])
        return GridLayers(ab_robust, masks=r.maybe("layers/masks"))
    assert isinstance(system, LinearStochasticSystem)  # checked above
    deviation = kernel_deviation(grid, grid_spec["kernel"], grid_spec["sublattice"])  # the kernel's own, not trusted
    if not np.array_equal(deviation, r.get("grid/deviation")):
        raise ControllerFileError(f"{r.path}: damaged controller file: the stored deviation is not the one of its "
                                  f"{grid_spec['kernel']!r} kernel on its grid")
    ab = GridAbstraction.restored(system, grid, InputGrid(r.get("inputs/points"), factors), kernel=grid_spec["kernel"],
                                  sublattice=grid_spec["sublattice"], truncation=grid_spec["truncation"],
                                  deviation=deviation, halfwidth=grid_spec["halfwidth"])
    masks = r.maybe("layers/masks")
    if rel["kind"] == "reach":
        relation = reach_relation(system, r.get("relation/deviation"), r.get("relation/initial"), steps=rel["steps"],
                                  K=r.maybe("relation/K"))
        return GridLayers(ab, relation, masks=masks)
    if rel["kind"] == "lmi":
        g = r.get
        sim = SimilarityResult(
            precisions=g("relation/precisions"), delta_matrix=g("relation/delta_matrix"), alpha=g("relation/alpha"),
            D=g("relation/D"), F=g("relation/F"), r=g("relation/r"), lam=g("relation/lam"),
            status=tuple(tuple(x) for x in rel["status"]), solver=tuple(tuple(x) for x in rel["solver"]),
            deviation=g("relation/deviation"), K=r.maybe("relation/K"), input_share=rel["input_share"],
            abstract_inputs=Box(g("relation/abstract_inputs/lower"), g("relation/abstract_inputs/upper")),
            D_source=rel["D_source"], scalar=rel["scalar"], notes=tuple(rel["notes"]),
            system=system if rel["system"] else None)
        return GridLayers(ab, sim, delta=g("layers/delta"), masks=masks)
    return GridLayers(ab, eps=r.get("layers/eps"), delta=r.get("layers/delta"), D=r.get("layers/D"),
                      K=r.maybe("layers/K"), masks=masks)


def _restore_roadmap(r: _Reader, spec: dict, system, regions) -> WaypointRoadmap:
    g = r.get
    edges = WaypointEdges(g("roadmap/edges/source"), g("roadmap/edges/target"), g("roadmap/edges/inputs"),
                          g("roadmap/edges/states"), g("roadmap/edges/letters"))
    stats = dict(spec["stats"])
    for key in ("coverage", "coverage_outside_entry_box"):
        stats[key] = float("nan") if stats[key] is None else stats[key]
    if stats["start_states_covered"] is not None:
        stats["start_states_covered"] = tuple(stats["start_states_covered"])
    points, letters = g("roadmap/points"), g("roadmap/letters")
    return WaypointRoadmap(points=points, eps_w=spec["eps_w"], Dw=g("roadmap/Dw"), K=g("roadmap/K"), steps=spec["steps"],
                           delta_w=spec["delta_w"], letters=letters, atoms=tuple(spec["atoms"]), edges=edges,
                           graph=roadmap_graph(points, letters, edges.source, edges.target),
                           strongly_connected=spec["strongly_connected"], n_components=spec["n_components"],
                           tube=spec["tube"], tube_radii=g("roadmap/tube_radii"), endpoint_slack=spec["endpoint_slack"],
                           goal=g("roadmap/goal"), goal_connected=g("roadmap/goal_connected"),
                           stats=RoadmapStats(**stats), system=system if spec["system"] else None,
                           regions=regions if spec["regions"] else None)


def _restore_decisions(r: _Reader, prefix: str, names: list[str], timed: bool = False) -> Decisions:
    out = {}
    for name in names:
        if name not in _DECISIONS:
            raise ControllerFileError(f"{r.path}: damaged controller file: unknown decision {name!r}")
        shape = r.shape(f"{prefix}/{name}")
        dtype = r.get(f"{prefix}/{name}/data").dtype
        probe = np.zeros(shape, dtype=dtype)
        q_axis = len(shape) - 2
        out[name] = r.rows(f"{prefix}/{name}", _decision_default(name, probe), q_axis, timed)
    return Decisions._adopt(**out)


def _restore_values(r: _Reader, prefix: str, names: list[str], accepting: np.ndarray) -> Values:
    out = {}
    for name in names:
        shape = r.shape(f"{prefix}/{name}")
        q_axis = 1 if name == "grid" else 0
        values = r.rows(f"{prefix}/{name}", _value_default(np.zeros(shape), accepting, q_axis), q_axis)
        if values.dtype.kind != "f" or not np.all((values >= 0.0) & (values <= 1.0)):  # NaN fails too
            raise ControllerFileError(f"{r.path}: damaged controller file: {prefix}/{name} holds values outside "
                                      "[0, 1] or not finite")
        out[name] = values
    return Values(grid=out.get("grid"), waypoint=out.get("waypoint"))  # read-only already


def _check_decisions(path: Path, policy, problem: SynthesisProblem) -> None:
    """Every stored decision indexes what it selects (an input, a layer, a waypoint, an edge)."""
    nr = 0 if problem.grid is None else problem.grid.n_layers
    n_inputs = 0 if problem.grid is None else problem.grid.abstraction.inputs.n_inputs
    roadmap = problem.roadmap
    n_w, n_e = (0, 0) if roadmap is None else (roadmap.n_waypoints, len(roadmap.edges))
    ranges = {"grid_input": (0, n_inputs), "grid_layer": (0, nr), "grid_to_waypoint": (-1, n_w),
              "waypoint_edge": (-1, n_e), "waypoint_to_grid": (-1, nr)}
    parts = [policy.decisions] if isinstance(policy, StationaryPolicy) else [policy.by_step, policy.after]
    for d in parts:
        for name, (lo, hi) in ranges.items():
            arr = getattr(d, name)
            if arr is not None and arr.size and (arr.dtype.kind not in "iu" or arr.min() < lo or arr.max() >= hi):
                raise ControllerFileError(f"{path}: damaged controller file: the stored {name} decisions lie "
                                          f"outside {lo}..{hi - 1}")


def _restore_stats(spec: dict) -> SolverStats:
    term = spec["termination"]
    method = spec.get("evaluation_method", "sweeps" if spec["evaluation_sweeps"] else None)
    if method not in (None, *EVALUATIONS):
        raise ValueError(f"the stored evaluation method {method!r} is none of {EVALUATIONS}")
    termination = (FixedHorizon(term["steps"]) if term["type"] == "horizon" else
                   Tolerance(term["tolerance"], term["max_sweeps"]))
    return SolverStats(termination, spec["sweeps"], spec["converged"], spec["final_change"], spec["evaluation_sweeps"],
                       spec["evaluation_converged"], spec["policy_gap"], dict(spec["timings"]), spec["discount"],
                       method)


def restore_result(file: ControllerFile, arrays: dict[str, np.ndarray]) -> SynthesisResult | PointStart:
    """The result a controller file holds, rebuilt without the transition kernel.

    Parameters
    ----------
    file : ControllerFile
    arrays : dict of str to ndarray
        From :func:`read_controller_file`.
    """
    r = _Reader(file.path, arrays)
    try:
        return _restore(r, file.header)
    except ControllerFileError:
        raise
    except StochsynthError as exc:  # the stored model is refused where it is rebuilt
        raise ControllerFileError(f"{file.path}: the stored model is invalid: {one_line(str(exc))}") from None
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise ControllerFileError(f"{file.path}: damaged controller file: {type(exc).__name__} {exc}") from None


def _restore(r: _Reader, header: dict) -> SynthesisResult | PointStart:
    spec = header["result"]
    system = _restore_system(r, header.get("system", {"type": "linear"}))
    regions = _restore_regions(r, spec["regions"])
    dfa = _restore_dfa(r, spec["dfa"])
    grid = None if "grid" not in spec else _restore_layers(r, spec, system)
    roadmap = None if "roadmap" not in spec else _restore_roadmap(r, spec["roadmap"], system, regions)
    problem = SynthesisProblem(system, dfa, regions, grid=grid, roadmap=roadmap, horizon=spec["horizon"],
                               waypoint_operator=spec["waypoint_operator"])
    pol = spec["policy"]
    policy = (StationaryPolicy(_restore_decisions(r, "policy", pol["fields"])) if pol["type"] == "stationary" else
              TimeVaryingPolicy(_restore_decisions(r, "policy/by_step", pol["fields"], timed=True), pol["horizon"],
                                _restore_decisions(r, "policy/after", pol["after"])))
    accepting = np.asarray(dfa.accepting_mask, dtype=bool)
    values = _restore_values(r, "values", spec["values"], accepting)
    fixed = values if spec["fixed_point_is_values"] else _restore_values(r, "fixed_point", spec["fixed_point"],
                                                                             accepting)
    _check_decisions(r.path, policy, problem)
    # what the file claims, and what the rebuilt problem finds itself (a relation below the
    # kernel's deviation, an input outside the relation's box, ...)
    certification = Certification(tuple(spec["certification"])).extended(*problem.certification.reasons)
    result = SynthesisResult(problem, policy, values, fixed, _restore_stats(spec["stats"]), certification,
                             spec["switching"])
    if header["start"] != "point":
        return result
    ps = header["point_start"]
    u = r.maybe("point_start/u")
    bound, u_index = float(ps["bound"]), int(ps["u_index"])
    points = None if problem.grid is None else problem.grid.abstraction.inputs.points
    if not 0.0 <= bound <= 1.0 or (u is not None and (points is None or not 0 <= u_index < points.shape[0]
                                                      or not np.array_equal(u, points[u_index]))):
        raise ControllerFileError(f"{r.path}: damaged controller file: the point start's bound or first input")
    point_cert = Certification(tuple(header["certification"])).extended(*problem.certification.reasons)
    return PointStart(bound=bound, q=int(ps["q"]), u=u, u_index=u_index,
                      first_masses_total=ps["first_masses_total"], x0=r.get("point_start/x0"), horizon=ps["horizon"],
                      sub_result=result, dfa=dfa.rerooted(ps["dfa_initial"]), certification=point_cert)


def load_controller(path) -> RefinedController | PointStartController:
    """The controller a file holds, ready to run (``reset``, ``step``, ``bound``; :func:`stochsynth.simulate`).

    Needs no kernel: the grid, the inputs, the relation and the policy are read back.  The
    controller's ``result`` is the stored result; ``file`` says what the file says of itself.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    RefinedController or PointStartController

    Raises
    ------
    ControllerFileError
        A missing, foreign, damaged, altered or newer-format file (one line).
    """
    file, arrays = read_controller_file(path)
    result = restore_result(file, arrays)
    controller = result.controller()
    controller.file = file
    return controller

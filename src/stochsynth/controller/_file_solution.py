"""Controller files: what synthesis computed (the policy's decisions, the values, the solver's statistics)."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import numpy as np

from .._options import EVALUATIONS
from ..errors import ControllerFileError
from ..synthesis import (
    Decisions,
    FixedHorizon,
    SolverStats,
    StationaryPolicy,
    SynthesisProblem,
    Tolerance,
    Values,
)
from ._file_members import _put_rows, _Reader, _Writer

__all__: list[str] = []  # the parts of the controller-file modules


_DECISIONS = tuple(f.name for f in fields(Decisions))


def _decision_default(field_name: str, arr: np.ndarray) -> np.ndarray:
    """The value synthesis leaves where it computes nothing (``arr``'s shape and dtype)."""
    if field_name == "grid_layer":  # stay in the own layer: axis -3 is the layer
        nr = arr.shape[-3]
        return np.broadcast_to(np.arange(nr, dtype=arr.dtype).reshape((nr, 1, 1)), arr.shape[-3:])
    if field_name == "grid_input":
        return np.zeros(arr.shape[-3:], dtype=arr.dtype)
    return np.full(arr.shape[-2:] if field_name.startswith("waypoint") else arr.shape[-3:], -1, dtype=arr.dtype)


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
            "evaluation_method": stats.evaluation_method, "evaluation_seeded": bool(stats.evaluation_seeded),
            "waypoints_seeded": True, "unique_fixed_point_start": bool(stats.unique_fixed_point_start)}


# -- restoring --------------------------------------------------------------------------------------


def _restore_decisions(r: _Reader, prefix: str, names: list[str], timed: bool = False) -> Decisions:
    out = {}
    for name in names:
        if name not in _DECISIONS:
            raise ControllerFileError(f"{r.path}: damaged controller file: unknown decision {name!r}")
        shape = r.shape(f"{prefix}/{name}")
        probe = np.zeros(shape, dtype=r.data(f"{prefix}/{name}", "int").dtype)
        q_axis = len(shape) - 2
        out[name] = r.rows(f"{prefix}/{name}", _decision_default(name, probe), q_axis, timed, kind="int")
    return Decisions._adopt(**out)


def _restore_values(r: _Reader, prefix: str, names: list[str], accepting: np.ndarray) -> Values:
    out = {}
    for name in names:
        shape = r.shape(f"{prefix}/{name}")
        q_axis = 1 if name == "grid" else 0
        values = r.rows(f"{prefix}/{name}", _value_default(np.zeros(shape), accepting, q_axis), q_axis, kind="float")
        if not np.all((values >= 0.0) & (values <= 1.0)):  # NaN fails too
            raise ControllerFileError(f"{r.path}: damaged controller file: {prefix}/{name} holds values outside "
                                      "[0, 1] or not finite")
        out[name] = values
    return Values(grid=out.get("grid"), waypoint=out.get("waypoint"))  # read-only already


def _check_value_shapes(path: Path, prefix: str, values: Values, problem: SynthesisProblem) -> None:
    """The stored values hold the parts of the problem, each of its shape (``(NR, n_states, N)``,
    ``(n_states, W)``): a solve iterate of another shape, or without the waypoints' part, would
    otherwise reach the evaluation that ``verify`` starts from it."""
    n_states = problem.dfa.n_states
    want = {"grid": None if problem.grid is None else (problem.grid.n_layers, n_states, problem.grid.grid.n_cells),
            "waypoint": None if problem.roadmap is None else (n_states, int(problem.roadmap.n_waypoints))}
    for name, shape in want.items():
        arr = getattr(values, name)
        got = None if arr is None else tuple(arr.shape)
        if got != shape:
            raise ControllerFileError(f"{path}: damaged controller file: {prefix}/{name} has shape {got}, the "
                                      f"stored problem's is {shape}")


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
            if arr is not None and arr.size and (arr.min() < lo or arr.max() >= hi):  # integers: _Reader.rows
                raise ControllerFileError(f"{path}: damaged controller file: the stored {name} decisions lie "
                                          f"outside {lo}..{hi - 1}")


def _restore_stats(spec: dict, *, waypoints: bool) -> SolverStats:
    term = spec["termination"]
    method = spec.get("evaluation_method", "sweeps" if spec["evaluation_sweeps"] else None)
    if method not in (None, *EVALUATIONS):
        raise ValueError(f"the stored evaluation method {method!r} is none of {EVALUATIONS}")
    termination = (FixedHorizon(term["steps"]) if term["type"] == "horizon" else
                   Tolerance(term["tolerance"], term["max_sweeps"]))
    return SolverStats(termination, spec["sweeps"], spec["converged"], spec["final_change"], spec["evaluation_sweeps"],
                       spec["evaluation_converged"], spec["policy_gap"], dict(spec["timings"]), spec["discount"],
                       method, _seeded(spec, waypoints), _flag(spec, "unique_fixed_point_start"))


def _flag(spec: dict, key: str) -> bool:
    """A true-or-false entry of the stats (absent from files written before it existed: False)."""
    value = spec.get(key, False)
    if not isinstance(value, bool):
        raise ValueError(f"the stored {key} {value!r} is not true or false")
    return value


def _seeded(spec: dict, waypoints: bool) -> bool:
    """``evaluation_seeded`` (absent from files written before it existed: False).

    With waypoints, files written before ``waypoints_seeded`` existed are read as unseeded: their
    synthesis discounted the grid values only and evaluated from 0, whatever the flag says, and so
    does their re-evaluation then, bit for bit.
    """
    return _flag(spec, "evaluation_seeded") and (_flag(spec, "waypoints_seeded") or not waypoints)

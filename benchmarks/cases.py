"""The paper's benchmark cases as timed pipelines (abstraction, quantification, synthesis).

Each case function returns ``(phases, info)``: ``phases`` maps a phase name to seconds,
``info`` holds a few result numbers (sweeps, bounds) that make the run checkable.  Phases:

``abstraction``
    :func:`stochsynth.abstraction.build_abstraction` (fine grid, and the surrogate grid).
``quantification``
    :func:`stochsynth.similarity.quantify` (Lemma A.1) and, for waypoints, ``waypoint_precision``.
``roadmap``
    :func:`stochsynth.roadmap.build_roadmap` (Alg. 1).
``labelling``, ``surrogate``, ``sweeps``, ``policy``, ``policy_evaluation``
    As reported by the synthesis functions in ``result.timings``; ``policy`` is the last sweep
    (the one that also extracts the policy), estimated as one mean sweep; other keys of
    ``result.timings`` (except ``total``) are copied.
``synthesis``
    The whole synthesis call (contains the phases above).
"""

from __future__ import annotations

import dataclasses
import time

from stochsynth.workflow import load_case
from stochsynth.workflow import run_case as run_workflow

__all__ = ["CASES", "PAPER", "run_benchmark"]


def _phases(report) -> dict:
    """Stage seconds of the workflow plus the synthesis' own phases."""
    phases = {k: v for k, v in vars(report.cost.timings_s).items() if v is not None and k != "total"}
    result = report.result
    t = result.stats.timings
    for key, value in t.items():  # labelling, surrogate, sweeps, policy_evaluation
        if key != "total":
            phases[key] = value
    return phases


def _info(report) -> dict:
    result = report.result
    stats = result.value_stats()
    info = dict(sweeps=int(result.stats.sweeps), converged=bool(result.stats.converged),
                certified=bool(report.certified), bound_max=stats.max, bound_min_nonzero=stats.min_nonzero,
                bound_x0=report.probability_x0, delta=None if report.grid is None else [list(r) for r in report.grid.delta])
    if result.problem.grid is not None:
        ab = result.problem.grid.abstraction
        info.update(cells=ab.n_cells, inputs=ab.n_inputs, layers=int(result.problem.grid.n_layers))
    if result.problem.roadmap is not None:
        wp = report.waypoints
        info.update(waypoints=int(wp.n_waypoints), edges=int(wp.n_edges), eps_w=wp.eps_w)
    return info


def _run(case) -> tuple[dict, dict]:
    case = dataclasses.replace(case, simulate=None)
    t0 = time.perf_counter()
    report = run_workflow(case, quiet=True)
    phases = _phases(report)
    phases["run"] = time.perf_counter() - t0
    return phases, _info(report)


def homogeneous(name: str, switching: str):
    """The paper's two homogeneous grid layers of a shipped case (sec. 7.1 / 7.2), ``switching`` given."""
    case = load_case(f"{name}_paper")
    return _run(dataclasses.replace(case, grid=dataclasses.replace(case.grid, switching=switching)))


def grid_only():
    """One 568x563 grid layer on [-20,5]^2, 14x14 inputs, eps 0.18 (paper Table 1, DB)."""
    return _run(load_case("package_delivery_grid_only"))


def heterogeneous(samples: int):
    """Grid 318x180 on [-9,5]x[-5,3] plus a waypoint layer of ``samples`` waypoints (sec. 7.3)."""
    case = load_case("package_delivery_heterogeneous_paper")
    return _run(dataclasses.replace(case, waypoints=dataclasses.replace(case.waypoints, samples=samples)))


#: name -> (callable, description)
CASES = {
    "car_park_optimal": (lambda: homogeneous("car_park", "optimal"),
                         "car park 7.1, 283x283, 3x3 inputs, eps [0.5,0.2], optimal switching"),
    "car_park_surrogate": (lambda: homogeneous("car_park", "surrogate"),
                           "car park 7.1, 283x283, 3x3 inputs, eps [0.5,0.2], surrogate 55x55"),
    "package_delivery_optimal": (lambda: homogeneous("package_delivery", "optimal"),
                                 "package delivery A 7.2, 283x283, 3x3 inputs, eps [0.5,0.3], optimal"),
    "package_delivery_surrogate": (lambda: homogeneous("package_delivery", "surrogate"),
                                   "package delivery A 7.2, 283x283, 3x3 inputs, eps [0.5,0.3], surrogate 55x55"),
    "heterogeneous_48": (lambda: heterogeneous(48),
                         "heterogeneous 7.3, grid 318x180 + 48 waypoint samples, 14x14 inputs, eps 0.18"),
    "heterogeneous_180": (lambda: heterogeneous(180),
                          "heterogeneous 7.3, grid 318x180 + 180 waypoint samples"),
    "grid_only": (grid_only, "grid only, 568x563 on [-20,5]^2, 14x14 inputs, eps 0.18"),
}

#: The paper's numbers (MATLAB, 16-thread i7-13700K): seconds, MB; and our targets.
PAPER = {
    "car_park_optimal": dict(time_s=34.4, memory_mb=243, target_s=10.0, target_mb=None),
    "car_park_surrogate": dict(time_s=34.4, memory_mb=243, target_s=10.0, target_mb=None),
    "package_delivery_optimal": dict(time_s=50.0, memory_mb=340, target_s=10.0, target_mb=None),
    "package_delivery_surrogate": dict(time_s=50.0, memory_mb=340, target_s=10.0, target_mb=None),
    "heterogeneous_48": dict(time_s=5.05, memory_mb=653, target_s=5.0, target_mb=653),
    "heterogeneous_180": dict(time_s=9.64, memory_mb=None, target_s=None, target_mb=None),
    "grid_only": dict(time_s=14.4, memory_mb=2706, target_s=14.4, target_mb=1000),
}


def run_benchmark(name: str):
    """Run one case; returns ``(phases, info)``."""
    return CASES[name][0]()

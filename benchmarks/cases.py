"""The paper's benchmark cases as timed pipelines (abstraction, quantification, synthesis).

Each case function returns ``(phases, info)``: ``phases`` maps a phase name to seconds,
``info`` holds a few result numbers (sweeps, bounds) that make the run checkable.  Phases:

``abstraction``
    :func:`stochsynth.layers.build_abstraction` (fine grid, and the surrogate grid).
``quantification``
    :func:`stochsynth.similarity.quantify` (Lemma A.1) and, for waypoints, ``waypoint_precision``.
``roadmap``
    :func:`stochsynth.layers.waypoints.build_roadmap` (Alg. 1).
``labelling``, ``surrogate``, ``sweeps``, ``policy``, ``policy_evaluation``
    As reported by the synthesis functions in ``result.timings``; ``policy`` is the last sweep
    (the one that also extracts the policy), estimated as one mean sweep; other keys of
    ``result.timings`` (except ``total``) are copied.
``synthesis``
    The whole synthesis call (contains the phases above).
"""

from __future__ import annotations

import time
from contextlib import contextmanager

import numpy as np

from stochsynth.cli.casefile import load_case
from stochsynth.layers import Grid, InputGrid, build_abstraction
from stochsynth.layers.waypoints import build_roadmap
from stochsynth.similarity import quantify, waypoint_precision
from stochsynth.spec import scltl_to_dfa
from stochsynth.synthesis import synthesize, synthesize_heterogeneous

__all__ = ["CASES", "PAPER", "run_case"]


@contextmanager
def _timed(phases: dict, name: str):
    t0 = time.perf_counter()
    try:
        yield
    finally:
        phases[name] = phases.get(name, 0.0) + time.perf_counter() - t0


def _grid_abstraction(case, cells=None):
    grid = Grid(case.grid.region, tuple(cells or case.grid.cells))
    inputs = InputGrid.from_box(case.system.inputs, case.grid.inputs)
    return build_abstraction(case.system, grid, inputs, kernel=case.grid.kernel,
                             sublattice=case.grid.sublattice)


def _delta(case, abstraction, phases):
    if case.grid.delta is not None:
        return np.asarray(case.grid.delta)
    with _timed(phases, "quantification"):
        deviation = case.grid.deviation if case.grid.deviation is not None else abstraction.deviation
        delta = quantify(case.system, deviation, case.grid.eps).delta
    return np.atleast_2d(np.asarray(delta, dtype=float))


def _synthesis_phases(phases: dict, result) -> None:
    t = result.timings
    for key, value in t.items():  # labelling, surrogate, policy_evaluation, ...
        if key not in ("sweeps", "total"):
            phases[key] = phases.get(key, 0.0) + value
    per_sweep = t["sweeps"] / max(1, result.iterations)
    # The final sweep also extracts the policy (argmax); book one mean sweep as "policy".
    phases["sweeps"] = phases.get("sweeps", 0.0) + t["sweeps"] - per_sweep
    phases["policy"] = phases.get("policy", 0.0) + per_sweep


def homogeneous(name: str, switching: str, cells=None):
    """Two homogeneous grid layers of a shipped case (sec. 7.1 / 7.2), ``switching`` given."""
    case = load_case(name)
    phases: dict = {}
    dfa = scltl_to_dfa(case.formula, atoms=case.regions.atoms)
    with _timed(phases, "abstraction"):
        abstraction = _grid_abstraction(case, cells)
        surrogate = _grid_abstraction(case, case.grid.surrogate_cells) if switching == "surrogate" else None
    delta = _delta(case, abstraction, phases)
    t0 = time.perf_counter()
    result = synthesize(abstraction, dfa, case.regions, eps=case.grid.eps, delta=delta,
                        switching=switching, surrogate=surrogate,
                        tolerance=case.synthesis.tolerance,
                        max_iterations=case.synthesis.max_iterations, progress=False)
    phases["synthesis"] = time.perf_counter() - t0
    _synthesis_phases(phases, result)
    stats = result.value_stats()
    info = dict(cells=abstraction.n_cells, inputs=abstraction.n_inputs, layers=int(result.n_layers),
                sweeps=int(result.iterations), converged=bool(result.converged),
                delta=np.asarray(delta).tolist(), bound_max=stats.max, bound_min_nonzero=stats.min_nonzero,
                bound_x0=float(result.probability(case.x0)))
    return phases, info


def grid_only():
    """One 568x563 grid layer on [-20,5]^2, 14x14 inputs, eps 0.18 (paper Table 1, DB)."""
    return homogeneous("package_delivery_grid_only", "optimal")


def heterogeneous(samples: int):
    """Grid 318x180 on [-9,5]x[-5,3] plus a waypoint layer of ``samples`` waypoints (sec. 7.3)."""
    case = load_case("package_delivery_heterogeneous")
    wp = case.waypoints
    phases: dict = {}
    dfa = scltl_to_dfa(case.formula, atoms=case.regions.atoms)
    with _timed(phases, "abstraction"):
        abstraction = _grid_abstraction(case)
    delta = _delta(case, abstraction, phases)
    with _timed(phases, "quantification"):
        eps_w = wp.eps_w if wp.eps_w is not None else waypoint_precision(case.system, wp.K, wp.delta)
    with _timed(phases, "roadmap"):
        roadmap = build_roadmap(case.system, case.regions, dfa, eps_w=eps_w, K=wp.K, samples=samples,
                                steps=wp.steps, delta_w=wp.delta, rng=np.random.default_rng(wp.seed),
                                max_rounds=wp.max_rounds, require_strongly_connected=wp.max_rounds > 1)
    t0 = time.perf_counter()
    result = synthesize_heterogeneous(abstraction, roadmap, dfa, case.regions, eps=case.grid.eps,
                                      delta=delta, operator=wp.operator,
                                      tolerance=case.synthesis.tolerance,
                                      max_iterations=case.synthesis.max_iterations, progress=False)
    phases["synthesis"] = time.perf_counter() - t0
    _synthesis_phases(phases, result)
    stats = result.grid.value_stats()
    info = dict(cells=abstraction.n_cells, inputs=abstraction.n_inputs, layers=1,
                waypoints=int(roadmap.n_waypoints), edges=int(len(roadmap.edges)),
                sweeps=int(result.iterations), converged=bool(result.converged),
                delta=np.asarray(delta).tolist(), eps_w=float(eps_w),
                bound_max=stats.max, bound_min_nonzero=stats.min_nonzero,
                bound_x0=float(result.probability(case.x0)))
    return phases, info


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


def run_case(name: str):
    """Run one case; returns ``(phases, info)``."""
    return CASES[name][0]()

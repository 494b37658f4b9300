"""Controller files: the problem's model, regions, DFA and grid layers, written and restored."""

from __future__ import annotations

import numpy as np

from ..abstraction import Grid, GridAbstraction, InputGrid, RobustAbstraction
from ..abstraction.kernels import kernel_deviation
from ..errors import ControllerFileError, InvalidValueError
from ..model import Box, BoxRegion, LinearStochasticSystem, NonlinearStochasticSystem, PolytopeRegion, RegionSet
from ..similarity import SimilarityResult, reach_relation
from ..spec import DFA
from ..synthesis import GridLayers
from ._file_members import _Reader, _Writer

__all__: list[str] = []  # the parts of the controller-file modules


# -- writing ----------------------------------------------------------------------------------------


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


# -- restoring --------------------------------------------------------------------------------------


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

"""Controller files: the waypoint roadmap, written and restored."""

from __future__ import annotations

from dataclasses import fields

from ..roadmap import RoadmapStats, WaypointEdges, WaypointRoadmap, roadmap_graph
from ._file_format import _json_document
from ._file_members import _Reader, _Writer

__all__: list[str] = []  # the parts of the controller-file modules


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

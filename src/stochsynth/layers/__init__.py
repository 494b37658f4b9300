"""stochsynth.layers: grids, the noise model, transition kernels, waypoint roadmaps, export.

Grid abstractions ``xhat+ = Pi(A xhat + B uhat + c + Bw what)`` (eq:model_MLAbsLTI) with the
``exact`` and ``tensor`` kernels behind one protocol (:class:`TransitionKernel`), waypoint
roadmaps (Alg. 1 or goal-directed), and the product MDP written for PRISM or Storm.
Theory: ``docs/theory/kernels.md``, ``correlated_noise.md``, ``waypoints.md``.
"""

from ._abstraction import GridAbstraction, build_abstraction
from ._grid import Grid, InputGrid
from ._prism import ImdpExport, PrismExport, TransitionIntervals, export_imdp, export_prism, transition_intervals
from ._roadmap import RoadmapStats, WaypointEdges, WaypointRoadmap
from ._roadmap_check import check_roadmap
from ._robust import RobustAbstraction, build_robust_abstraction
from ._waypoints import build_roadmap, roadmap_graph
from .kernels import TransitionKernel

__all__ = [
    "Grid",
    "GridAbstraction",
    "ImdpExport",
    "InputGrid",
    "PrismExport",
    "RoadmapStats",
    "RobustAbstraction",
    "TransitionIntervals",
    "TransitionKernel",
    "WaypointEdges",
    "WaypointRoadmap",
    "build_abstraction",
    "build_roadmap",
    "build_robust_abstraction",
    "check_roadmap",
    "export_imdp",
    "export_prism",
    "roadmap_graph",
    "transition_intervals",
]

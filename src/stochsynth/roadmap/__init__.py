"""stochsynth.roadmap: waypoint roadmaps (Alg. 1 or goal-directed) with ellipsoidal tubes.

The waypoint model eq:MPRM: waypoints, the edges of ``n_s``-step nominal paths between them with
the letters they may read, the tubes that track them (their options: :class:`WaypointTube`), and
the checks of a given roadmap.  Theory: ``docs/theory/waypoints.md``.
"""

from ._roadmap import RoadmapStats, WaypointEdges, WaypointRoadmap
from ._roadmap_check import check_roadmap
from ._samplers import GoalSampler, RoadmapSampler, UniformSampler
from ._waypoint_tube import WaypointTube
from ._waypoints import build_roadmap, roadmap_graph

__all__ = [
    "GoalSampler",
    "RoadmapSampler",
    "RoadmapStats",
    "UniformSampler",
    "WaypointEdges",
    "WaypointRoadmap",
    "WaypointTube",
    "build_roadmap",
    "check_roadmap",
    "roadmap_graph",
]

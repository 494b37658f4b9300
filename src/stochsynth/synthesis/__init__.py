"""stochsynth.synthesis: robust dynamic programming over grid, waypoint and mixed layers.

* :func:`synthesize` -- single and homogeneous grid layers (eq:Bell-orig, eq:Tmu-epsdel),
  optimal or surrogate switching (Alg. 2), partial value iteration, finite horizons.
* :func:`waypoint_value_iteration` -- the waypoint layer (eq:Bel_PRM and a tighter form).
* :func:`synthesize_heterogeneous` -- grid layers and waypoints together (eq:overallBell).
"""

from .heterogeneous import HeterogeneousResult, SwitchSets, synthesize_heterogeneous
from .result import SynthesisResult, ValueStats
from .value_iteration import GridLayerProgram, SuccessorTables, synthesize
from .waypoint_vi import WaypointValues, roadmap_probability, waypoint_value_iteration

__all__ = [
    "GridLayerProgram",
    "HeterogeneousResult",
    "SuccessorTables",
    "SwitchSets",
    "SynthesisResult",
    "ValueStats",
    "WaypointValues",
    "roadmap_probability",
    "synthesize",
    "synthesize_heterogeneous",
    "waypoint_value_iteration",
]

"""stochsynth.synthesis: one robust dynamic programme over grid layers, waypoints or both.

* :class:`SynthesisProblem` -- system, DFA, regions, :class:`GridLayers` and/or a roadmap,
  horizon in steps; validated at construction, with its :class:`Certification`.
* :func:`synthesize` -- the fixed-point loop (eq:Tmu-epsdel, eq:Bel_PRM, eq:overallBell) and
  the stored policy's evaluation; returns a :class:`SynthesisResult`.
* :func:`point_start` -- an exact first step from a known ``x0`` on a sub-problem's result
  (:func:`point_start_problem`); returns a :class:`PointStart`.
* :func:`optimum_bounds` -- how far a result's certified values are from the abstraction's
  optimum: a lower and a verified upper bound on it; returns :class:`OptimumBounds`.
"""

from ._certification import Certification
from ._evaluate import evaluate_policy
from ._grid_backup import certified_margin
from ._layers import GridLayers
from ._operator import Values
from ._optimum import OptimumBounds, optimum_bounds
from ._point_start import PointStart, first_label_state, point_start, point_start_problem
from ._policy import Decisions, StationaryPolicy, TimeVaryingPolicy
from ._problem import SynthesisProblem
from ._result import SolverStats, Start, SynthesisResult, ValueStats
from ._synthesize import default_discount, synthesize
from ._termination import FixedHorizon, Tolerance

__all__ = [
    "Certification",
    "Decisions",
    "FixedHorizon",
    "GridLayers",
    "OptimumBounds",
    "PointStart",
    "SolverStats",
    "Start",
    "StationaryPolicy",
    "SynthesisProblem",
    "SynthesisResult",
    "TimeVaryingPolicy",
    "Tolerance",
    "ValueStats",
    "Values",
    "certified_margin",
    "default_discount",
    "evaluate_policy",
    "first_label_state",
    "optimum_bounds",
    "point_start",
    "point_start_problem",
    "synthesize",
]

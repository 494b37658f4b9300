"""stochsynth: certified temporal-logic control of linear stochastic systems.

The pipeline, one sub-package per stage::

    model -> spec -> similarity -> abstraction -> roadmap -> export -> synthesis -> controller -> simulation -> report

A minimal session (the car park of the paper's section 7.1)::

    import numpy as np
    import stochsynth as ss

    system = ss.LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), np.sqrt(0.5) * np.eye(2),
                                       states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
    regions = ss.RegionSet({"p1": {"lower": [3, -1], "upper": [5, 0]},
                            "p2": {"lower": [3, 0], "upper": [5, 1]}})
    dfa = ss.scltl_to_dfa("!p2 U p1", atoms=regions.atoms)
    abstraction = ss.build_abstraction(system, ss.Grid(system.states, (283, 283)),
                                       ss.InputGrid.from_box(system.inputs, (3, 3)))
    similarity = ss.quantify(system, abstraction.deviation, [0.5, 0.2])
    problem = ss.SynthesisProblem(system, dfa, regions, grid=ss.GridLayers(abstraction, similarity))
    result = ss.synthesize(problem)
    result.probability([-4.0, 4.0])
"""

from ._provenance import package_version
from .abstraction import (
    Grid,
    GridAbstraction,
    InputGrid,
    RobustAbstraction,
    TensorSettings,
    build_abstraction,
    build_robust_abstraction,
)
from .abstraction.kernels import kernel_deviation
from .controller import RefinedController, load_controller, verify_controller
from .errors import (
    CaseFileError,
    ControllerFileError,
    InfeasiblePrecisionError,
    InputMarginError,
    InvalidValueError,
    MemoryBudgetError,
    NotCoSafeError,
    ScLTLSyntaxError,
    ShapeError,
    SolverError,
    SpecificationError,
    StochsynthError,
)
from .export import ExportLimits, export_prism
from .model import (
    Box,
    BoxRegion,
    LinearStochasticSystem,
    NonlinearStochasticSystem,
    PolytopeRegion,
    RegionSet,
    discretise,
    from_state_space,
)
from .roadmap import WaypointRoadmap, WaypointTube, build_roadmap
from .similarity import (
    LmiSettings,
    ReachRelation,
    SimilarityResult,
    precision_for_delta,
    quantify,
    reach_gain,
    reach_relation,
    waypoint_precision,
)
from .simulation import SimulationResult, simulate
from .spec import DFA, parse_scltl, scltl_to_dfa
from .synthesis import (
    Certification,
    GridLayers,
    SynthesisProblem,
    SynthesisResult,
    Tolerance,
    synthesize,
)
from .workflow import Case, RunReport, load_case, run_case

#: The installed distribution's version (its one source is ``pyproject.toml``).
__version__ = package_version()

__all__ = [
    "Box",
    "BoxRegion",
    "Case",
    "Certification",
    "CaseFileError",
    "ControllerFileError",
    "DFA",
    "ExportLimits",
    "Grid",
    "GridLayers",
    "GridAbstraction",
    "InfeasiblePrecisionError",
    "InputMarginError",
    "InputGrid",
    "InvalidValueError",
    "LinearStochasticSystem",
    "LmiSettings",
    "MemoryBudgetError",
    "NonlinearStochasticSystem",
    "NotCoSafeError",
    "PolytopeRegion",
    "ReachRelation",
    "RefinedController",
    "RegionSet",
    "RobustAbstraction",
    "RunReport",
    "ScLTLSyntaxError",
    "ShapeError",
    "SimilarityResult",
    "SimulationResult",
    "SolverError",
    "SpecificationError",
    "StochsynthError",
    "SynthesisProblem",
    "SynthesisResult",
    "TensorSettings",
    "Tolerance",
    "WaypointRoadmap",
    "WaypointTube",
    "build_abstraction",
    "build_roadmap",
    "build_robust_abstraction",
    "discretise",
    "from_state_space",
    "kernel_deviation",
    "load_controller",
    "export_prism",
    "load_case",
    "parse_scltl",
    "precision_for_delta",
    "quantify",
    "reach_gain",
    "reach_relation",
    "run_case",
    "scltl_to_dfa",
    "simulate",
    "synthesize",
    "verify_controller",
    "waypoint_precision",
]

"""stochsynth: certified temporal-logic control of linear stochastic systems.

Pipeline: model -> spec -> layers -> similarity -> synthesis -> controller -> simulation -> report.
"""

from .errors import (
    CaseFileError,
    InfeasiblePrecisionError,
    InvalidValueError,
    MemoryBudgetError,
    NotCoSafeError,
    ScLTLSyntaxError,
    ShapeError,
    SolverError,
    SpecificationError,
    StochsynthError,
)
from .model import Box, BoxRegion, LinearStochasticSystem, PolytopeRegion, RegionSet

__version__ = "0.1.0"

__all__ = [
    "Box",
    "BoxRegion",
    "CaseFileError",
    "InfeasiblePrecisionError",
    "InvalidValueError",
    "LinearStochasticSystem",
    "MemoryBudgetError",
    "NotCoSafeError",
    "PolytopeRegion",
    "RegionSet",
    "ScLTLSyntaxError",
    "ShapeError",
    "SolverError",
    "SpecificationError",
    "StochsynthError",
]

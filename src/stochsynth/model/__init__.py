"""Models: linear stochastic systems, boxes and output regions."""

from .regions import BoxRegion, PolytopeRegion, RegionSet, region_from_spec
from .system import Box, LinearStochasticSystem

__all__ = ["Box", "LinearStochasticSystem", "BoxRegion", "PolytopeRegion", "RegionSet", "region_from_spec"]

"""stochsynth.model: linear stochastic systems, boxes, output regions and ellipsoids."""

from ._geometry import Ellipsoid
from ._regions import BoxMargin, BoxRegion, PolytopeRegion, RegionSet
from ._system import Box, LinearStochasticSystem

__all__ = ["Box", "BoxMargin", "BoxRegion", "Ellipsoid", "LinearStochasticSystem", "PolytopeRegion", "RegionSet"]

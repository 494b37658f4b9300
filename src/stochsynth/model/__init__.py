"""stochsynth.model: linear and nonlinear stochastic systems, boxes, output regions and ellipsoids; models
from python-control / scipy and the exact discretisation of a continuous model with noise."""

from ._discretise import discretise, from_state_space
from ._geometry import Ellipsoid
from ._nonlinear import NonlinearStochasticSystem
from ._regions import BoxMargin, BoxRegion, PolytopeRegion, RegionSet
from ._system import Box, LinearStochasticSystem

__all__ = ["Box", "BoxMargin", "BoxRegion", "Ellipsoid", "LinearStochasticSystem", "NonlinearStochasticSystem",
           "PolytopeRegion", "RegionSet",
           "discretise", "from_state_space"]

"""stochsynth.model: linear and nonlinear stochastic systems, boxes, output regions and ellipsoids (the shared
geometric tests in :mod:`stochsynth.model.geometry`); models
from python-control / scipy and the exact discretisation of a continuous model with noise."""

from ._discretise import discretise, from_state_space
from ._nonlinear import NonlinearStochasticSystem
from ._region_set import MAX_ATOMS, RegionSet
from ._regions import BoxMargin, BoxRegion, PolytopeRegion
from ._system import Box, LinearStochasticSystem, check_linear_system
from .geometry import Ellipsoid

__all__ = ["MAX_ATOMS", "Box", "BoxMargin", "BoxRegion", "Ellipsoid", "LinearStochasticSystem", "NonlinearStochasticSystem",
           "PolytopeRegion", "RegionSet",
           "check_linear_system",
           "discretise", "from_state_space"]

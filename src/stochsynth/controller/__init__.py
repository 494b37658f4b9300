"""stochsynth.controller: the refined controller on the real model and its coupling kernel."""

from ._controller import RefinedController
from ._coupling import coupling_probability, noise_recovery_matrix, recover_noise, sample_coupled_noise
from ._grid_mode import GridMode
from ._point_start import PointStartController, PointStartState
from ._state import ControlMode, LoopState
from ._switching import HeterogeneousSwitching
from ._waypoint_mode import WaypointMode

__all__ = [
    "ControlMode",
    "GridMode",
    "HeterogeneousSwitching",
    "LoopState",
    "PointStartController",
    "PointStartState",
    "RefinedController",
    "WaypointMode",
    "coupling_probability",
    "noise_recovery_matrix",
    "recover_noise",
    "sample_coupled_noise",
]

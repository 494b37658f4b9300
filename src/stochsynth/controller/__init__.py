"""stochsynth.controller: the refined controller on the real model, its coupling kernel, and
controller files (save, load, run one measured state at a time)."""

from ._controller import RefinedController
from ._coupling import coupling_probability, noise_recovery_matrix, recover_noise, sample_coupled_noise
from ._file import ControllerFile, load_controller, read_controller_file, restore_result
from ._file_write import save_controller
from ._grid_mode import GridMode
from ._online import OnlineStepping
from ._point_start import PointStartController, PointStartState
from ._state import ControlMode, LoopState
from ._switching import HeterogeneousSwitching
from ._table import write_policy_table
from ._verify import VerifyReport, verify_controller
from ._waypoint_mode import WaypointMode

__all__ = [
    "ControlMode",
    "ControllerFile",
    "GridMode",
    "HeterogeneousSwitching",
    "LoopState",
    "OnlineStepping",
    "PointStartController",
    "PointStartState",
    "RefinedController",
    "VerifyReport",
    "WaypointMode",
    "coupling_probability",
    "load_controller",
    "noise_recovery_matrix",
    "read_controller_file",
    "recover_noise",
    "restore_result",
    "sample_coupled_noise",
    "save_controller",
    "verify_controller",
    "write_policy_table",
]

"""stochsynth.controller: the refined controller on the real model and its coupling kernel."""

from .coupling import (
    NoiseRecoveryError,
    coupling_probability,
    noise_recovery_matrix,
    recover_noise,
    sample_coupled_noise,
)
from .heterogeneous import HeterogeneousSwitching
from .refined import ControlMode, GridMode, LoopState, RefinedController, WaypointMode

__all__ = [
    "RefinedController",
    "HeterogeneousSwitching",
    "GridMode",
    "ControlMode",
    "LoopState",
    "WaypointMode",
    "NoiseRecoveryError",
    "coupling_probability",
    "noise_recovery_matrix",
    "recover_noise",
    "sample_coupled_noise",
]

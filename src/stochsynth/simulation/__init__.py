"""stochsynth.simulation: vectorised Monte-Carlo of the closed loop."""

from .montecarlo import SimulationResult, clopper_pearson_interval, simulate, wilson_interval

__all__ = ["simulate", "SimulationResult", "wilson_interval", "clopper_pearson_interval"]

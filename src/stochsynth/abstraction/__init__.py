"""stochsynth.abstraction: grids, the noise model, transition kernels, the grid abstractions.

Grid abstractions ``xhat+ = Pi(A xhat + B uhat + c + Bw what)`` (eq:model_MLAbsLTI) with the
``exact`` and ``tensor`` kernels behind one protocol (:class:`TransitionKernel`), and the robust
abstraction of a nonlinear system (the state's own cell, the worst mean of its enclosure).
Theory: ``docs/theory/kernels.md``, ``correlated_noise.md``, ``nonlinear.md``.
"""

from ._abstraction import GridAbstraction, build_abstraction
from ._grid import Grid, InputGrid
from ._noise import NoiseModel
from ._normal import normal_interval_mass, standard_normal_mass_upper
from ._robust import RobustAbstraction, build_robust_abstraction
from ._settings import TensorSettings
from .kernels import TransitionKernel

__all__ = [
    "Grid",
    "GridAbstraction",
    "InputGrid",
    "NoiseModel",
    "RobustAbstraction",
    "TensorSettings",
    "TransitionKernel",
    "build_abstraction",
    "build_robust_abstraction",
    "normal_interval_mass",
    "standard_normal_mass_upper",
]

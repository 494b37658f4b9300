"""stochsynth.layers: grids, transition kernels and PRISM/Storm export (notes section 2)."""

from .abstraction import AbstractionSizeError, GridAbstraction, build_abstraction
from .grid import Grid, InputGrid
from .prism import PrismExport, export_prism

__all__ = [
    "Grid",
    "InputGrid",
    "GridAbstraction",
    "build_abstraction",
    "AbstractionSizeError",
    "export_prism",
    "PrismExport",
]

"""stochsynth.export: the product MDP for PRISM or Storm, and the interval MDP of an exact kernel.

Sizes are predicted before writing, numbers are rounded in the direction that keeps a bound
sound, and files are written atomically.  Theory: ``docs/theory/export.md``.
"""

from ._prism import (
    ExportLimits,
    ImdpExport,
    PrismExport,
    TransitionIntervals,
    check_limits,
    export_imdp,
    export_prism,
    parse_size,
    transition_intervals,
)

__all__ = [
    "ExportLimits",
    "ImdpExport",
    "PrismExport",
    "TransitionIntervals",
    "check_limits",
    "export_imdp",
    "export_prism",
    "parse_size",
    "transition_intervals",
]

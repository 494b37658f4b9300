"""stochsynth.cli: case files (TOML), the run pipeline and the ``stochsynth`` command.

The command itself is :func:`stochsynth.cli.main.main` (not re-exported here, so that the
name ``stochsynth.cli.main`` keeps meaning the module).
"""

from .casefile import (
    DEFAULT_CASE,
    Case,
    GridConfig,
    ShippedCase,
    SimulateConfig,
    SynthesisConfig,
    WaypointConfig,
    load_case,
    parse_case,
    shipped_cases,
)
from .pipeline import RunReport, format_summary, report_to_json, run_case

__all__ = [
    "DEFAULT_CASE",
    "Case",
    "GridConfig",
    "RunReport",
    "ShippedCase",
    "SimulateConfig",
    "SynthesisConfig",
    "WaypointConfig",
    "format_summary",
    "load_case",
    "parse_case",
    "report_to_json",
    "run_case",
    "shipped_cases",
]

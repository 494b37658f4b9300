"""stochsynth.workflow: case files, running a case, and what a run reports.

Used by the ``stochsynth`` command (:mod:`stochsynth.cli`) and the benchmarks; the core
packages never import it.
"""

from ._case import DEFAULT_CASE, load_case, parse_case, shipped_case_path, shipped_cases
from ._config import Case, GridConfig, ShippedCase, SimulateConfig, SynthesisConfig, WaypointConfig
from ._report import (
    BoundReport,
    CaseReport,
    CostReport,
    GridReport,
    OptimumReport,
    RunReport,
    SimulationSummary,
    SolverReport,
    SubProblemReport,
    Timings,
    WaypointReport,
)
from ._report_files import SCHEMA_VERSION, report_to_json, save_values, write_json
from ._run import export_case, run_case, simulate_controller
from ._summary import format_summary

__all__ = [
    "DEFAULT_CASE",
    "SCHEMA_VERSION",
    "BoundReport",
    "Case",
    "CaseReport",
    "CostReport",
    "GridConfig",
    "GridReport",
    "RunReport",
    "ShippedCase",
    "SimulateConfig",
    "SimulationSummary",
    "SolverReport",
    "OptimumReport",
    "SubProblemReport",
    "SynthesisConfig",
    "Timings",
    "WaypointConfig",
    "WaypointReport",
    "export_case",
    "format_summary",
    "load_case",
    "parse_case",
    "report_to_json",
    "run_case",
    "save_values",
    "shipped_case_path",
    "shipped_cases",
    "simulate_controller",
    "write_json",
]

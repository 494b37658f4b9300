"""What a run reports: the :class:`RunReport`, its JSON document, ``.npz`` values and summary text."""

from __future__ import annotations

import json
import resource
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InvalidValueError
from ..simulation import clopper_pearson_interval
from ..synthesis import Certification, ValueStats

if TYPE_CHECKING:
    from ..simulation import SimulationResult
    from ..synthesis import PointStart, SynthesisResult

__all__ = [
    "RunReport",
    "SimulationSummary",
    "Timings",
    "format_summary",
    "peak_memory_mb",
    "report_to_json",
    "save_values",
    "write_json",
]

NOT_APPLICABLE = "n/a"
PHASES = ("dfa", "abstraction", "quantification", "waypoints", "synthesis", "simulation", "plots", "total")


@dataclass(frozen=True)
class Timings:
    """Wall-clock seconds per phase; ``None`` for a phase that did not run.

    Attributes
    ----------
    dfa, abstraction, quantification, waypoints, synthesis, simulation, plots : float or None
        The stages of :func:`run_case`, in order.
    total : float or None
        The whole run.
    """

    dfa: float | None = None
    abstraction: float | None = None
    quantification: float | None = None
    waypoints: float | None = None
    synthesis: float | None = None
    simulation: float | None = None
    plots: float | None = None
    total: float | None = None


@dataclass(frozen=True)
class SimulationSummary:
    """Closed-loop Monte-Carlo: satisfaction rate within the horizon and its interval.

    Attributes
    ----------
    runs, successes : int
    rate : float
    ci_low, ci_high : float
        Clopper-Pearson interval at ``confidence``.
    confidence : float
    horizon : int
        Steps simulated per run.
    in_relation : tuple of (int, float, float) or None
        Successes with no relation loss before the decision, with their interval: the event the
        bound is about (a relation loss, e.g. the abstract state leaving the grid, is failure
        there); ``None`` when not computed.
    """

    runs: int
    successes: int
    rate: float
    ci_low: float
    ci_high: float
    confidence: float
    horizon: int
    in_relation: tuple[int, float, float] | None = None

    @classmethod
    def from_counts(cls, successes: int, runs: int, *, horizon: int, confidence: float = 0.99,
                    in_relation: int | None = None) -> SimulationSummary:
        """Rate with the exact (Clopper-Pearson) interval at level ``confidence``.

        Parameters
        ----------
        successes, runs : int
        horizon : int
        confidence : float
        in_relation : int, optional
            Successes with no relation loss before the decision.
        """
        low, high = clopper_pearson_interval(successes, runs, level=confidence)
        kept = None
        if in_relation is not None:
            k_low, k_high = clopper_pearson_interval(in_relation, runs, level=confidence)
            kept = (int(in_relation), float(k_low), float(k_high))
        return cls(int(runs), int(successes), successes / runs, low, high, float(confidence), int(horizon), kept)


@dataclass(frozen=True)
class SubProblemReport:
    """A point start's sub-problem: its per-cell values are its own, not bounds of the case's specification.

    Attributes
    ----------
    dfa_initial_state : str
        The DFA state after x0's label, where the sub-problem's automaton starts.
    horizon : int or None
        Its steps (one less than the case's; ``None``: unbounded).
    value_stats : ValueStats or None
        Its bound over cells (from x1, each cell's DFA state after its own label).
    """

    dfa_initial_state: str
    horizon: int | None
    value_stats: ValueStats | None

    NOTE = ("the sub-problem's values bound the specification from x1 (DFA re-rooted, one step less), "
            "not from a cell at t = 0")

    def as_dict(self) -> dict:
        """``{"dfa_initial_state", "horizon", "value_stats", "note"}``."""
        return {"dfa_initial_state": self.dfa_initial_state, "horizon": self.horizon,
                "value_stats": None if self.value_stats is None else self.value_stats.as_dict(), "note": self.NOTE}


@dataclass(frozen=True, eq=False)
class RunReport:
    """What one run of a case computed.

    Attributes
    ----------
    case, case_path, formula : str
    kind : str
        ``"grid"``, ``"waypoints"`` or ``"heterogeneous"``.
    layers : tuple of str
        One description per layer (grid layers first, then the waypoint layer).
    certified : bool
        Every number entering the bound was computed or verified by the tool.
    not_certified_because : tuple of str
    horizon : int or None
        Steps of the bound (``None``: unbounded).
    dfa_states : int
    start : str or None
        With ``[grid] start = "point"``: how the bound at x0 was made (the first input and the
        mass kept in the grid); ``None``: from x0's grid cell.
    dfa_states_per_step : tuple of int or None
        With a horizon and grid layers only: the most live DFA states a sweep computed, and the
        live states in all (``SynthesisProblem.states_by_step``); ``None`` when every state is.
    relation : {"auto", "lmi", "reach"} or None
        The grid layers' relation as the case asks for it (``None`` without grid layers).
    relation_used : {"lmi", "reach", "robust"} or None
        The relation that gave the bound (``"robust"``: a nonlinear system's robust abstraction).
    label_margins : tuple of tuple of float or None
        With the reach relation: the output half-widths of the labels at steps ``0..N`` (``0``
        only, for an unbounded relation).
    invariant_label_margins : tuple of float or None
        With an unbounded reach relation: the label margins of every step (an invariant error set);
        with a robust abstraction: the cell's half width in the outputs.
    gain_choice : str or None
        How the tool chose the reach relation's gain (``None``: the case gave it).
    input_share_left : tuple of float or None
        With an interface gain: per input axis, the share of U's width kept by the abstract inputs.
    eps : tuple of float or None
        Precisions of the grid layers (with the reach relation: its largest label margin).
    delta : tuple of tuple of float or None
        The ``(NR, NR)`` delta used.
    delta_source : {"computed", "case file"} or None
    delta_computed : tuple of tuple of float or None
        Lemma A.1's delta for the kernel's own deviation (when it could be computed).
    deviation : tuple of float or None
        The deviation the relation was quantified for.
    deviation_source : {"computed", "case file"} or None
    K : tuple of tuple of float or None
        Grid interface gain.
    eps_w : float or None
        Waypoint precision used.
    eps_w_source : {"computed", "case file"} or None
    eps_w_computed : float or None
        The radius the tool computes for the roadmap's tube.
    eps_w_tube : {"appendix_b", "covariance"} or None
        The roadmap's tube construction (App. B or the covariance tube).
    waypoints, edges : int or None
    coverage : float or None
        Share of X inside a goal-connected waypoint ellipsoid (when the roadmap reports it).
    iterations : int
    evaluation_sweeps : int
        Sweeps of the stored stationary policy's evaluation (0 with a horizon; one more for a
        point start, whose sub-problem runs from x1); with ``evaluation_method = "sweeps"`` an
        unbounded bound holds within this many steps.
    evaluation_method : {"accelerated", "sweeps"} or None
        How the stored stationary policy was evaluated (``None``: it was not).
    converged : bool
    x0 : tuple of float or None
    probability_x0 : float or None
        The lower bound at ``x0`` (certified when ``certified``).
    value_stats : ValueStats or None
        The bound over cells of the case's specification (``None`` for a point start, whose
        cells carry the sub-problem's values: :attr:`sub_problem`).
    sub_problem : SubProblemReport or None
        With a point start: the sub-problem from x1, its per-cell values labelled as its own.
    timings_s : Timings
    peak_memory_mb : float
    simulation : SimulationSummary or None
    plots : tuple of str
        Files written.
    result : SynthesisResult or PointStart or None
        The result of the run (set by :func:`run_case`; not part of the JSON document):
        ``result.probability(x0)`` is :attr:`probability_x0` and ``result.controller()`` attains it.
    simulation_result : SimulationResult or None
        The Monte-Carlo result, when the case simulates.
    """

    case: str
    case_path: str | None
    formula: str
    kind: str
    layers: tuple[str, ...]
    certified: bool
    not_certified_because: tuple[str, ...]
    horizon: int | None
    dfa_states: int
    dfa_states_per_step: tuple[int, int] | None
    start: str | None
    relation: str | None
    relation_used: str | None
    label_margins: tuple[tuple[float, ...], ...] | None
    invariant_label_margins: tuple[float, ...] | None
    gain_choice: str | None
    input_share_left: tuple[float, ...] | None
    eps: tuple[float, ...] | None
    delta: tuple[tuple[float, ...], ...] | None
    delta_source: str | None
    delta_computed: tuple[tuple[float, ...], ...] | None
    deviation: tuple[float, ...] | None
    deviation_source: str | None
    K: tuple[tuple[float, ...], ...] | None
    eps_w: float | None
    eps_w_source: str | None
    eps_w_computed: float | None
    eps_w_tube: str | None
    waypoints: int | None
    edges: int | None
    coverage: float | None
    iterations: int
    evaluation_sweeps: int
    evaluation_method: str | None
    converged: bool
    x0: tuple[float, ...] | None
    probability_x0: float | None
    value_stats: ValueStats | None
    sub_problem: SubProblemReport | None
    timings_s: Timings
    peak_memory_mb: float
    simulation: SimulationSummary | None
    plots: tuple[str, ...] = ()
    result: SynthesisResult | PointStart | None = field(default=None, repr=False)
    simulation_result: SimulationResult | None = field(default=None, repr=False)


def peak_memory_mb() -> float:
    """Peak resident set size of this process in MB (``resource.getrusage``)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return float(peak) / (2**20 if sys.platform == "darwin" else 1024)


def _fmt(value, *, absent: str = NOT_APPLICABLE) -> str:
    if value is None:
        return absent
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    return f"{value}"


def _fmt_matrix(m) -> str:
    return "[" + "; ".join(" ".join(f"{x:.4g}" for x in row) for row in m) + "]"


def _fmt_delta(r: RunReport) -> str:
    if r.delta is None:
        return NOT_APPLICABLE
    text = f"{_fmt_matrix(r.delta)} ({r.delta_source})"
    if r.delta_source != "computed" and r.delta_computed is not None:
        text += f"; Lemma A.1 gives {_fmt_matrix(r.delta_computed)}"
    return text


def _fmt_eps_w(r: RunReport) -> str:
    if r.eps_w is None:
        return NOT_APPLICABLE
    text = f"{r.eps_w:.6g} ({r.eps_w_source})"
    if r.eps_w_source != "computed" and r.eps_w_computed is not None:
        tube = "App. B" if r.eps_w_tube == "appendix_b" else "the covariance tube"
        text += f"; {tube} gives {r.eps_w_computed:.6g}"
    return text


def _fmt_simulation(r: RunReport) -> str:
    s = r.simulation
    if s is None:
        return "not requested"
    text = (f"{s.rate:.4f} over {s.runs} runs within {s.horizon} steps, {100 * s.confidence:g}% "
            f"Clopper-Pearson [{s.ci_low:.4f}, {s.ci_high:.4f}]")
    if s.in_relation is not None and s.in_relation[0] != s.successes:
        k, lo, hi = s.in_relation
        text += (f"; with no relation loss before the decision (the event of the bound, which counts a loss, "
                 f"e.g. leaving the grid, as failure) {k / s.runs:.4f} [{lo:.4f}, {hi:.4f}]")
    return text


def _fmt_stats(s: ValueStats) -> str:
    return f"max {s.max:.4g}, mean {s.mean:.4g}, min nonzero {_fmt(s.min_nonzero, absent='none')}"


def _summary_rows(r: RunReport) -> list[tuple[str, str]]:
    """The ``(label, value)`` rows of :func:`format_summary`, block by block."""
    return [*_case_rows(r), *_relation_rows(r), *_gain_rows(r), *_waypoint_rows(r), *_bound_rows(r),
            *_cell_rows(r), *_cost_rows(r), *_output_rows(r)]


def _case_rows(r: RunReport) -> list[tuple[str, str]]:
    """The case, its formula and horizon, the layers, the guarantee, the start and the DFA's size."""
    guarantee = str(Certification(r.not_certified_because))
    return [
        ("case", f"{r.case} ({r.case_path or 'in memory'})"),
        ("formula", r.formula),
        ("horizon", "unbounded" if r.horizon is None else f"{r.horizon} steps"),
        ("layers", " | ".join(r.layers)),
        ("guarantee", guarantee),
        *([("start", r.start)] if r.start is not None else []),
        ("DFA states", _fmt(r.dfa_states) + ("" if r.dfa_states_per_step is None else
                                             f" (a sweep computes at most {r.dfa_states_per_step[0]} of the "
                                             f"{r.dfa_states_per_step[1]} live ones: those that can occur at its step)")),
    ]


def _relation_rows(r: RunReport) -> list[tuple[str, str]]:
    """The grid layers' relation: which one, its label margins (or precisions), delta and deviation."""
    rows = []
    if r.relation is not None:
        used = {"reach": "delta = 0 (reach relation)", "lmi": "(eps, delta) of Lemma A.1",
                "robust": "robust abstraction of a nonlinear f (the state is in its cell; every step takes the "
                          "worst mean of the cell's enclosure of f; delta = 0)"}.get(r.relation_used or "", "")
        rows.append(("relation", f"{r.relation}: {used}" if r.relation == "auto" else used))
    rows += [_margin_row(r), ("delta", _fmt_delta(r))]
    if r.deviation is not None:
        rows.append(("deviation", f"{[round(float(v), 8) for v in r.deviation]} ({r.deviation_source})"))
    return rows


def _margin_row(r: RunReport) -> tuple[str, str]:
    """The label margins (invariant, of a robust abstraction or per step), else the precisions eps."""
    if r.relation_used == "robust" and r.invariant_label_margins is not None:
        return ("label margins", f"{[round(v, 6) for v in r.invariant_label_margins]} at every step "
                                 "(the cell's half width in the outputs)")
    if r.invariant_label_margins is not None:
        return ("label margins", f"{[round(v, 6) for v in r.invariant_label_margins]} at every step "
                                 "(invariant error set)")
    if r.label_margins is not None:
        steps = len(r.label_margins) - 1
        return ("label margins", f"step 0: {_fmt(list(r.label_margins[0]))}, step {steps}: "
                                 f"{_fmt(list(r.label_margins[-1]))} (reach relation)")
    return ("eps", _fmt(None if r.eps is None else list(r.eps)))


def _gain_rows(r: RunReport) -> list[tuple[str, str]]:
    """The grid interface gain, how it was chosen and the share of U it leaves to the abstract inputs."""
    rows = []
    if r.K is not None:
        rows.append(("interface K", _fmt_matrix(r.K)))
    if r.gain_choice is not None:
        rows.append(("gain chosen", r.gain_choice))
    if r.input_share_left is not None:
        rows.append(("input reserve", f"abstract inputs keep {_fmt([round(v, 4) for v in r.input_share_left])} "
                                      "of U's width per axis"))
    return rows


def _waypoint_rows(r: RunReport) -> list[tuple[str, str]]:
    """The waypoint layer: eps_w, the roadmap's size and its coverage (none without the layer)."""
    if r.eps_w is None:
        return []
    rows = [("eps_w", _fmt_eps_w(r)), ("waypoints", _fmt(r.waypoints)), ("edges", _fmt(r.edges))]
    if r.coverage is not None:
        rows.append(("coverage", f"{100 * r.coverage:.1f}% of X in a goal-connected ellipsoid"))
    return rows


def _bound_rows(r: RunReport) -> list[tuple[str, str]]:
    """The sweeps, convergence, the bound at x0 and, for an evaluated unbounded policy, when it holds."""
    x0 = "x0 not given" if r.x0 is None else f"at x0 = {list(r.x0)}"
    label = "lower bound" if r.certified else "bound (NOT certified)"
    rows = [
        ("sweeps", _fmt(r.iterations) + ("" if not r.evaluation_sweeps else
                                          f" (the stored policy evaluated in {r.evaluation_sweeps})")),
        ("converged", _fmt(r.converged)),
        (f"{label} {x0}", _fmt(r.probability_x0)),
    ]
    if r.horizon is None and r.evaluation_sweeps and r.evaluation_method == "accelerated":
        rows.append(("bound holds", "for success at some step, with no step count (the evaluation started from a "
                                    "certified warm start); a closed loop simulated for fewer steps than it needs "
                                    "may stay below it"))
    elif r.horizon is None and r.evaluation_sweeps:
        rows.append(("bound holds within", f"{r.evaluation_sweeps} steps (the evaluation's sweeps: a closed loop "
                                           "simulated at least this long compares like with like)"))
    return rows


def _cell_rows(r: RunReport) -> list[tuple[str, str]]:
    """The bound over cells, or a point start's sub-problem values over cells (labelled as its own)."""
    rows = []
    if r.value_stats is not None:
        rows.append(("bound over cells (from each cell)", _fmt_stats(r.value_stats)))
    sp = r.sub_problem
    if sp is not None and sp.value_stats is not None:
        steps = "unbounded" if sp.horizon is None else f"{sp.horizon} steps"
        rows.append(("sub-problem over cells", f"{_fmt_stats(sp.value_stats)}: from x1 with the DFA in "
                     f"{sp.dfa_initial_state!r}, {steps} (not bounds of the formula from a cell)"))
    return rows


def _cost_rows(r: RunReport) -> list[tuple[str, str]]:
    """Seconds per phase that ran, and the peak memory."""
    rows = [(f"time {phase}", f"{value:.3f} s") for phase in PHASES
            if (value := getattr(r.timings_s, phase)) is not None]
    return [*rows, ("peak memory", f"{r.peak_memory_mb:.1f} MB")]


def _output_rows(r: RunReport) -> list[tuple[str, str]]:
    """The closed-loop simulation and the figures written."""
    rows = [("simulation", _fmt_simulation(r))]
    if r.plots:
        rows.append(("figures", ", ".join(r.plots)))
    return rows


def format_summary(report: RunReport) -> str:
    """Console table of a :class:`RunReport` (one ``label  value`` row per quantity).

    Parameters
    ----------
    report : RunReport
    """
    rows = _summary_rows(report)
    width = max(len(label) for label, _ in rows)
    header = f"stochsynth run: {report.case}"
    return "\n".join([header, "-" * len(header)] + [f"  {k.ljust(width)}  {v}" for k, v in rows])


def _nested(a):
    return None if a is None else [list(row) for row in a]


def report_to_json(report: RunReport) -> dict:
    """The JSON document of a run (a plain dict of JSON types).

    Parameters
    ----------
    report : RunReport

    Returns
    -------
    dict
        Keys: ``case``, ``case_path``, ``formula``, ``kind``, ``layers``, ``certified``,
        ``not_certified_because``, ``horizon``, ``dfa_states``, ``relation``, ``relation_used``,
        ``label_margins``, ``invariant_label_margins``, ``gain_choice``, ``input_share_left``,
        ``eps``, ``delta``,
        ``delta_source``, ``delta_computed``, ``deviation``, ``deviation_source``, ``K``,
        ``eps_w``, ``eps_w_source``, ``eps_w_computed``, ``eps_w_tube``, ``waypoints``, ``edges``, ``coverage``,
        ``iterations``, ``evaluation_sweeps``, ``evaluation_method``, ``converged``, ``x0``, ``probability_x0``,
        ``value_stats``, ``sub_problem``
        (a point start's sub-problem, its per-cell values labelled as its own), ``timings_s``,
        ``peak_memory_mb``, ``simulation``, ``plots``.
    """
    r = report
    sim = r.simulation
    return {
        "case": r.case,
        "case_path": r.case_path,
        "formula": r.formula,
        "kind": r.kind,
        "layers": list(r.layers),
        "certified": r.certified,
        "not_certified_because": list(r.not_certified_because),
        "horizon": r.horizon,
        "dfa_states": r.dfa_states,
        "dfa_states_per_step": None if r.dfa_states_per_step is None else list(r.dfa_states_per_step),
        "start": r.start,
        "relation": r.relation,
        "relation_used": r.relation_used,
        "label_margins": _nested(r.label_margins),
        "invariant_label_margins": None if r.invariant_label_margins is None else list(r.invariant_label_margins),
        "gain_choice": r.gain_choice,
        "input_share_left": None if r.input_share_left is None else list(r.input_share_left),
        "eps": None if r.eps is None else list(r.eps),
        "delta": _nested(r.delta),
        "delta_source": r.delta_source,
        "delta_computed": _nested(r.delta_computed),
        "deviation": None if r.deviation is None else list(r.deviation),
        "deviation_source": r.deviation_source,
        "K": _nested(r.K),
        "eps_w": r.eps_w,
        "eps_w_source": r.eps_w_source,
        "eps_w_computed": r.eps_w_computed,
        "eps_w_tube": r.eps_w_tube,
        "waypoints": r.waypoints,
        "edges": r.edges,
        "coverage": r.coverage,
        "iterations": r.iterations,
        "evaluation_sweeps": r.evaluation_sweeps,
        "evaluation_method": r.evaluation_method,
        "converged": r.converged,
        "x0": None if r.x0 is None else list(r.x0),
        "probability_x0": r.probability_x0,
        "value_stats": None if r.value_stats is None else r.value_stats.as_dict(),
        "sub_problem": None if r.sub_problem is None else r.sub_problem.as_dict(),
        "timings_s": dict(vars(r.timings_s)),
        "peak_memory_mb": r.peak_memory_mb,
        "simulation": None if sim is None else {
            "runs": sim.runs, "successes": sim.successes, "rate": sim.rate, "ci_low": sim.ci_low,
            "ci_high": sim.ci_high, "confidence": sim.confidence, "horizon": sim.horizon,
            "in_relation": None if sim.in_relation is None else dict(zip(("successes", "ci_low", "ci_high"),
                                                                         sim.in_relation)),
        },
        "plots": list(r.plots),
    }


def write_json(report: RunReport, path) -> Path:
    """Write :func:`report_to_json` to ``path`` (indented, UTF-8).

    Parameters
    ----------
    report : RunReport
    path : path-like
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report_to_json(report), indent=2) + "\n", encoding="utf-8")
    return path


def save_values(report: RunReport, path) -> Path:
    """Save the values to an ``.npz`` file.

    Keys: ``values`` (certified, grid layers x DFA states x cells), ``fixed_point_values`` (same
    shape), ``axis0``, ``axis1``, ... (cell centres per axis), ``dfa_states``; with waypoints
    ``waypoints`` (W, n), ``waypoint_values`` (certified, DFA states x W) and
    ``waypoint_fixed_point_values``.  A point start has no per-cell bound of the specification:
    its file holds ``point_start_x0``, ``point_start_bound``, ``point_start_input``,
    ``point_start_dfa_state``, ``note``, and the sub-problem's arrays under ``sub_problem_values``
    and ``sub_problem_fixed_point_values``.

    Parameters
    ----------
    report : RunReport
    path : path-like
    """
    from ..synthesis import PointStart

    result = report.result
    if result is None:
        raise InvalidValueError("save_values needs a report that holds its SynthesisResult (from run_case)")
    arrays: dict[str, np.ndarray] = {}
    prefix = ""
    if isinstance(result, PointStart):
        arrays.update(point_start_x0=np.asarray(result.x0), point_start_bound=np.asarray(result.bound),
                      point_start_input=np.asarray([] if result.u is None else result.u, dtype=float),
                      point_start_dfa_state=np.asarray(result.dfa.states[result.q]),
                      note=np.asarray(SubProblemReport.NOTE))
        result, prefix = result.sub_result, "sub_problem_"
    arrays["dfa_states"] = np.asarray(result.dfa.states)
    grid, roadmap = result.grid, result.problem.roadmap
    if result.values.grid is not None and grid is not None:
        shape = result.values.grid.shape[:2] + tuple(grid.cells)
        arrays[f"{prefix}values"] = np.asarray(result.values.grid).reshape(shape)
        arrays[f"{prefix}fixed_point_values"] = np.asarray(result.fixed_point_values.grid).reshape(shape)
        for i, axis in enumerate(grid.axes):
            arrays[f"axis{i}"] = np.asarray(axis)
    if result.values.waypoint is not None and roadmap is not None:
        arrays["waypoints"] = np.asarray(roadmap.points)
        arrays["waypoint_values"] = np.asarray(result.values.waypoint)
        arrays["waypoint_fixed_point_values"] = np.asarray(result.fixed_point_values.waypoint)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)  # pyright: ignore[reportArgumentType]  # numpy stubs match **arrays to allow_pickle
    return path

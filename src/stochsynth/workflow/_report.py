"""What a run reports: the :class:`RunReport` and the parts it nests (data only)."""

from __future__ import annotations

import resource
import sys
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from ..simulation import clopper_pearson_interval

if TYPE_CHECKING:
    from ..simulation import SimulationResult
    from ..synthesis import PointStart, SynthesisResult, ValueStats

__all__ = [
    "BoundReport",
    "CaseReport",
    "CostReport",
    "GridReport",
    "RunReport",
    "SimulationSummary",
    "SolverReport",
    "SubProblemReport",
    "Timings",
    "WaypointReport",
    "peak_memory_mb",
]


@dataclass(frozen=True)
class Timings:
    """Wall-clock seconds per phase; ``None`` for a phase that did not run.

    Attributes
    ----------
    dfa, abstraction, quantification, waypoints, synthesis, optimum, simulation, plots : float or None
        The stages of :func:`run_case`, in order.  After a relation selection, ``abstraction`` and
        ``synthesis`` are those of the relation kept.
    relation_selection : float or None
        ``[grid] relation = "auto"`` comparing candidate relations by their bound at x0: the
        abstractions and syntheses of the candidates not kept (what the choice cost beyond the
        relation kept; every candidate's quantification is in ``quantification``); ``None`` when no
        selection ran.
    total : float or None
        The whole run, at least the sum of the stages (they do not overlap).
    """

    dfa: float | None = None
    abstraction: float | None = None
    quantification: float | None = None
    waypoints: float | None = None
    synthesis: float | None = None
    relation_selection: float | None = None
    optimum: float | None = None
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


@dataclass(frozen=True)
class CaseReport:
    """The case: its name and file, the formula and horizon, the problem's layers and its DFA.

    Attributes
    ----------
    name : str
    path : str or None
        The case file (``None``: a case given in memory).
    formula : str
    horizon : int or None
        Steps of the bound (``None``: unbounded).
    kind : str
        ``"grid"``, ``"waypoints"`` or ``"heterogeneous"``.
    layers : tuple of str
        One description per layer (grid layers first, then the waypoint layer).
    dfa_states : int
    dfa_states_per_step : tuple of (int, int) or None
        With a horizon and grid layers only: the most live DFA states a sweep computed, and the
        live states in all (``SynthesisProblem.states_by_step``); ``None`` when every state is.
    """

    name: str
    path: str | None
    formula: str
    horizon: int | None
    kind: str
    layers: tuple[str, ...]
    dfa_states: int
    dfa_states_per_step: tuple[int, int] | None


@dataclass(frozen=True)
class OptimumReport:
    """How far the bound is from the best this abstraction could certify (``[synthesis] optimum_bound``).

    Attributes
    ----------
    lower, upper : float or None
        The abstraction's optimum from x0 lies in ``[lower, upper]``
        (:func:`stochsynth.synthesis.optimum_bounds`); ``None``: not known (see ``reason``).
    largest_gap : float or None
        The largest ``upper - certified value`` over the abstract states.
    sweeps : int
        Optimal sweeps spent on the bounds.
    reason : str or None
        Why a bound is missing.
    """

    lower: float | None
    upper: float | None
    largest_gap: float | None
    sweeps: int
    reason: str | None = None


@dataclass(frozen=True)
class BoundReport:
    """Where the bound holds and how it was made: x0, a point start, the bound over cells.

    Attributes
    ----------
    x0 : tuple of float or None
        Where :attr:`RunReport.probability_x0` holds (``None``: the case gives no x0).
    start : str or None
        With ``[grid] start = "point"``: how the bound at x0 was made (the first input and the
        mass kept in the grid); ``None``: from x0's grid cell.
    value_stats : ValueStats or None
        The bound over cells of the case's specification (``None`` without grid layers, and for
        a point start, whose cells carry the sub-problem's values: :attr:`sub_problem`).
    sub_problem : SubProblemReport or None
        With a point start: the sub-problem from x1, its per-cell values labelled as its own.
    optimum : OptimumReport or None
        With ``[synthesis] optimum_bound = true``: bounds on the abstraction's optimum.
    """

    x0: tuple[float, ...] | None
    start: str | None
    value_stats: ValueStats | None
    sub_problem: SubProblemReport | None
    optimum: OptimumReport | None = None


@dataclass(frozen=True)
class GridReport:
    """The grid layers' relation: which one, its label margins, gain, precisions, delta and deviation.

    Attributes
    ----------
    relation : {"auto", "lmi", "reach"}
        The relation as the case asks for it.
    relation_used : {"lmi", "reach", "robust"}
        The relation that gave the bound (``"robust"``: a nonlinear system's robust abstraction).
    relation_reason : str or None
        Why ``"auto"`` computed the paper's relation: instead of the delta = 0 one
        (``"delta = 0 refused: ..."``, the refusal of every gain tried), or beside it
        (``"delta = 0's label margins take ... times the narrowest region's width ..."``, the larger
        bound at x0 kept); ``None`` when it computed only the delta = 0 relation, or the case named one.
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
    eps : tuple of float
        Precisions of the grid layers (with the reach relation: its largest label margin).
    eps_source : {"case file", "computed"}
        ``"computed"``: chosen by the tool (``"auto"``) or a reach relation's margin.
    precision_choice : str or None
        With ``relation_reason``: how the tool chose the paper's precisions
        (:meth:`stochsynth.similarity.PrecisionChoice.explain`) and the bound at x0 of every relation
        tried; ``None`` otherwise.
    delta : tuple of tuple of float
        The ``(NR, NR)`` delta used.
    delta_source : {"computed", "case file"}
    delta_computed : tuple of tuple of float or None
        Lemma A.1's delta for the kernel's own deviation (when it could be computed).
    deviation : tuple of float or None
        The deviation the relation was quantified for.
    deviation_source : {"computed", "case file"} or None
    K : tuple of tuple of float or None
        Grid interface gain.
    """

    relation: str
    relation_used: str
    relation_reason: str | None
    label_margins: tuple[tuple[float, ...], ...] | None
    invariant_label_margins: tuple[float, ...] | None
    gain_choice: str | None
    input_share_left: tuple[float, ...] | None
    eps: tuple[float, ...]
    eps_source: str
    precision_choice: str | None
    delta: tuple[tuple[float, ...], ...]
    delta_source: str
    delta_computed: tuple[tuple[float, ...], ...] | None
    deviation: tuple[float, ...] | None
    deviation_source: str | None
    K: tuple[tuple[float, ...], ...] | None


@dataclass(frozen=True)
class WaypointReport:
    """The waypoint layer: its precision eps_w with its source, the roadmap's tube, size and coverage.

    Attributes
    ----------
    eps_w : float
        Waypoint precision used.
    eps_w_source : {"computed", "case file"}
    eps_w_computed : float or None
        The radius the tool computes for the roadmap's tube.
    tube : {"appendix_b", "covariance"}
        The roadmap's tube construction (App. B or the covariance tube).
    n_waypoints, n_edges : int
    coverage : float or None
        Share of X inside a goal-connected waypoint ellipsoid (when the roadmap reports it).
    """

    eps_w: float
    eps_w_source: str
    eps_w_computed: float | None
    tube: str
    n_waypoints: int
    n_edges: int
    coverage: float | None


@dataclass(frozen=True)
class SolverReport:
    """The value iteration's sweeps and the stored stationary policy's evaluation.

    Attributes
    ----------
    iterations : int
        Sweeps of the value iteration.
    evaluation_sweeps : int
        Sweeps of the stored stationary policy's evaluation (0 with a horizon; one more for a
        point start, whose sub-problem runs from x1); with ``evaluation_method = "sweeps"`` an
        unbounded bound holds within this many steps.
    evaluation_method : {"accelerated", "sweeps"} or None
        How the stored stationary policy was evaluated (``None``: it was not).
    converged : bool
    """

    iterations: int
    evaluation_sweeps: int
    evaluation_method: str | None
    converged: bool


@dataclass(frozen=True)
class CostReport:
    """What the run cost: seconds per phase and the peak memory.

    Attributes
    ----------
    timings_s : Timings
    peak_memory_mb : float
    """

    timings_s: Timings
    peak_memory_mb: float


@dataclass(frozen=True, eq=False)
class RunReport:
    """What one run of a case computed, one part per concern.

    Attributes
    ----------
    case : CaseReport
        The case, its formula and horizon, the layers and the DFA's size.
    certified : bool
        Every number entering the bound was computed or verified by the tool.
    not_certified_because : tuple of str
    probability_x0 : float or None
        The lower bound at ``bound.x0`` (certified when ``certified``).
    bound : BoundReport
        Where the bound holds (x0, a point start) and the bound over cells.
    grid : GridReport or None
        The grid layers' relation (``None`` without grid layers).
    waypoints : WaypointReport or None
        The waypoint layer (``None`` without one).
    solver : SolverReport
    cost : CostReport
    simulation : SimulationSummary or None
    plots : tuple of str
        Files written.
    result : SynthesisResult or PointStart or None
        The result of the run (set by :func:`run_case`; not part of the JSON document):
        ``result.probability(x0)`` is :attr:`probability_x0` and ``result.controller()`` attains it.
    simulation_result : SimulationResult or None
        The Monte-Carlo result, when the case simulates.
    """

    case: CaseReport
    certified: bool
    not_certified_because: tuple[str, ...]
    probability_x0: float | None
    bound: BoundReport
    grid: GridReport | None
    waypoints: WaypointReport | None
    solver: SolverReport
    cost: CostReport
    simulation: SimulationSummary | None
    plots: tuple[str, ...] = ()
    result: SynthesisResult | PointStart | None = field(default=None, repr=False)
    simulation_result: SimulationResult | None = field(default=None, repr=False)


def peak_memory_mb() -> float:
    """Peak resident set size of this process in MB (``resource.getrusage``)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return float(peak) / (2**20 if sys.platform == "darwin" else 1024)

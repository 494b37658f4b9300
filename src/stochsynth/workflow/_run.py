"""Run a case: DFA -> abstraction -> quantification -> waypoints -> synthesis -> simulation -> report.

Every override of the case file (``[grid] delta``, ``[grid] deviation``, ``[waypoints] eps_w``)
is used as given and checked against what the tool computes; an unverified one makes the report
say *not certified*, with the reason.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._options import DEFAULT_WAYPOINT_OPERATOR, Switching
from .._threads import blas_threads
from ..abstraction import Grid, InputGrid, RobustAbstraction, build_abstraction, build_robust_abstraction
from ..controller import load_controller
from ..errors import (
    CaseFileError,
    InfeasiblePrecisionError,
    InputMarginError,
    InvalidValueError,
    MemoryBudgetError,
    SolverError,
)
from ..export import ExportLimits, check_limits, export_prism
from ..model import LinearStochasticSystem, NonlinearStochasticSystem
from ..roadmap import build_roadmap
from ..similarity import ReachRelation, interface_gain, quantify, reach_gain, reach_relation, waypoint_bound
from ..simulation import simulate
from ..spec import scltl_to_dfa
from ..synthesis import GridLayers, SynthesisProblem, first_label_state, optimum_bounds, point_start, synthesize
from ._config import Case, GridConfig, SimulateConfig, WaypointConfig
from ._relation_choice import Kept, beside_choice, box_key, fallback_choice, split_timings, timed
from ._report import RunReport, SimulationSummary
from ._report_build import build_report
from ._report_files import write_json
from ._summary import format_summary

if TYPE_CHECKING:
    from ..abstraction import GridAbstraction
    from ..model import Box
    from ..roadmap import WaypointRoadmap
    from ..similarity import PrecisionChoice, SimilarityResult
    from ..simulation import SimulationResult
    from ..spec import DFA
    from ..synthesis import OptimumBounds, PointStart, SynthesisResult

__all__ = ["UNBOUNDED_SIMULATION_STEPS", "export_case", "run_case", "simulate_controller"]


@dataclass
class _State:
    """Scratch space of one run; each stage sets its part (``None`` before, or when it did not run)."""

    dfa: DFA | None = None
    abstraction: GridAbstraction | RobustAbstraction | None = None
    similarity: SimilarityResult | None = None
    similarity_used: SimilarityResult | None = None
    reach: ReachRelation | None = None
    relation_reason: str | None = None
    precision_choice: PrecisionChoice | None = None
    selection: tuple[tuple[str, float | None], ...] = ()
    kept_seconds: tuple[float, float] | None = None  # a selection's kept candidate: abstraction, synthesis
    roadmap: WaypointRoadmap | None = None
    eps_w_computed: float | None = None
    result: SynthesisResult | None = None
    point: PointStart | None = None
    optimum: OptimumBounds | None = None
    simulation: SimulationResult | None = None
    summary: SimulationSummary | None = None
    reasons: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    plots: list[str] = field(default_factory=list)

    def built_abstraction(self) -> GridAbstraction | RobustAbstraction:
        assert self.abstraction is not None  # the abstraction stage runs first for a [grid]
        return self.abstraction

    def built_dfa(self) -> DFA:
        assert self.dfa is not None  # the DFA stage runs first
        return self.dfa

    def synthesis_result(self) -> SynthesisResult:
        """The grid/waypoint result (a point start's sub-problem result)."""
        assert self.result is not None  # the synthesis stage runs before simulation, plots and report
        return self.result

    def run_result(self) -> SynthesisResult | PointStart:
        """The result of the run: the point start when there is one, else the synthesis result."""
        return self.synthesis_result() if self.point is None else self.point


@contextmanager
def _timed(state: _State, phase: str, log: Callable[[str], None]) -> Iterator[None]:
    start = time.perf_counter()
    yield
    state.timings[phase] = time.perf_counter() - start
    log(f"{phase}: {state.timings[phase]:.2f} s")


def _build_abstraction(case: Case, inputs_box: Box | None = None,
                       cells: tuple[int, ...] | None = None) -> GridAbstraction | RobustAbstraction:

    g = case.grid
    if g is None:
        raise CaseFileError(f"{case.path or case.name}: a grid abstraction needs a [grid] section")
    if isinstance(case.system, NonlinearStochasticSystem):

        assert g.step_loss is not None  # set by the case-file reader for a nonlinear system
        return build_robust_abstraction(case.system, Grid(g.region, g.cells),
                                        InputGrid.from_box(case.system.inputs, g.inputs), step_loss=g.step_loss,
                                        progress=case.synthesis.progress)
    box = case.system.inputs if inputs_box is None else inputs_box
    return build_abstraction(_linear(case), Grid(g.region, g.cells if cells is None else cells),
                             InputGrid.from_box(box, g.inputs), kernel=g.kernel, tensor=g.tensor_settings(),
                             progress=case.synthesis.progress)


def _nonlinear(case: Case) -> bool:
    return isinstance(case.system, NonlinearStochasticSystem)


def _linear(case: Case) -> LinearStochasticSystem:
    """The case's system, for the stages of linear systems only (the case-file reader keeps a
    nonlinear system out of them)."""
    assert isinstance(case.system, LinearStochasticSystem)
    return case.system


def _quantify(case: Case, grid: GridConfig, deviation, K) -> SimilarityResult:

    try:
        if isinstance(K, str):  # "auto": the gain that minimises delta for these precisions
            return interface_gain(_linear(case), deviation, grid.eps, optimize_D=grid.optimize_D)[1]
        return quantify(_linear(case), deviation, grid.eps, K=K, optimize_D=grid.optimize_D)
    except InputMarginError as exc:
        raise CaseFileError(f"{case.path or case.name}: [grid] K: {exc}") from exc


def _reach(case: Case, g: GridConfig) -> ReachRelation:
    """The delta = 0 relation on the kernel's deviation and the grid's half cell, its gain chosen
    unless the case gives one: per-step error bounds for a horizon, an invariant set without."""

    deviation, initial = g.kernel_deviation(), 0.5 * np.asarray(Grid(g.region, g.cells).h, float)
    steps = None if case.horizon is None else case.horizon - (1 if g.start == "point" else 0)  # a point start's grid begins at x1
    K = g.given_gain()
    if isinstance(K, str):
        return reach_gain(_linear(case), deviation, initial, steps=steps, regions=case.regions)
    return reach_relation(_linear(case), deviation, initial, steps=steps, K=K)


def _stage_reach(case: Case, g: GridConfig, state: _State) -> None:
    """The delta = 0 relation; under ``"auto"`` the paper's relation instead where it is refused, or
    beside it where it is weak (the synthesis keeps the larger bound at x0)."""

    try:
        state.reach = _reach(case, g)
    except (InputMarginError, InvalidValueError) as exc:
        if g.relation != "auto":
            raise CaseFileError(f"{case.path or case.name}: [grid] relation = {g.relation!r}, K: {exc}") from exc
        state.precision_choice = fallback_choice(case, g, refused=str(exc))
        state.similarity = state.similarity_used = state.precision_choice.joint
        state.relation_reason = f"delta = 0 refused: {exc}"
        return
    beside = beside_choice(case, g, state.reach)
    if beside is not None:
        state.precision_choice, state.relation_reason = beside


def _stage_quantification(case: Case, g: GridConfig, state: _State) -> None:
    """The similarity, computed even with overrides (to verify them); needs no abstraction."""

    if _nonlinear(case):  # the robust abstraction is its own relation
        return
    if g.relation != "lmi":
        _stage_reach(case, g, state)
        return
    if np.any(g.eps == 0):
        return
    K = g.K
    kernel_dev = g.kernel_deviation()
    try:
        state.similarity = _quantify(case, g, kernel_dev, K)
    except (InfeasiblePrecisionError, SolverError) as exc:
        if g.delta is None and g.deviation is None:
            raise
        what = "delta" if g.deviation is None else "deviation"
        state.reasons.append(f"the {what} override could not be verified: for the kernel's own deviation "
                             f"{[round(float(v), 6) for v in kernel_dev]}, {exc}")
    if g.deviation is not None and not np.array_equal(g.deviation, kernel_dev):
        gain = state.similarity.K if isinstance(K, str) and state.similarity is not None else K
        state.similarity_used = _quantify(case, g, g.deviation, gain)
    else:
        state.similarity_used = state.similarity


def _abstract_inputs(case: Case, g: GridConfig, state: _State) -> Box | None:
    """The input box of the abstraction (after the quantification); ``None``: the system's."""
    sim = state.similarity_used if state.reach is None else state.reach
    if g.K is not None and sim is not None and sim.abstract_inputs != case.system.inputs:
        # u = uhat + K (x - xhat) must stay in U: the abstract inputs use the box left to uhat.
        return sim.abstract_inputs
    return None


def _grid_layers(case: Case, g: GridConfig, state: _State) -> GridLayers:

    if state.reach is not None:
        return GridLayers(state.built_abstraction(), state.reach)
    if _nonlinear(case):
        return GridLayers(state.built_abstraction())
    if state.similarity_used is None:
        if g.delta is None:  # eps = 0 without delta is refused by the case-file reader
            raise CaseFileError(f"{case.path or case.name}: [grid] delta is required with eps = 0")
        return GridLayers(state.built_abstraction(), eps=g.eps, delta=g.delta,
                          D=None if np.all(g.eps == 0) else np.eye(case.system.n))
    layers = GridLayers(state.built_abstraction(), state.similarity_used, delta=g.delta)
    return layers


def _stage_waypoints(case: Case, wp: WaypointConfig, state: _State) -> None:

    sampler = wp.roadmap_sampler(
        entry_box=None if case.grid is None else case.grid.region,
        start_states=np.asarray(case.x0)[None, :] if wp.start_states == "x0" and case.x0 is not None else None,
    )
    state.roadmap = build_roadmap(_linear(case), case.regions, state.built_dfa(), tube=wp.roadmap_tube(),
                                  rng=np.random.default_rng(wp.seed), sampler=sampler)
    rm = state.roadmap
    # When the tube cannot be computed, the synthesis problem's certification says why.
    with suppress(InvalidValueError):
        state.eps_w_computed = float(waypoint_bound(_linear(case), rm.K, rm.delta_w, Dw=rm.Dw, tube=rm.tube,
                                                    steps=rm.steps).eps_w)


def _stage_synthesis(case: Case, state: _State) -> None:
    """The synthesis; under ``"auto"`` with the paper's relation computed and x0, once per candidate
    relation (the best kept)."""

    choice = state.precision_choice
    candidates = () if choice is None else ((state.reach,) if state.reach is not None else ()) + choice.candidates()
    if len(candidates) < 2 or case.x0 is None:
        _synthesise(case, state)
    else:
        _select_relation(case, state, candidates)


def _use(state: _State, relation: ReachRelation | SimilarityResult) -> None:
    """Make ``relation`` the grid layers' relation of the next synthesis."""
    if isinstance(relation, ReachRelation):
        state.reach, state.similarity, state.similarity_used = relation, None, None
    else:
        state.reach, state.similarity, state.similarity_used = None, relation, relation


def _select_relation(case: Case, state: _State, candidates: tuple[ReachRelation | SimilarityResult, ...]) -> None:
    """Each candidate relation's synthesis (an abstraction per input box; while the next is built only
    the best's abstraction and result are kept, and the current box's if it was built before); the one
    whose bound at x0 is largest, certified first, is kept (each is a certified bound of its own
    controller, so the largest is too).  A later candidate that does not fit the memory is skipped
    and said.  The kept one's build and synthesis seconds go to ``state.kept_seconds`` (the report's
    ``relation_selection`` is the rest, :func:`split_timings`)."""

    assert case.grid is not None and case.x0 is not None  # the fallback of a [grid], with x0
    built = {box_key(_abstract_inputs(case, case.grid, state)): (state.built_abstraction(), state.timings["abstraction"])}
    best: Kept | None = None
    tried: list[tuple[str, float | None]] = []
    for relation in candidates:
        _use(state, relation)
        box = _abstract_inputs(case, case.grid, state)
        key = box_key(box)
        label = ("delta = 0" if isinstance(relation, ReachRelation)
                 else "[" + ", ".join(f"{float(e):.4g}" for e in relation.precisions) + "]")
        if best is not None:  # only the best's abstraction and result stay while the next is built
            state.result = state.abstraction = None
            built = {k: v for k, v in built.items() if k in (key, best.box)}
        try:
            built[key] = built[key] if key in built else timed(_build_abstraction, case, box)
            state.abstraction, build_s = built[key]
            synthesis_s = timed(_synthesise, case, state)[1]
        except MemoryBudgetError as exc:  # the candidates so far stand; this one is said to be skipped
            if best is None:
                raise
            tried.append((f"{label} (skipped: {exc})", None))
            continue
        result = state.synthesis_result()
        score = (result.certified, float(result.probability(case.x0)))
        tried.append((label if result.certified else f"{label} (not certified)", score[1]))
        if best is None or score > best.score:
            best = Kept(score, relation, state.abstraction, result, key, (build_s, synthesis_s))
        if score == (True, 1.0):  # certified 1: none can do better
            break
    assert best is not None  # the first candidate ran (its failure is raised)
    state.abstraction, state.result = best.abstraction, best.result
    _use(state, best.relation)
    state.selection, state.kept_seconds = tuple(tried), best.seconds


def _synthesise(case: Case, state: _State) -> None:
    """The synthesis problem of the stages so far, solved (and a point start's first step)."""

    grid = None if case.grid is None else _grid_layers(case, case.grid, state)
    operator = DEFAULT_WAYPOINT_OPERATOR if case.waypoints is None else case.waypoints.operator
    dfa, horizon = state.built_dfa(), case.horizon
    point = case.grid is not None and case.grid.start == "point"
    if point:  # the grid sub-problem from x1: the DFA after x0's label, one step less
        assert case.x0 is not None  # checked by the case-file reader
        dfa = dfa.rerooted(first_label_state(dfa, case.regions, _linear(case), case.x0))
        horizon = None if horizon is None else horizon - 1
    problem = SynthesisProblem(case.system, dfa, case.regions, grid=grid, roadmap=state.roadmap,
                               horizon=horizon, waypoint_operator=operator)
    surrogate = None
    switching: Switching = "optimal"
    if case.grid is not None and case.grid.switching == "surrogate" and len(case.grid.eps) > 1:
        switching = "surrogate"
        sim = state.similarity_used
        box = None if sim is None or case.grid.K is None else sim.abstract_inputs
        surrogate = _build_abstraction(case, box, cells=case.grid.surrogate_cells)
    cfg = case.synthesis
    assert not isinstance(surrogate, RobustAbstraction)  # surrogate switching needs several (eps, delta) layers
    state.result = synthesize(problem, switching=switching, surrogate=surrogate, termination=cfg.termination,
                              progress=cfg.progress, discount=cfg.discount, evaluation=cfg.evaluation)
    if point:
        state.point = point_start(state.result, case.x0, dfa=state.built_dfa(), horizon=case.horizon,
                                  regions=case.regions)


def _stage_simulation(case: Case, sim: SimulateConfig, state: _State) -> None:

    horizon = sim.horizon if case.horizon is None else case.horizon
    controller = state.run_result().controller()
    out = simulate(case.system, controller, case.x0, runs=sim.runs, horizon=horizon,
                   rng=np.random.default_rng(sim.seed), keep_trajectories=True)
    state.simulation = out
    state.summary = SimulationSummary.from_counts(out.successes, out.runs, horizon=horizon,
                                                  in_relation=int(np.count_nonzero(out.satisfied_in_relation)))


def _stage_plots(case: Case, state: _State, out: Path) -> None:
    from ..report import save_all

    traj = state.simulation
    paths = save_all(out, result=state.run_result(), trajectories=None if traj is None else traj.trajectories,
                     satisfied=None if traj is None else traj.satisfied, x0=_slice_point(case, state))
    state.plots = [Path(p).name for p in paths]


def _slice_point(case: Case, state: _State):
    """Where the value plots of an n-D grid slice: x0, or for a point start the mean of x1 under
    the first input (the sub-problem's grid starts at x1; x0 may lie outside it), in the grid."""
    mean = None if state.point is None else state.point.x1_mean
    if mean is None or case.grid is None:
        return case.x0
    return np.clip(mean, case.grid.region.lower, case.grid.region.upper)


def run_case(case: Case, *, out=None, quiet: bool = False, threads: int | None = None) -> RunReport:
    """Run every stage on ``case`` and report what was computed.

    Parameters
    ----------
    case : Case
        From :func:`load_case`.
    out : path-like, optional
        Folder for ``summary.txt``, ``report.json`` and the figures (created if needed).
    quiet : bool
        Print no stage timings to stderr.
    threads : int, optional
        BLAS threads (default: ``[synthesis] threads`` of the case, else the library's choice).

    Returns
    -------
    RunReport
    """
    log = (lambda m: None) if quiet else (lambda m: print(f"[{case.name}] {m}", file=sys.stderr))
    state = _State()
    start = time.perf_counter()
    with blas_threads(threads if threads is not None else case.synthesis.threads):
        with _timed(state, "dfa", log):

            state.dfa = scltl_to_dfa(case.formula, atoms=case.regions.atoms)
        if case.grid is not None:  # quantified first: with K the abstraction needs its input box
            with _timed(state, "quantification", log):
                _stage_quantification(case, case.grid, state)
            with _timed(state, "abstraction", log):
                state.abstraction = _build_abstraction(case, _abstract_inputs(case, case.grid, state))
        if case.waypoints is not None:
            with _timed(state, "waypoints", log):
                _stage_waypoints(case, case.waypoints, state)
        with _timed(state, "synthesis", log):
            _stage_synthesis(case, state)
        split_timings(state.timings, state.kept_seconds, log)
        if case.synthesis.optimum_bound:
            with _timed(state, "optimum", log):
                state.optimum = optimum_bounds(state.synthesis_result(), progress=case.synthesis.progress)
        if case.simulate is not None:
            with _timed(state, "simulation", log):
                _stage_simulation(case, case.simulate, state)
        if out is not None:
            out = Path(out)
            out.mkdir(parents=True, exist_ok=True)
            with _timed(state, "plots", log):
                _stage_plots(case, state, out)
    state.timings["total"] = time.perf_counter() - start
    report = build_report(case, state)
    if out is not None:
        (out / "summary.txt").write_text(format_summary(report) + "\n", encoding="utf-8")
        write_json(report, out / "report.json")
        log(f"wrote {out / 'summary.txt'}, {out / 'report.json'}"
            + (f" and {', '.join(str(out / p) for p in report.plots)}" if report.plots else ""))
    return report


#: Steps a saved controller of an unbounded specification is simulated by default.
UNBOUNDED_SIMULATION_STEPS = 1000


def simulate_controller(path, x0, *, runs: int = 1000, horizon: int | None = None, seed: int = 0) -> SimulationResult:
    """The closed loop of a saved controller from ``x0`` (``stochsynth simulate``).

    Parameters
    ----------
    path : path-like
        A controller file (``run --save-controller``, ``result.save``).
    x0 : array_like, shape (n,)
    runs : int
    horizon : int, optional
        Steps; default the stored specification's horizon, else 1000.
    seed : int
        Seed of the noise and of the coupling's draws.

    Returns
    -------
    SimulationResult
    """

    controller = load_controller(path)
    assert controller.file is not None  # set by load_controller
    header = controller.file.header
    stored = header["point_start"]["horizon"] if header["start"] == "point" else header["result"]["horizon"]
    steps = horizon if horizon is not None else (UNBOUNDED_SIMULATION_STEPS if stored is None else int(stored))
    return simulate(controller.system, controller, np.asarray(x0, dtype=float), runs=runs, horizon=steps,
                    rng=np.random.default_rng(seed))


def export_case(case: Case, *, prism=None, storm=None, limits: ExportLimits | None = None) -> Path:
    """Write the product MDP of ``case``'s grid abstraction for PRISM (``prism``) or Storm (``storm``).

    The abstraction is built with the case's ``[synthesis] threads`` BLAS threads (as :func:`run_case`).

    Parameters
    ----------
    case : Case
    prism, storm : path-like
        Exactly one: the output folder.
    limits : ExportLimits, optional
        The threshold at or below which transitions are not written, the largest total size of
        the files (a larger export is refused before anything is written) and the cells per
        chunk, as for :func:`stochsynth.export_prism` (default: ``ExportLimits()``); checked
        before the abstraction is built.

    Raises
    ------
    CaseFileError
        When the case has no ``[grid]``.
    ExportSizeError
        When the files would exceed ``limits.max_size`` or the free disk space.
    """

    limits = check_limits(limits)
    if (prism is None) == (storm is None):
        raise CaseFileError("give exactly one of prism= and storm=")
    if case.grid is None:
        raise CaseFileError(f"{case.path or case.name}: export needs a [grid] section")
    if _nonlinear(case):
        raise CaseFileError(f"{case.path or case.name}: export writes the MDP of a linear system's grid; a "
                            "nonlinear system's robust abstraction is a set of successor distributions per cell "
                            "(no single MDP), so it is not exported")
    with blas_threads(case.synthesis.threads):
        abstraction = _build_abstraction(case)
        dfa = scltl_to_dfa(case.formula, atoms=case.regions.atoms)
        target = prism if prism is not None else storm
        assert target is not None  # exactly one was given (checked above)
        directory = Path(target)
        assert not isinstance(abstraction, RobustAbstraction)  # refused above
        export_prism(abstraction, dfa, case.regions, directory, flavour="prism" if prism is not None else "storm",
                     limits=limits)
    return directory

"""Build the :class:`RunReport` of a run from what its stages computed, part by part."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..abstraction import RobustAbstraction
from ._report import (
    BoundReport,
    CaseReport,
    CostReport,
    GridReport,
    OptimumReport,
    RunReport,
    SolverReport,
    SubProblemReport,
    Timings,
    WaypointReport,
    peak_memory_mb,
)

if TYPE_CHECKING:
    from ..synthesis import GridLayers, PointStart, SynthesisResult, ValueStats
    from ._config import Case
    from ._run import _State

__all__ = ["build_report"]


def build_report(case: Case, state: _State) -> RunReport:
    """The report of a run of ``case`` whose stages filled ``state``.

    Parameters
    ----------
    case : Case
    state : _State
        The run's scratch space, after the synthesis (and the simulation and plots, if any).
    """
    result = state.synthesis_result()
    final = state.run_result()
    certification = result.certification.extended(*state.reasons)
    return RunReport(
        case=_case_part(case, state, result),
        certified=certification.certified,
        not_certified_because=certification.reasons,
        probability_x0=None if case.x0 is None else float(final.probability(case.x0)),
        bound=_bound_part(case, state, result),
        grid=_grid_part(case, state, result.problem.grid),
        waypoints=_waypoint_part(case, state),
        solver=_solver_part(state, result),
        cost=CostReport(timings_s=Timings(**state.timings), peak_memory_mb=peak_memory_mb()),
        simulation=state.summary,
        plots=tuple(state.plots),
        result=final,
        simulation_result=state.simulation,
    )


def _case_part(case: Case, state: _State, result: SynthesisResult) -> CaseReport:
    return CaseReport(name=case.name, path=None if case.path is None else str(case.path), formula=case.formula,
                      horizon=case.horizon, kind=result.problem.kind, layers=_layer_descriptions(case, state),
                      dfa_states=state.built_dfa().n_states, dfa_states_per_step=_states_per_step(result.problem))


def _bound_part(case: Case, state: _State, result: SynthesisResult) -> BoundReport:
    cell_stats = result.value_stats() if result.values.grid is not None else None
    point = state.point
    return BoundReport(x0=None if case.x0 is None else tuple(float(v) for v in case.x0),
                       start=None if point is None else _point_description(point),
                       value_stats=cell_stats if point is None else None,
                       sub_problem=None if point is None else _sub_problem_description(point, cell_stats),
                       optimum=None if state.optimum is None else _optimum_part(case, state, result))


def _optimum_part(case: Case, state: _State, result: SynthesisResult) -> OptimumReport:
    """The optimum's bounds from x0 (not from a point start's x0: its first step is bounded from below only)."""
    bounds = state.optimum
    assert bounds is not None  # called with [synthesis] optimum_bound
    reason = bounds.reason
    lower = upper = None
    if state.point is not None:
        reason = "a point start: its exact first step from x0 is a lower bound only (the bounds hold for the cells)"
    elif case.x0 is not None:
        lower, upper = bounds.at(result, case.x0)
    return OptimumReport(lower=lower, upper=upper, largest_gap=bounds.largest_gap, sweeps=bounds.sweeps, reason=reason)


def _grid_part(case: Case, state: _State, layers: GridLayers | None) -> GridReport | None:
    """The grid layers' relation (``None`` without grid layers)."""
    g = case.grid
    if g is None or layers is None:
        return None
    relation = state.similarity_used if state.reach is None else state.reach
    reach = state.reach
    return GridReport(
        relation=g.relation,
        relation_used="robust" if layers.robust else "reach" if layers.reach is not None else "lmi",
        relation_reason=state.relation_reason,
        label_margins=None if layers.reach is None else _nested(layers.reach.output_bounds),
        invariant_label_margins=_invariant_margins(layers),
        gain_choice=None if reach is None or reach.gain_choice is None else reach.gain_choice.explain(),
        input_share_left=_input_share_left(case, layers),
        eps=tuple(float(e) for e in layers.eps),
        eps_source="case file" if g.relation == "lmi" else "computed",
        precision_choice=_precision_choice(state),
        delta=_matrix(layers.delta),
        delta_source="case file" if g.delta is not None else "computed",
        delta_computed=None if state.similarity is None else _nested(state.similarity.delta_matrix),
        deviation=None if relation is None else tuple(float(v) for v in relation.deviation),
        deviation_source=None if relation is None else ("case file" if g.deviation is not None else "computed"),
        K=None if layers.K is None else _nested(layers.K),
    )


def _precision_choice(state: _State) -> str | None:
    """How ``"auto"``'s fallback chose its precisions, and the bound at x0 of each relation tried."""
    choice = state.precision_choice
    if choice is None:
        return None
    text = choice.explain()
    if state.selection:
        tried = ", ".join(label if bound is None else f"{label} {bound:.4g}" for label, bound in state.selection)
        text += f"; the bound at x0 with each (the largest certified one kept): {tried}"
    return text


def _waypoint_part(case: Case, state: _State) -> WaypointReport | None:
    """The waypoint layer (``None`` without one)."""
    roadmap, wp = state.roadmap, case.waypoints
    if roadmap is None or wp is None:
        return None
    return WaypointReport(eps_w=float(roadmap.eps_w), eps_w_source="case file" if wp.eps_w is not None else "computed",
                          eps_w_computed=state.eps_w_computed, tube=roadmap.tube,
                          n_waypoints=int(roadmap.n_waypoints), n_edges=int(len(roadmap.edges)),
                          coverage=getattr(roadmap, "coverage", None))


def _solver_part(state: _State, result: SynthesisResult) -> SolverReport:
    stats = result.stats
    # a point start's sub-problem runs from x1: its bound holds one step later
    later = 0 if state.point is None or not stats.evaluation_sweeps else 1
    return SolverReport(iterations=int(stats.sweeps), evaluation_sweeps=int(stats.evaluation_sweeps) + later,
                        evaluation_method=stats.evaluation_method, converged=bool(stats.converged))


def _layer_descriptions(case: Case, state: _State) -> tuple:
    layers = []
    if case.grid is not None:
        cells = "x".join(str(c) for c in case.grid.cells)
        ab = state.abstraction
        if isinstance(ab, RobustAbstraction):
            margins = ", ".join(f"{v:.4g}" for v in ab.label_margin)
            layers.append(f"grid {cells} (robust abstraction of f: the state is in its cell, label margins "
                          f"({margins}), {ab.step_loss:.3g} off every value per step)")
        elif state.reach is not None:
            rel = state.reach
            last = ", ".join(f"{v:.4g}" for v in rel.label_margin(None))
            when = "at every step (invariant error set)" if rel.unbounded else f"up to ({last}) at step {rel.steps}"
            if rel.unbounded:
                when = f"({last}) {when}"
            layers.append(f"grid {cells} ({case.grid.kernel}), reach relation (delta = 0, label margins {when})")
        else:
            used = state.similarity_used
            for eps in case.grid.eps if used is None else used.precisions:  # the tool's precisions under "auto"
                layers.append(f"grid {cells} ({case.grid.kernel}), eps={float(eps):g}")
    if state.roadmap is not None:
        layers.append(f"waypoints ({state.roadmap.n_waypoints}, n_s={state.roadmap.steps})")
    return tuple(layers)


def _nested(a) -> tuple | None:
    return None if a is None else _matrix(a)


def _matrix(a) -> tuple:
    return tuple(tuple(float(x) for x in row) for row in np.atleast_2d(np.asarray(a, float)))


def _point_description(point: PointStart) -> str:
    """One line on a point start: the first input and the mass that stays in the grid."""
    if point.u is None:
        return f"point start: x0's label decides (bound {point.bound:g})"
    u = ", ".join(f"{v:.6g}" for v in np.atleast_1d(point.u))
    return (f"point start: exact first step from x0 with u = ({u}), P(x1 in the grid) >= "
            f"{point.first_masses_total:.6f}; then the grid of the sub-problem from x1 ({point.sub_steps})")


def _invariant_margins(layers: GridLayers) -> tuple[float, ...] | None:
    """The label margins of every step of an unbounded reach relation or a robust abstraction (``None`` otherwise)."""
    if layers.cell_margin is not None:  # a robust abstraction (GridLayers.robust)
        return tuple(float(v) for v in layers.cell_margin)
    if layers.reach is None or layers.reach.invariant is None:
        return None
    return tuple(float(v) for v in layers.reach.invariant.output)


def _input_share_left(case: Case, layers: GridLayers) -> tuple[float, ...] | None:
    """Per input axis, the share of U's width the abstract inputs keep (``None`` without a gain)."""
    if layers.K is None:
        return None
    box = layers.reach.abstract_inputs if layers.reach is not None else None
    if box is None and layers.similarity is not None:
        box = layers.similarity.abstract_inputs
    if box is None:
        return None
    U = case.system.inputs
    width = np.asarray(U.upper, float) - np.asarray(U.lower, float)
    kept = np.asarray(box.upper, float) - np.asarray(box.lower, float)
    return tuple(float(v) for v in np.where(width > 0, kept / np.where(width > 0, width, 1.0), 1.0))


def _sub_problem_description(point: PointStart, stats: ValueStats | None) -> SubProblemReport:
    """What a point start's sub-problem is, with its per-cell values labelled as its own."""
    return SubProblemReport(dfa_initial_state=str(point.dfa.states[point.q]),
                            horizon=None if point.horizon is None else int(point.horizon - 1),
                            value_stats=stats)


def _states_per_step(problem) -> tuple[int, int] | None:
    """(most live DFA states one sweep computes, live states), or None when a sweep computes all."""
    by_step = problem.states_by_step
    if by_step is None or not by_step.shape[0]:
        return None
    return problem.states_per_sweep, int(problem.dfa.live_indices.size)

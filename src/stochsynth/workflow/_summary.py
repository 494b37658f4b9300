"""The console summary of a :class:`RunReport`: one ``label  value`` row per quantity."""

from __future__ import annotations

from dataclasses import fields
from typing import TYPE_CHECKING

from ..synthesis import Certification

if TYPE_CHECKING:
    from ..synthesis import ValueStats
    from ._report import BoundReport, CostReport, GridReport, OptimumReport, RunReport, SimulationSummary, WaypointReport

__all__ = ["format_summary"]

NOT_APPLICABLE = "n/a"
Rows = list[tuple[str, str]]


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


def _fmt_delta(g: GridReport | None) -> str:
    if g is None:
        return NOT_APPLICABLE
    text = f"{_fmt_matrix(g.delta)} ({g.delta_source})"
    if g.delta_source != "computed" and g.delta_computed is not None:
        text += f"; Lemma A.1 gives {_fmt_matrix(g.delta_computed)}"
    return text


def _fmt_eps_w(w: WaypointReport) -> str:
    text = f"{w.eps_w:.6g} ({w.eps_w_source})"
    if w.eps_w_source != "computed" and w.eps_w_computed is not None:
        tube = "App. B" if w.tube == "appendix_b" else "the covariance tube"
        text += f"; {tube} gives {w.eps_w_computed:.6g}"
    return text


def _fmt_simulation(s: SimulationSummary | None) -> str:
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


def _summary_rows(r: RunReport) -> Rows:
    """The ``(label, value)`` rows of :func:`format_summary`, block by block."""
    return [*_case_rows(r), *_relation_rows(r.grid), *_gain_rows(r.grid), *_waypoint_rows(r.waypoints),
            *_bound_rows(r), *_cell_rows(r.bound), *_cost_rows(r.cost), *_output_rows(r)]


def _case_rows(r: RunReport) -> Rows:
    """The case, its formula and horizon, the layers, the guarantee, the start and the DFA's size."""
    c = r.case
    guarantee = str(Certification(r.not_certified_because))
    per_step = c.dfa_states_per_step
    return [
        ("case", f"{c.name} ({c.path or 'in memory'})"),
        ("formula", c.formula),
        ("horizon", "unbounded" if c.horizon is None else f"{c.horizon} steps"),
        ("layers", " | ".join(c.layers)),
        ("guarantee", guarantee),
        *([("start", r.bound.start)] if r.bound.start is not None else []),
        ("DFA states", _fmt(c.dfa_states) + ("" if per_step is None else
                                             f" (a sweep computes at most {per_step[0]} of the "
                                             f"{per_step[1]} live ones: those that can occur at its step)")),
    ]


def _relation_rows(g: GridReport | None) -> Rows:
    """The grid layers' relation: which one, its label margins (or precisions), delta and deviation."""
    rows = []
    if g is not None:
        used = {"reach": "delta = 0 (reach relation)", "lmi": "(eps, delta) of Lemma A.1",
                "robust": "robust abstraction of a nonlinear f (the state is in its cell; every step takes the "
                          "worst mean of the cell's enclosure of f; delta = 0)"}.get(g.relation_used, "")
        if g.relation_reason is not None:  # "auto" chose between the two
            used = {"reach": "delta = 0 (reach relation)", "lmi": "the paper's (eps, delta) relation"}[g.relation_used]
            used += f" ({g.relation_reason})"
        rows.append(("relation", f"{g.relation}: {used}" if g.relation == "auto" else used))
    rows += [_margin_row(g), ("delta", _fmt_delta(g))]
    if g is not None and g.precision_choice is not None and g.relation_used != "lmi":
        rows.append(("paper's relation", f"computed beside it: {g.precision_choice}"))
    if g is not None and g.deviation is not None:
        rows.append(("deviation", f"{[round(float(v), 8) for v in g.deviation]} ({g.deviation_source})"))
    return rows


def _margin_row(g: GridReport | None) -> tuple[str, str]:
    """The label margins (invariant, of a robust abstraction or per step), else the precisions eps."""
    if g is None:
        return ("eps", NOT_APPLICABLE)
    if g.relation_used == "robust" and g.invariant_label_margins is not None:
        return ("label margins", f"{[round(v, 6) for v in g.invariant_label_margins]} at every step "
                                 "(the cell's half width in the outputs)")
    if g.invariant_label_margins is not None:
        return ("label margins", f"{[round(v, 6) for v in g.invariant_label_margins]} at every step "
                                 "(invariant error set)")
    if g.label_margins is not None:
        steps = len(g.label_margins) - 1
        return ("label margins", f"step 0: {_fmt(list(g.label_margins[0]))}, step {steps}: "
                                 f"{_fmt(list(g.label_margins[-1]))} (reach relation)")
    if g.precision_choice is not None:
        return ("eps", f"{_fmt(list(g.eps))} (computed: {g.precision_choice})")
    return ("eps", _fmt(list(g.eps)))


def _gain_rows(g: GridReport | None) -> Rows:
    """The grid interface gain, how it was chosen and the share of U it leaves to the abstract inputs."""
    if g is None:
        return []
    rows = []
    if g.K is not None:
        rows.append(("interface K", _fmt_matrix(g.K)))
    if g.gain_choice is not None:
        rows.append(("gain chosen", g.gain_choice))
    if g.input_share_left is not None:
        rows.append(("input reserve", f"abstract inputs keep {_fmt([round(v, 4) for v in g.input_share_left])} "
                                      "of U's width per axis"))
    return rows


def _waypoint_rows(w: WaypointReport | None) -> Rows:
    """The waypoint layer: eps_w, the roadmap's size and its coverage (none without the layer)."""
    if w is None:
        return []
    rows = [("eps_w", _fmt_eps_w(w)), ("waypoints", _fmt(w.n_waypoints)), ("edges", _fmt(w.n_edges))]
    if w.coverage is not None:
        rows.append(("coverage", f"{100 * w.coverage:.1f}% of X in a goal-connected ellipsoid"))
    return rows


def _bound_rows(r: RunReport) -> Rows:
    """The sweeps, convergence, the bound at x0 and, for an evaluated unbounded policy, when it holds."""
    s = r.solver
    x0 = "x0 not given" if r.bound.x0 is None else f"at x0 = {list(r.bound.x0)}"
    label = "lower bound" if r.certified else "bound (NOT certified)"
    rows = [
        ("sweeps", _fmt(s.iterations) + ("" if not s.evaluation_sweeps else
                                          f" (the stored policy evaluated in {s.evaluation_sweeps})")),
        ("converged", _fmt(s.converged)),
        (f"{label} {x0}", _fmt(r.probability_x0)),
    ]
    unbounded = r.case.horizon is None
    if unbounded and s.evaluation_sweeps and s.evaluation_method == "accelerated":
        rows.append(("bound holds", "for success at some step, with no step count (the evaluation started from a "
                                    "certified warm start); a closed loop simulated for fewer steps than it needs "
                                    "may stay below it"))
    elif unbounded and s.evaluation_sweeps:
        rows.append(("bound holds within", f"{s.evaluation_sweeps} steps (the evaluation's sweeps: a closed loop "
                                           "simulated at least this long compares like with like)"))
    if r.bound.optimum is not None:
        rows.append(("abstraction's optimum", _fmt_optimum(r.bound.optimum, r.probability_x0)))
    return rows


def _fmt_optimum(o: OptimumReport, bound: float | None) -> str:
    """Where the best bound of this abstraction lies, beside the certified one."""
    where = []
    if o.lower is not None and o.upper is not None:
        gap = "" if bound is None else f"; the bound is within {o.upper - bound:.2g} of it"
        where.append(f"from x0 in [{o.lower:.6g}, {o.upper:.6g}]{gap}")
    elif o.lower is not None:
        where.append(f"from x0 at least {o.lower:.6g}")
    if o.largest_gap is not None:
        where.append(f"at most {o.largest_gap:.2g} above the bound at every state")
    text = ", ".join(where) if where else "not bounded"
    return f"{text} ({o.sweeps} sweeps)" + ("" if o.reason is None else f"; {o.reason}")


def _cell_rows(b: BoundReport) -> Rows:
    """The bound over cells, or a point start's sub-problem values over cells (labelled as its own)."""
    rows = []
    if b.value_stats is not None:
        rows.append(("bound over cells (from each cell)", _fmt_stats(b.value_stats)))
    sp = b.sub_problem
    if sp is not None and sp.value_stats is not None:
        steps = "unbounded" if sp.horizon is None else f"{sp.horizon} steps"
        rows.append(("sub-problem over cells", f"{_fmt_stats(sp.value_stats)}: from x1 with the DFA in "
                     f"{sp.dfa_initial_state!r}, {steps} (not bounds of the formula from a cell)"))
    return rows


def _cost_rows(c: CostReport) -> Rows:
    """Seconds per phase that ran, and the peak memory."""
    rows = [(f"time {f.name.replace('_', ' ')}", f"{value:.3f} s") for f in fields(c.timings_s)
            if (value := getattr(c.timings_s, f.name)) is not None]
    return [*rows, ("peak memory", f"{c.peak_memory_mb:.1f} MB")]


def _output_rows(r: RunReport) -> Rows:
    """The closed-loop simulation and the figures written."""
    rows = [("simulation", _fmt_simulation(r.simulation))]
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
    header = f"stochsynth run: {report.case.name}"
    return "\n".join([header, "-" * len(header)] + [f"  {k.ljust(width)}  {v}" for k, v in rows])

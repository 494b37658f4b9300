"""Reproduce the paper's case studies (section 7) and write a comparison table.

Usage::

    python benchmarks/reproduce.py [--out docs/reproduction.md] [--quick]

Runs the shipped cases through ``stochsynth.workflow`` and writes a markdown report with the
paper's numbers beside ours: delta matrices and eps_w, the multi-layer vs single-layer
comparison (sec. 7.1, 7.2), and Table 1 (sec. 7.3): grid only, waypoints only and heterogeneous
layers, from start states spread over X, for the paper's setting and for the shipped
(goal-directed) one, each bound confirmed by the closed loop; plus the cost of
``stochsynth run`` (heterogeneous vs grid only, side by side, fresh processes).
``--quick`` coarsens the grids and runs fewer simulations (a smoke test, not the paper's numbers).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from _stamp import stamp
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.controller import RefinedController
from stochsynth.model import Box
from stochsynth.similarity import quantify
from stochsynth.simulation import clopper_pearson_interval, simulate
from stochsynth.spec import scltl_to_dfa
from stochsynth.synthesis import GridLayers, SynthesisProblem, synthesize
from stochsynth.workflow import load_case, run_case

HERE = Path(__file__).resolve().parent

PAPER = {
    "car_park": {"delta": [[0, 0.168], [0, 0.0169]], "time_s": 34.4, "memory_mb": 243},
    "package_delivery": {"delta": [[0, 0.1586], [0, 0.0160]], "time_s": 50.0, "memory_mb": 340},
    "grid_only": {"delta": 0.1217, "time_s": 14.4, "memory_mb": 2706, "min_nonzero": 0.6846},
    "heterogeneous": {"delta": 0.1217, "eps_w": 2.6825, "time_s": 5.05, "memory_mb": 653, "min_nonzero": 0.7343},
    "waypoints_only": {"eps_w": 2.6825, "time_s": 0.3974, "memory_mb": 0.0268},
}

#: Start states outside the gridded box [-9, 5] x [-7, 3], spread over X = [-20, 5]^2.
STARTS = np.array([[-15.0, -15.0], [-19.0, 4.0], [3.0, -19.0], [-12.0, -5.0], [-5.0, -15.0], [-18.0, -8.0],
                   [0.0, -12.0], [-10.0, 3.0], [2.0, -10.0], [-8.0, -10.0], [-16.0, 0.0], [-13.0, -18.0]])
PAPER_BOX = Box([-9.0, -5.0], [5.0, 3.0])


def fmt_matrix(m) -> str:
    m = np.atleast_2d(np.asarray(m, dtype=float))
    return "[" + "; ".join(" ".join(f"{v:.4g}" for v in row) for row in m) + "]"


# -----------------------------------------------------------------------------------------------
# Sec. 7.1, 7.2: two homogeneous layers against each single layer
# -----------------------------------------------------------------------------------------------


def homogeneous(name: str, quick: bool) -> dict:
    """The paper's two layers against each single layer, on the paper's setting ``<name>_paper``."""
    case = load_case(f"{name}_paper")
    cells = (101, 101) if quick else case.grid.cells
    system, regions = case.system, case.regions
    dfa = scltl_to_dfa(case.formula, atoms=regions.atoms)
    inputs = InputGrid.from_box(system.inputs, case.grid.inputs)
    t0 = time.perf_counter()
    ab = build_abstraction(system, Grid(system.states, cells), inputs, kernel=case.grid.kernel)
    sim = quantify(system, ab.deviation, case.grid.eps)
    t_quant = time.perf_counter() - t0
    opts = dict(termination=case.synthesis.termination, progress=False)
    problem = SynthesisProblem(system, dfa, regions, grid=GridLayers(ab, sim))
    surrogate_ab = build_abstraction(system, Grid(system.states, case.grid.surrogate_cells), inputs,
                                     kernel=case.grid.kernel)
    t1 = time.perf_counter()
    surrogate = synthesize(problem, switching="surrogate", surrogate=surrogate_ab, **opts)
    t_surrogate = time.perf_counter() - t1
    t1 = time.perf_counter()
    optimal = synthesize(problem, **opts)
    t_optimal = time.perf_counter() - t1
    singles = [synthesize(SynthesisProblem(system, dfa, regions, grid=GridLayers(ab, quantify(system, ab.deviation, float(e)))),
                          **opts) for e in case.grid.eps]
    live = dfa.live_indices
    best_single = np.maximum.reduce([s.values.grid[0] for s in singles])[live]
    tol = 2 * case.synthesis.tolerance + max(s.stats.policy_gap for s in singles + [optimal])

    def share(result, strict):
        best = result.values.grid.max(axis=0)[live]
        return float(np.mean(best > best_single + 1e-9)) if strict else float(np.mean(best >= best_single - tol))

    q0 = dfa.initial_index
    return dict(
        name=name, cells=cells, eps=[float(e) for e in case.grid.eps], delta=sim.delta_matrix, paper=PAPER[name],
        time_surrogate=t_quant + t_surrogate, time_optimal=t_quant + t_optimal,
        sweeps=(surrogate.stats.sweeps, optimal.stats.sweeps),
        share_geq=(share(surrogate, False), share(optimal, False)), share_gt=(share(surrogate, True), share(optimal, True)),
        max_q0=[float(s.values.grid[0, q0].max()) for s in singles]
        + [float(surrogate.values.grid[:, q0].max()), float(optimal.values.grid[:, q0].max())],
        gap=float(optimal.stats.policy_gap), certified=optimal.certified and surrogate.certified,
        x0=None if case.x0 is None else ([float(v) for v in case.x0], float(optimal.probability(case.x0))),
    )


# -----------------------------------------------------------------------------------------------
# Today's best certificate of each homogeneous case, beside the paper's relation and the closed loop
# -----------------------------------------------------------------------------------------------

#: The shipped tight cases and the (eps, delta) relation each is compared with (the paper's or
#: SySCoRe's: eps = 0.075 on its own abstraction, the exact kernel).
BEST = {"car_park": "car_park_paper", "package_delivery": "package_delivery_paper",
        "package_delivery_syscore": {"relation": "lmi", "eps": [0.075], "kernel": "exact"}}


def _case_variant(name: str, grid: dict, quick: bool):
    import tomllib

    from stochsynth.workflow import parse_case, shipped_case_path

    data = tomllib.loads(shipped_case_path(name).read_text(encoding="utf-8"))
    data["grid"].update(grid)
    if quick:
        data["grid"]["cells"] = [max(20, c // 2) for c in data["grid"]["cells"]]
        data.get("simulate", {})["runs"] = 300
    return parse_case(data, source=f"{name} (variant)")


def best_certificates(quick: bool) -> list:
    rows = []
    for name, lmi in BEST.items():
        print(f"running {name} (default relation) ...", file=sys.stderr)
        t0 = time.perf_counter()
        tight = run_case(_case_variant(name, {}, quick), quiet=True)
        elapsed = time.perf_counter() - t0
        other = (_case_variant(lmi, {}, quick) if isinstance(lmi, str) else _case_variant(name, lmi, quick))
        paper = run_case(dataclasses.replace(other, simulate=None), quiet=True)
        rows.append(dict(name=name, tight=tight, paper=paper, time=elapsed,
                         compared=lmi if isinstance(lmi, str) else
                         f"{name} with " + ", ".join(f"{k} = {v}" for k, v in lmi.items() if k != "relation")))
    return rows


# -----------------------------------------------------------------------------------------------
# Sec. 7.3, Table 1
# -----------------------------------------------------------------------------------------------


def variant(label, base: str, *, grid=None, waypoints=None, quick=False):
    """A shipped case with some [grid] / [waypoints] fields replaced (``dataclasses.replace``)."""
    case = load_case(base)
    if grid is not None:
        case = dataclasses.replace(case, grid=dataclasses.replace(case.grid, **grid))
    if waypoints is not None:
        case = dataclasses.replace(case, waypoints=dataclasses.replace(case.waypoints, **waypoints))
    if quick and case.grid is not None:
        cells = tuple(max(20, c // 2) for c in case.grid.cells)
        case = dataclasses.replace(case, grid=dataclasses.replace(case.grid, cells=cells))
    return label, dataclasses.replace(case, simulate=None)


def table1_variants(quick: bool):
    paper_grid = dict(region=PAPER_BOX, cells=(318, 180))
    paper_wp = dict(sampler="uniform", tube="appendix_b", operator="subtractive")
    return [
        variant("DB grid only 568x563 (ours: Lemma A.1 delta)", "package_delivery_grid_only", quick=quick),
        variant("DB grid only, the paper's delta 0.1217 (an override above Lemma A.1's: sound)", "package_delivery_grid_only",
                grid=dict(delta=np.array([[0.1217]])), quick=quick),
        variant("DF waypoints only (paper: Alg. 1, App. B)", "package_delivery_waypoints_only", quick=quick),
        variant("DB+DF, paper's setting (box [-9,5]x[-5,3], Alg. 1, App. B, eq:Bel_PRM)",
                "package_delivery_heterogeneous_paper", grid=paper_grid, waypoints=paper_wp, quick=quick),
        variant("DB+DF, paper's box, goal-directed roadmap, covariance tube",
                "package_delivery_heterogeneous_paper", grid=paper_grid, quick=quick),
        variant("DB+DF, shipped (box to y = -7, goal roadmap, covariance tube)",
                "package_delivery_heterogeneous_paper", quick=quick),
        variant("DB+DF, shipped, uniform sampling (Alg. 1)", "package_delivery_heterogeneous_paper",
                waypoints=dict(sampler="uniform"), quick=quick),
        variant("DB+DF, shipped, 180 samples per round", "package_delivery_heterogeneous_paper",
                waypoints=dict(samples=180), quick=quick),
        variant("DB+DF, shipped, delta = 0 grid relation (the default: package_delivery_heterogeneous)",
                "package_delivery_heterogeneous", quick=quick),
    ]


def closed_loop(report, x0, runs: int, seed: int):
    """Monte-Carlo rate from ``x0`` until decided (at most 400 steps) and its 99% interval."""
    out = simulate(report.result.problem.system, RefinedController(report.result), x0, runs=runs, horizon=400,
                   rng=np.random.default_rng(seed))
    lo, hi = clopper_pearson_interval(out.successes, out.runs, level=0.99)
    return out.rate, lo, hi, out.undecided


def table1(quick: bool) -> list:
    rows = []
    grid_only_bounds = None
    runs = 300 if quick else 2000
    for label, case in table1_variants(quick):
        print(f"running {label} ...", file=sys.stderr)
        t0 = time.perf_counter()
        report = run_case(case, quiet=True)
        elapsed = time.perf_counter() - t0
        result = report.result
        bounds = np.array([result.probability(x) for x in STARTS])
        if grid_only_bounds is None:
            grid_only_bounds = bounds
        row = dict(label=label, report=report, time=elapsed, bounds=bounds, certified=report.certified,
                   reasons=report.not_certified_because)
        if result.problem.grid is not None:
            row["delta"] = float(result.problem.grid.delta[0, 0])
            row["box"] = result.problem.grid.grid.box
        if result.problem.roadmap is not None:
            rm = result.problem.roadmap
            row.update(eps_w=float(rm.eps_w), waypoints=rm.n_waypoints, edges=len(rm.edges), coverage=rm.coverage)
        row["ratio"] = np.divide(bounds, grid_only_bounds, out=np.full_like(bounds, np.nan), where=grid_only_bounds > 0)
        if result.problem.roadmap is not None and report.certified and ("shipped (box" in label or "delta = 0" in label):
            row["closed_loop"] = [closed_loop(report, x, runs, k) for k, x in enumerate(STARTS)]
        rows.append(row)
    return rows


# -----------------------------------------------------------------------------------------------
# Cost: stochsynth run, heterogeneous vs grid only, side by side in fresh processes
# -----------------------------------------------------------------------------------------------

_MEASURE = ("import resource, subprocess, sys, time; t = time.perf_counter(); "
            "r = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL); "
            "print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, r.returncode)")


def measure_run(case: str, repeat: int) -> dict:
    exe = str(Path(sys.executable).with_name("stochsynth"))
    times, peaks = [], []
    for _ in range(repeat):
        out = subprocess.run([sys.executable, "-c", _MEASURE, exe, "run", case, "--quiet"], capture_output=True,
                             text=True, check=True).stdout.split()
        if out[2] != "0":
            raise RuntimeError(f"stochsynth run {case} failed")
        times.append(float(out[0]))
        peaks.append(float(out[1]) / 1024.0)
    return dict(time=statistics.median(times), times=times, peak=statistics.median(peaks))


def cost(repeat: int) -> dict:
    out = {}
    for _ in range(repeat):  # interleaved: both cases see the same machine load
        for case in ("package_delivery_heterogeneous_paper", "package_delivery_grid_only"):
            m = measure_run(case, 1)
            entry = out.setdefault(case, dict(times=[], peaks=[]))
            entry["times"] += m["times"]
            entry["peaks"].append(m["peak"])
    for entry in out.values():
        entry["time"] = statistics.median(entry["times"])
        entry["peak"] = statistics.median(entry["peaks"])
    return out


# -----------------------------------------------------------------------------------------------
# Report
# -----------------------------------------------------------------------------------------------


def _stats(v) -> str:
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    if not v.size:
        return "n.a."
    return f"{v.min():.3f} / {np.median(v):.3f} / {v.max():.3f}"


def render_best(best) -> list[str]:
    lines = ["", "## Today's best certificate (the shipped cases, default relation)", ""]
    lines.append("Each shipped case names only its grid: the tool proves the delta = 0 relation with the gain it "
                 "chooses (docs/theory/reach_relation.md). Beside it the (eps, delta) relation of the paper (or "
                 "SySCoRe) on the same system, and the closed loop of the default controller (Monte Carlo, 99% "
                 "Clopper-Pearson).")
    lines.append("")
    lines.append("| case | bound at x0 | relation, gain | (eps, delta) relation's bound at x0 | closed loop | "
                 "bound <= upper end | time (s) |")
    lines.append("|---|---|---|---|---|---|---|")
    for b in best:
        t, p = b["tight"], b["paper"]
        s = t.simulation
        gain = "given" if t.grid.gain_choice is None else t.grid.gain_choice.split(" (")[0]
        loop = "n.a." if s is None else f"{s.rate:.4f} [{s.ci_low:.4f}, {s.ci_high:.4f}] in {s.horizon} steps"
        ok = "n.a." if s is None else ("yes" if t.probability_x0 <= s.ci_high else "NO")
        lines.append(f"| {b['name']} | {t.probability_x0:.4f}{'' if t.certified else ' (not certified)'} | "
                     f"{t.grid.relation_used}, {gain} | {p.probability_x0:.4f} ({b['compared']}) | {loop} | {ok} | "
                     f"{b['time']:.1f} |")
    return lines


def render(homog, rows, costs, quick, best=()) -> str:
    lines = ["# Reproduction of the paper's case studies", ""]
    lines.append(stamp("reproduce.py" + (" --quick" if quick else ""))
                 + (" Coarse grids: not the paper's numbers." if quick else ""))
    lines.append("Every bound below is the certified one (the stored policy's own evaluation) unless the row "
                 "says *not certified*; the paper's times are MATLAB on a 16-thread i7-13700K.")
    lines += ["", "## Homogeneous layers (sec. 7.1 car park, sec. 7.2 package delivery A)", ""]
    lines.append("| case | grid | eps | delta (paper) | delta (ours) | two layers >= best single layer, surrogate / optimal | "
                 "strictly higher, surrogate / optimal | max bound at q0: single 1 / single 2 / surrogate / optimal | "
                 "time surrogate / optimal (s) | paper time (s) |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    for h in homog:
        lines.append(
            f"| {h['name']} | {h['cells'][0]}x{h['cells'][1]} | {h['eps']} | {fmt_matrix(h['paper']['delta'])} | "
            f"{fmt_matrix(h['delta'])} | {100 * h['share_geq'][0]:.2f}% / {100 * h['share_geq'][1]:.2f}% | "
            f"{100 * h['share_gt'][0]:.2f}% / {100 * h['share_gt'][1]:.2f}% | "
            + " / ".join(f"{v:.4f}" for v in h["max_q0"])
            + f" | {h['time_surrogate']:.1f} / {h['time_optimal']:.1f} | {h['paper']['time_s']} |")
    lines.append("")
    lines.append("Shares are over all (cell, live DFA state) pairs (accepting and trap rows are equal by "
                 "construction and left out), up to the iterations' tolerance and policy gap. With optimal "
                 "switching the two-layer bound is at least each single layer's (a theorem, asserted in "
                 "tests/test_paper_cases.py); the paper observed the same with surrogate switching.")
    for h in homog:
        if h["x0"]:
            lines.append(f"- {h['name']}: bound at x0 = {h['x0'][0]}: {h['x0'][1]:.4f}; sweeps surrogate/optimal "
                         f"{h['sweeps'][0]}/{h['sweeps'][1]}; largest gap fixed point - stored policy {h['gap']:.1e}; "
                         f"certified: {h['certified']}.")
    if best:
        lines += render_best(best)
    lines += ["", "## Enlarged package delivery (sec. 7.3, Table 1)", ""]
    lines.append(f"Bounds at {len(STARTS)} start states outside the gridded box, spread over X = [-20, 5]^2: "
                 + ", ".join(f"({x:g}, {y:g})" for x, y in STARTS) + ". Ratio: bound / grid-only bound at the same start.")
    lines.append("")
    lines.append("| approach | certified | delta | eps_w | waypoints / edges | coverage | "
                 "bound at the starts: min / median / max | "
                 "ratio to grid only: min / median / max | time (s) |")
    lines.append("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        wp = f"{r['waypoints']} / {r['edges']}" if "waypoints" in r else "n.a."
        cov = f"{100 * r['coverage']:.0f}%" if "coverage" in r and np.isfinite(r["coverage"]) else "n.a."
        eps_w = f"{r['eps_w']:.4f}" if "eps_w" in r else "n.a."
        delta = f"{r['delta']:.4f}" if "delta" in r else "n.a."
        lines.append(f"| {r['label']} | {'yes' if r['certified'] else 'no'} | {delta} | {eps_w} | {wp} | {cov} | "
                     f"{_stats(r['bounds'])} | {_stats(r['ratio'])} | {r['time']:.2f} |")
    lines.append("")
    lines.append("The paper's Table 1 (min nonzero bound over the state space): grid only 0.6846, heterogeneous "
                 "0.7343, waypoints only 0, with delta = 0.1217 for the grid layer. Lemma A.1 gives 0.0355 for "
                 "that layer (docs/notes/method.md section 4); with 0.1217 subtracted at every step no cell keeps a positive "
                 "bound for phi_PD (second row), so the paper's bounds match a per-step delta of the size "
                 "Lemma A.1 gives. In the paper's box the path from P1 to P3 must pass below P4 through a "
                 "1-unit strip at the grid's edge (leaving the grid is failure), which caps every bound at "
                 "about 0.52; the shipped case extends the box to y = -7 at the same cell size.")
    for r in rows:
        if r["reasons"]:
            lines.append(f"- {r['label']}: not certified because " + "; ".join(r["reasons"]) + ".")
    for shipped in (r for r in rows if "closed_loop" in r):
        lines += ["", f"### {shipped['label']}: the bound against the closed loop", ""]
        lines.append("Refined heterogeneous controller, Monte Carlo until decided (at most 400 steps), 99% "
                     "Clopper-Pearson interval.")
        lines.append("")
        lines.append("| start | certified bound | grid-only bound | closed-loop rate | 99% interval | bound <= upper end |")
        lines.append("|---|---|---|---|---|---|")
        grid_only = rows[0]["bounds"]
        for x, b, g, (rate, lo, hi, _undecided) in zip(STARTS, shipped["bounds"], grid_only, shipped["closed_loop"]):
            lines.append(f"| ({x[0]:g}, {x[1]:g}) | {b:.4f} | {g:.4f} | {rate:.4f} | [{lo:.4f}, {hi:.4f}] | "
                         f"{'yes' if b <= hi else 'NO'} |")
    if costs:
        het, grid = costs["package_delivery_heterogeneous_paper"], costs["package_delivery_grid_only"]
        lines += ["", "### Cost of `stochsynth run` (median of fresh processes, interleaved)", ""]
        lines.append("| case | wall time (s) | peak memory (MB) |")
        lines.append("|---|---|---|")
        lines.append(f"| package_delivery_heterogeneous_paper | {het['time']:.2f} | {het['peak']:.0f} |")
        lines.append(f"| package_delivery_grid_only | {grid['time']:.2f} | {grid['peak']:.0f} |")
        lines.append(f"| ratio | {het['time'] / grid['time']:.2f} | {het['peak'] / grid['peak']:.2f} |")
        lines.append("")
        lines.append("Both include the Python start-up and imports (about 1.5 s and 110 MB of the totals) and a "
                     "1000-run simulation; the paper: heterogeneous 5.05 s and 653 MB, grid only 14.4 s and 2706 MB.")
    lines += ["", field_section()]
    return "\n".join(lines) + "\n"


def field_section() -> str:
    """The field-benchmark section, with the table of the last ``benchmarks/field.py`` run."""
    import json

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from field import DEFAULT_JSON, reproduction_section

    return reproduction_section(json.loads(DEFAULT_JSON.read_text(encoding="utf-8")) if DEFAULT_JSON.exists() else None)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/reproduction.md")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeat", type=int, default=3, help="fresh-process runs for the cost table")
    args = parser.parse_args(argv)
    homog = [homogeneous(n, args.quick) for n in ("car_park", "package_delivery")]
    best = best_certificates(args.quick)
    rows = table1(args.quick)
    costs = None if args.quick else cost(args.repeat)
    text = render(homog, rows, costs, args.quick, best)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

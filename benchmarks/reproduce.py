"""Reproduce the paper's case studies (section 7) and write a comparison table.

Usage::

    python benchmarks/reproduce.py [--out docs/reproduction.md] [--quick]

Runs the shipped cases through the library and writes a markdown report with the paper's
numbers beside ours: delta matrices, eps_w, the multi-layer vs single-layer comparison,
grid-only vs heterogeneous bounds, times and memory.  Where our computed delta differs from
the paper's (the 0.18-precision grid layer of sec. 7.3: 0.1217 in the paper, Lemma A.1 gives
0.0355, notes section 4) both are run: ours, and the paper's value given as an override.
``--quick`` coarsens the grids (for a smoke test; the numbers are then not the paper's).
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import stochsynth as ss
from stochsynth.cli.casefile import load_case
from stochsynth.cli.pipeline import _surrogate_abstraction, stage_abstraction

PAPER = {
    "car_park": {"delta": [[0, 0.168], [0, 0.0169]], "time_s": 34.4, "memory_mb": 243},
    "package_delivery": {"delta": [[0, 0.1586], [0, 0.0160]], "time_s": 50.0, "memory_mb": 340},
    "grid_only": {"delta": 0.1217, "time_s": 14.4, "memory_mb": 2706, "min_nonzero": 0.6846},
    "heterogeneous": {"delta": 0.1217, "eps_w": 2.6825, "time_s": 5.05, "memory_mb": 653, "min_nonzero": 0.7343},
    "heterogeneous_180": {"delta": 0.1217, "eps_w": 2.6825, "time_s": 9.64, "memory_mb": 653,
                          "min_nonzero": "not reported"},
    "waypoints_only": {"eps_w": 2.6825, "time_s": 0.3974, "memory_mb": 0.0268},
}


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def fmt_matrix(m) -> str:
    m = np.atleast_2d(np.asarray(m, dtype=float))
    return "[" + "; ".join(" ".join(f"{v:.4g}" for v in row) for row in m) + "]"


def coarsen(case, quick: bool):
    if not quick or case.grid is None:
        return case
    cells = tuple(max(10, c // 2) for c in case.grid.cells)
    return replace(case, grid=replace(case.grid, cells=cells))


def homogeneous(name: str, quick: bool) -> dict:
    """Two layers (optimal and surrogate switching) against each single layer (sec. 7.1, 7.2)."""
    case = coarsen(load_case(name), quick)
    t0 = time.perf_counter()
    abstraction = stage_abstraction(case)
    sim = ss.quantify(case.system, abstraction.deviation, case.grid.eps)
    dfa = ss.scltl_to_dfa(case.formula, atoms=case.regions.atoms)
    t_quant = time.perf_counter() - t0
    kw = dict(progress=False, tolerance=case.synthesis.tolerance, max_iterations=case.synthesis.max_iterations)
    t1 = time.perf_counter()
    surrogate = ss.synthesize(abstraction, dfa, case.regions, eps=sim.eps, delta=sim.delta, D=sim.D,
                              switching="surrogate", surrogate=_surrogate_abstraction(case), **kw)
    t_surrogate = time.perf_counter() - t1
    t1 = time.perf_counter()
    optimal = ss.synthesize(abstraction, dfa, case.regions, eps=sim.eps, delta=sim.delta, D=sim.D, **kw)
    t_optimal = time.perf_counter() - t1
    delta = np.asarray(sim.delta)
    singles = [
        ss.synthesize(abstraction, dfa, case.regions, eps=e, delta=delta[i, i], D=sim.D, **kw)
        for i, e in enumerate(np.asarray(sim.eps))
    ]
    best_single = np.maximum.reduce([s.certified_values[0] for s in singles])
    live = ~(np.asarray(dfa.accepting_mask) | np.asarray(dfa.trap_mask))

    def share(result, strict):
        best = result.certified_values.max(axis=0)[live]
        ref = best_single[live]
        return float(np.mean(best > ref + 1e-9)) if strict else float(np.mean(best >= ref - 1e-9))

    q0 = dfa.initial_index
    return dict(
        name=name, cells=case.grid.cells, eps=[float(e) for e in np.asarray(sim.eps)], delta=delta,
        paper=PAPER[name], time_quant=t_quant, time_surrogate=t_quant + t_surrogate,
        time_optimal=t_quant + t_optimal, sweeps=(surrogate.iterations, optimal.iterations),
        share_geq_surrogate=share(surrogate, False), share_geq_optimal=share(optimal, False),
        share_gt_optimal=share(optimal, True), share_gt_surrogate=share(surrogate, True),
        max_q0=(float(singles[0].certified_values[0, q0].max()), float(singles[1].certified_values[0, q0].max()),
                float(surrogate.certified_values[:, q0].max()), float(optimal.certified_values[:, q0].max())),
        policy_gap=float(np.max(optimal.values - optimal.certified_values)),
        x0=None if case.x0 is None else ([float(v) for v in case.x0], float(optimal.probability(case.x0))),
    )


def enlarged(name: str, *, delta_override, waypoint_samples=None, quick=False) -> dict:
    """Sec. 7.3 cases: grid only, heterogeneous, waypoints only."""
    case = coarsen(load_case(name), quick)
    if waypoint_samples is not None:
        case = replace(case, waypoints=replace(case.waypoints, samples=waypoint_samples))
    dfa = ss.scltl_to_dfa(case.formula, atoms=case.regions.atoms)
    q0 = dfa.initial_index
    t0 = time.perf_counter()
    out = dict(name=name, delta_override=delta_override)
    abstraction = roadmap = None
    if case.grid is not None:
        abstraction = stage_abstraction(case)
        if delta_override is None:
            sim = ss.quantify(case.system, abstraction.deviation, case.grid.eps)
            delta, D = sim.delta, sim.D
        else:
            delta, D = np.array([[delta_override]]), None
        out["delta"] = float(np.asarray(delta).ravel()[0])
    if case.waypoints is not None:
        wp = case.waypoints
        eps_w = ss.waypoint_precision(case.system, wp.K, wp.delta)
        roadmap = ss.build_roadmap(case.system, case.regions, dfa, eps_w=eps_w, K=wp.K, samples=wp.samples,
                                   steps=wp.steps, delta_w=wp.delta, rng=np.random.default_rng(wp.seed),
                                   max_rounds=wp.max_rounds, require_strongly_connected=wp.max_rounds > 1)
        out.update(eps_w=eps_w, waypoints=roadmap.n_waypoints, edges=len(roadmap.edges),
                   connected=roadmap.strongly_connected, rounds=roadmap.rounds)
    kw = dict(progress=False, tolerance=case.synthesis.tolerance, max_iterations=case.synthesis.max_iterations)
    if abstraction is not None and roadmap is not None:
        res = ss.synthesize_heterogeneous(abstraction, roadmap, dfa, case.regions, eps=case.grid.eps,
                                          delta=delta, D=D, operator=case.waypoints.operator, **kw)
        grid_vals = res.grid.certified_values[0, q0]
        wp_vals = np.asarray(res.waypoint.values[q0])
        out["iterations"] = res.iterations
    elif abstraction is not None:
        res = ss.synthesize(abstraction, dfa, case.regions, eps=case.grid.eps, delta=delta, D=D, **kw)
        grid_vals, wp_vals = res.certified_values[0, q0], np.zeros(0)
        out["iterations"] = res.iterations
    else:
        res = ss.waypoint_value_iteration(roadmap, dfa, operator=case.waypoints.operator)
        grid_vals, wp_vals = np.zeros(0), np.asarray(res.values[q0])
        out["iterations"] = res.iterations
    out["time"] = time.perf_counter() - t0
    allv = np.concatenate([grid_vals, wp_vals])
    nz = allv[allv > 0]
    out.update(max=float(allv.max(initial=0.0)), min_nonzero=float(nz.min()) if nz.size else None,
               grid_max=float(grid_vals.max(initial=0.0)), waypoint_max=float(wp_vals.max(initial=0.0)),
               waypoints_nonzero=int(np.sum(wp_vals > 0)))
    return out


def machine() -> str:
    """One line from :func:`benchmarks.run.machine_description` (the same facts as the benchmarks)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from run import machine_description

    m = machine_description(dict(os.environ))
    return (f"{m['cpu']}, {m['cores']} cores, {m['ram_gb']:.1f} GB RAM, Python {m['python']}, "
            f"numpy {m['numpy']}, scipy {m['scipy']}, BLAS threads {m['blas_threads']}")


def render(homog, enl, quick) -> str:
    lines = ["# Reproduction of the paper's case studies", ""]
    lines.append(f"Machine: {machine()}. Generated by `python benchmarks/reproduce.py`"
                 + (" --quick (coarse grids: not the paper's numbers)." if quick else "."))
    lines.append("Times are wall-clock seconds of abstraction + quantification + synthesis in one process "
                 "(see `benchmarks/results/benchmarks.md` for medians and peak memory per case); "
                 "the paper's are MATLAB on an i7-13700K.")
    lines += ["", "## Homogeneous layers (sec. 7.1 car park, sec. 7.2 package delivery A)", ""]
    lines.append("| case | grid | eps | delta (paper) | delta (ours) | two-layer >= best single layer: surrogate / optimal | strictly higher: surrogate / optimal | max bound at q0: single 1 / single 2 / surrogate / optimal | time surrogate / optimal (s) | paper time (s) |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    for h in homog:
        lines.append(
            f"| {h['name']} | {h['cells'][0]}x{h['cells'][1]} | {h['eps']} | {fmt_matrix(h['paper']['delta'])} | "
            f"{fmt_matrix(h['delta'])} | {100 * h['share_geq_surrogate']:.2f}% / {100 * h['share_geq_optimal']:.2f}% | "
            f"{100 * h['share_gt_surrogate']:.2f}% / {100 * h['share_gt_optimal']:.2f}% | "
            + " / ".join(f"{v:.4f}" for v in h["max_q0"])
            + f" | {h['time_surrogate']:.1f} / {h['time_optimal']:.1f} | {h['paper']['time_s']} |"
        )
    lines.append("")
    lines.append("Shares are over all (cell, live DFA state) pairs of the certified bound (the stored "
                 "policy's own evaluation). With optimal switching the two-layer bound is at least each "
                 "single-layer bound everywhere (a theorem; tests/test_paper_cases.py asserts it); the paper "
                 "observed the same with surrogate switching.")
    for h in homog:
        if h["x0"]:
            lines.append(f"- {h['name']}: bound at x0 = {h['x0'][0]}: {h['x0'][1]:.4f}; sweeps surrogate/optimal "
                         f"{h['sweeps'][0]}/{h['sweeps'][1]}; largest gap fixed point - stored policy "
                         f"{h['policy_gap']:.1e}.")
    lines += ["", "## Enlarged package delivery (sec. 7.3, Table 1)", ""]
    lines.append("| approach | delta | eps_w | waypoints / edges | max bound (q0) | min nonzero bound (q0) | paper min nonzero | time (s) | paper time (s) |")
    lines.append("|---|---|---|---|---|---|---|---|---|")
    for e in enl:
        paper = PAPER[e["label_key"]]
        wp = f"{e['waypoints']} / {e['edges']} ({e['rounds']} rounds)" if "waypoints" in e else "n.a."
        eps_w = f"{e['eps_w']:.4f}" if "eps_w" in e else "n.a."
        delta = "n.a." if "delta" not in e else f"{e['delta']:.4f}" + (" (paper's, override)" if e["delta_override"] else " (ours)")
        mn = "none (0 everywhere)" if e["min_nonzero"] is None else f"{e['min_nonzero']:.4g}"
        lines.append(f"| {e['label']} | {delta} | {eps_w} | {wp} | {e['max']:.4f} | {mn} | "
                     f"{paper.get('min_nonzero', 0 if e['label_key'] == 'waypoints_only' else 'n.a.')} | {e['time']:.2f} | {paper['time_s']} |")
    lines.append("")
    lines.append("The paper's 0.1217 for the 0.18-precision layer is not reproduced by Lemma A.1 (ours: "
                 "0.0355 with the tensor kernel's full-cell deviation, notes section 4), so the grid rows are "
                 "run twice: with our delta and with the paper's as an override. The roadmap follows Alg. 1: "
                 "48 (or 180) waypoints per round, resampled until the graph is strongly connected, at most "
                 "10 rounds (it never is here: the ellipsoids are larger than the regions). Uniformly sampled "
                 "waypoints seldom fit (radius 2.68, one letter) inside the gridded box [-9,5]x[-5,3], which a "
                 "switch into the grid needs; the count of waypoints with a nonzero bound is given below.")
    lines.append("")
    lines.append("With the paper's 0.1217 subtracted at every step (eq:Bell-orig) no cell keeps a positive bound "
                 "for phi_PD, which needs several steps; the paper's Table 1 bounds (0.68 and 0.73) are in line "
                 "with a per-step delta of the size Lemma A.1 gives here, not with 0.1217.")
    for e in enl:
        if "waypoints" in e:
            lines.append(f"- {e['label']}: {e['waypoints_nonzero']} waypoints with a nonzero bound at q0; graph "
                         f"strongly connected: {e['connected']}.")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/reproduction.md")
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    homog = [homogeneous(n, args.quick) for n in ("car_park", "package_delivery")]
    runs = [
        ("DB (grid only), our delta", "grid_only", "package_delivery_grid_only", None, None),
        ("DB (grid only), paper's delta", "grid_only", "package_delivery_grid_only", 0.1217, None),
        ("DF (waypoints only)", "waypoints_only", "package_delivery_waypoints_only", None, None),
        ("DB+DF, 48 waypoints, our delta", "heterogeneous", "package_delivery_heterogeneous", None, None),
        ("DB+DF, 48 waypoints, paper's delta", "heterogeneous", "package_delivery_heterogeneous", 0.1217, None),
        ("DB+DF, 180 waypoints, our delta", "heterogeneous_180", "package_delivery_heterogeneous", None, 180),
    ]
    enl = []
    for label, key, case_name, override, samples in runs:
        print(f"running {label} ...", file=sys.stderr)
        res = enlarged(case_name, delta_override=override, waypoint_samples=samples, quick=args.quick)
        res.update(label=label, label_key=key)
        enl.append(res)
    text = render(homog, enl, args.quick)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text, encoding="utf-8")
    print(text)
    print(f"peak memory of the whole run: {peak_mb():.0f} MB", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

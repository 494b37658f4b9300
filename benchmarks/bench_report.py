"""Markdown table and scaling plot of the benchmark results (see ``run.py``)."""

from __future__ import annotations

import time
from pathlib import Path

from _stamp import stamp

__all__ = ["write_markdown", "write_plot"]

PHASES = ("abstraction", "quantification", "roadmap", "labelling", "surrogate", "sweeps", "policy",
          "policy_evaluation")


def _fmt(v, digits=2, unit=""):
    if v is None:
        return "-"
    return f"{v:.{digits}f}{unit}"


def _met(value, target):
    if target is None:
        return "-"
    return "yes" if value <= target else "**no**"


def _machine_lines(results) -> list:
    m = results["machine"]
    return [
        f"Machine: {m['cpu']}, {m['cores']} cores, {m['ram_gb']:.1f} GB RAM; Python {m['python']}, "
        f"numpy {m['numpy']}, scipy {m['scipy']}, BLAS {m['blas']} (threads: {m['blas_threads']}).",
        f"Load average at start {tuple(round(x, 2) for x in m['load_average_start'])}, at end "
        f"{tuple(round(x, 2) for x in m.get('load_average_end', (0, 0, 0)))} (the machine is shared: timings are noisy).",
        f"{results['repeat']} run(s) per case, each in a fresh subprocess; time = whole pipeline "
        "(abstraction + quantification + roadmap + synthesis) without imports; memory = peak RSS "
        "(`ru_maxrss`) of that subprocess, including the interpreter and libraries.",
        "Paper: MATLAB on an i7-13700K (16 threads).",
    ]


def _case_table(results) -> list:
    from cases import CASES, PAPER

    lines = ["| case | ours: median [min, max] s | paper s | target s | met | peak MB | after imports MB "
             "| paper MB | target MB | met | sweeps | import s |", "|" + "---|" * 12]
    for name, r in results["cases"].items():
        if "error" in r:
            lines.append(f"| {name} | FAILED | | | | | | | | | | |")
            continue
        p = PAPER[name]
        lines.append(
            f"| {name} | {r['time_median_s']:.2f} [{r['time_min_s']:.2f}, {r['time_max_s']:.2f}] "
            f"| {_fmt(p['time_s'])} | {_fmt(p['target_s'], 1)} | {_met(r['time_median_s'], p['target_s'])} "
            f"| {r['peak_mb_max']:.0f} | {r['rss_after_import_mb']:.0f} | {_fmt(p['memory_mb'], 0)} "
            f"| {_fmt(p['target_mb'], 0)} | {_met(r['peak_mb_max'], p['target_mb'])} | {r['info'].get('sweeps')} "
            f"| {r['import_s_median']:.2f} |")
    lines.append("")
    lines += [f"* `{name}`: {CASES[name][1]}" for name in results["cases"]]
    return lines


def _phase_table(results) -> list:
    lines = ["| case | " + " | ".join(PHASES) + " | synthesis (total) |", "|" + "---|" * (len(PHASES) + 2)]
    for name, r in results["cases"].items():
        if "error" in r:
            continue
        ph = r["phases_median_s"]
        cells = " | ".join(_fmt(ph.get(k), 3) for k in PHASES)
        lines.append(f"| {name} | {cells} | {_fmt(ph.get('synthesis'), 3)} |")
    lines.append("")
    lines.append("`sweeps` excludes the final (policy-extracting) sweep, booked as `policy`; "
                 "`policy_evaluation` is the evaluation of the stored stationary policy inside `synthesize`.")
    return lines


def _info_lines(results) -> list:
    lines = ["| case | cells | inputs | layers | delta | bound max | bound min nonzero | bound at x0 |",
             "|" + "---|" * 8]
    for name, r in results["cases"].items():
        if "error" in r:
            continue
        i = r["info"]
        delta = [[round(v, 4) for v in row] for row in i.get("delta", [])]
        extra = f", {i['waypoints']} waypoints / {i['edges']} edges" if "waypoints" in i else ""
        lines.append(f"| {name} | {i['cells']}{extra} | {i['inputs']} | {i['layers']} | {delta} | "
                     f"{_fmt(i.get('bound_max'), 4)} | {_fmt(i.get('bound_min_nonzero'), 4)} | {_fmt(i.get('bound_x0'), 4)} |")
    return lines


def _profile_lines(results) -> list:
    lines = []
    for name, r in results["cases"].items():
        prof = r.get("profile")
        if not prof:
            continue
        lines.append(f"**{name}** (profiled run {r.get('profiled_time_s', 0):.2f} s)")
        lines.append("")
        lines.append("| function | calls | own s | cumulative s |")
        lines.append("|---|---|---|---|")
        lines += [f"| `{p['function']}` | {p['calls']} | {p['tottime']:.3f} | {p['cumtime']:.3f} |" for p in prof]
        lines.append("")
    return lines


def _baseline_lines(results) -> list:
    lines = ["| grid | nnz (MB) | | build s | sweeps | per sweep ms | total s | ratio build | ratio per sweep | "
             "ratio total | max abs diff |",
             "|" + "---|" * 11]
    for r in results["baseline"]:
        if "error" in r:
            lines.append(f"| {r['cells_axis']}^2 | FAILED | | | | | | | | | |")
            continue
        b = r["baseline"]
        n = r["cells_axis"]
        lines.append(f"| {n}x{n} | {b['nnz']} ({b['matrix_mb']:.0f}) | naive | {b['build_s']:.2f} | {b['sweeps']} "
                     f"| {1e3 * b['per_sweep_s']:.2f} | {b['total_s']:.2f} | 1 | 1 | 1 | - |")
        for k in ("exact", "tensor"):
            e = r[k]
            q = r["ratios"]
            lines.append(f"| | | stochsynth {k} | {e['build_s']:.4f} | {e['sweeps']} | {1e3 * e['per_sweep_s']:.2f} "
                         f"| {e['total_s']:.3f} | {q['build_' + k]:.0f}x | {q['per_sweep_' + k]:.1f}x "
                         f"| {q['total_' + k]:.1f}x | {e['max_abs_diff_to_baseline']:.1e} |")
    return lines


def _scaling_lines(results) -> list:
    lines = ["| dim | cells | cells per axis | noise half-width L (cells) | per sweep ms | build s | peak MB | estimate MB |",
             "|" + "---|" * 8]
    notes = []
    for dim, s in results["scaling"].items():
        for p in s["points"]:
            lines.append(f"| {dim} | {p['cells']} | {p['n_axis']} | {p['halfwidth'][0]} | {1e3 * p['per_sweep_s']:.2f} "
                         f"| {p['build_s']:.3f} | {p['peak_mb']:.0f} | {p['estimate_mb']:.0f} |")
        for k in s["skipped"]:
            notes.append(f"* {dim}-D, {k['cells']} cells: skipped, {k['reason']}")
        e = s["exponent"]
        if e:
            tail = "-" if e["exponent_from_1e5"] is None else f"{e['exponent_from_1e5']:.2f}"
            notes.append(f"* {dim}-D: time per sweep ~ N^{e['exponent']:.2f} (log-log least squares over all sizes; "
                         f"from 1e5 cells on: N^{tail})")
    return lines + [""] + notes


def write_markdown(results, path: Path) -> Path:
    """Write the benchmark report as markdown."""
    out = [f"# stochsynth benchmarks ({time.strftime('%Y-%m-%d %H:%M')})", "", stamp("run.py"), ""]
    out += _machine_lines(results) + [""]
    if results.get("targets"):
        out += ["## Targets (issue 25)", "", *results["targets"], ""]
    out += ["## Paper cases: ours vs the paper", ""] + _case_table(results) + [""]
    out += ["### Per phase (median seconds)", ""] + _phase_table(results) + [""]
    out += ["### Results of the runs", ""] + _info_lines(results) + [""]
    if any(r.get("profile") for r in results["cases"].values()):
        out += ["### Hot path (cProfile, one run per case, top functions by own time)", ""] + _profile_lines(results)
    out += ["## Baseline: naive scipy.sparse value iteration (car park, eps = delta = 0)", "",
            "Rows computed cell by cell from `scipy.stats.norm.cdf` (window +-L cells, tail 1e-12 per axis), one "
            "CSR matrix per input, one sparse mat-vec per input per sweep.  Values asserted equal to "
            "`synthesize(kernel='exact', eps=0, delta=0)` to 1e-6 (same kernel, same operator); the tensor "
            "kernel (the fast path, its own transition probabilities) is timed at the same size.  Ratios are "
            "baseline time / stochsynth time.", ""]
    out += _baseline_lines(results) + [""]
    out += ["## Scaling: time per sweep against the number of cells", "",
            "`F p` on [-5,5]^d, A = 0.9 I, B = 0.5 I, Bw = 0.5 I, 3 inputs per axis, tensor kernel, one layer, "
            "eps = 0; median over 3-5 sweeps after a warm-up.  The noise is fixed in state units, so the blur "
            "window (2L+1 cells per axis) grows with the resolution.", ""]
    out += _scaling_lines(results) + ["", "![scaling](scaling.png)", ""]
    if "storm" in results:
        out += ["## Storm on the same product MDP", "",
                f"`bench_storm.py`, written to `storm.md` beside this file: {results['storm']}.", ""]
    out.append(f"Total benchmark wall time: {results.get('wall_s', 0):.0f} s.")
    path.write_text("\n".join(out) + "\n")
    return path


def write_plot(results, path: Path) -> Path | None:
    """Log-log plot of time per sweep against cells, with the fitted power laws."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for dim, s in results["scaling"].items():
        pts = s["points"]
        if not pts:
            continue
        N = np.array([p["cells"] for p in pts], dtype=float)
        t = np.array([p["per_sweep_s"] for p in pts])
        line, = ax.loglog(N, t, "o-", label=f"{dim}-D")
        e = s["exponent"]
        if e:
            ax.loglog(N, np.exp(e["log_prefactor"]) * N ** e["exponent"], "--", color=line.get_color(),
                      label=f"{dim}-D fit: N^{e['exponent']:.2f}")
    ax.set_xlabel("cells N")
    ax.set_ylabel("time per sweep (s)")
    ax.set_title("stochsynth: one robust Bellman sweep (tensor kernel)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path

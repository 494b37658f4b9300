"""Benchmark of the transition kernels with correlated noise, old (f94aa4e) against new.

Usage::

    python benchmarks/bench_kernels.py [--repeats 3] [--old-commit f94aa4e] [--skip-old]
                                       [--out benchmarks/results/kernels.json]
    python benchmarks/bench_kernels.py --corr3d [--repeats 5] [--before-commit 1a0a400]
                                       [--out benchmarks/results/corr3d.md]

Every build runs in a fresh interpreter (median of ``--repeats`` builds in it, peak RSS of the
process); the old code is taken from ``git archive <old-commit>`` and run in its own
interpreter.  The CDF micro-benchmark times both CDFs in one process on the same points.

``--corr3d`` (issue 25): the exact kernel of a 3-D system with a full 3 x 3 noise factor and
2 x 4 inputs, before (``--before-commit``, its CDF budget lifted) and after, one build per fresh
interpreter, the two alternating ``--repeats`` times (medians; the same load on both); a stamped
table and its JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COV2 = [[0.25, 0.15], [0.15, 0.36]]  # sigma 0.5 / 0.6, rho 0.5
COV3 = [[0.09, 0.03, 0.02], [0.03, 0.16, -0.04], [0.02, -0.04, 0.1]]

CASES = {
    # name: (dimension, cells per axis, input counts per axis, kernel, covariance)
    "exact-2d-14": (2, 14, 3, "exact", COV2),
    "exact-2d-24": (2, 24, 3, "exact", COV2),
    "exact-2d-42": (2, 42, 3, "exact", COV2),  # the largest grid whose rows fit EXACT_SPARSE_BUDGET
    "tensor-2d-200": (2, 200, 3, "tensor", COV2),
    "exact-3d-8": (3, 8, 2, "exact", COV3),
    "tensor-3d-24": (3, 24, 2, "tensor", COV3),
}

#: Cases the old code refuses for its CDF budget that are also timed with the budget lifted.
UNBUDGETED_OLD = ("exact-2d-24",)

_WORKER = r"""
import json, resource, sys, time
import numpy as np
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.model._system import LinearStochasticSystem
dim, n, counts, kernel, cov, repeats, raise_budget = json.loads(sys.argv[1])
if raise_budget:  # the old code's CDF budget, lifted to time what it refuses
    import stochsynth.layers.abstraction as old
    old.EXACT_BIVARIATE_BUDGET = 10**12
box = ([-5.0] * dim, [5.0] * dim) if dim == 2 else ([-2.0] * dim, [2.0] * dim)
system = LinearStochasticSystem(0.9 * np.eye(dim), 0.5 * np.eye(dim), noise_cov=np.array(cov),
                                states=box, inputs=([-1.0] * dim, [1.0] * dim))
grid, inputs = Grid(system.states, (n,) * dim), InputGrid.from_box(system.inputs, counts)
times = []
try:
    for _ in range(repeats):
        t = time.perf_counter()
        ab = build_abstraction(system, grid, inputs, kernel=kernel)
        times.append(time.perf_counter() - t)
except Exception as exc:  # the old code refuses some cases
    print(json.dumps({"refused": f"{type(exc).__name__}: {exc}"}))
    sys.exit(0)
window = int(np.prod([2 * L + 1 for L in ab.halfwidth]))
W = np.random.default_rng(0).uniform(size=grid.n_cells)
t = time.perf_counter()
ab.max_expectation(W)
sweep = time.perf_counter() - t
print(json.dumps({"build_s": float(np.median(times)), "builds": times, "cells": grid.n_cells,
                  "inputs": inputs.n_inputs, "window": window, "halfwidth": list(ab.halfwidth),
                  "rectangles": grid.n_cells * inputs.n_inputs * window, "max_expectation_s": sweep,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

#: Issue 25: a full 3 x 3 noise factor (correlations 0.45, 0.35, 0.55), B 3 x 2 with 2 x 4 inputs.
ISSUE25 = {"Bw": [[0.24, 0.0, 0.0], [0.12, 0.24, 0.0], [0.096, 0.12, 0.224]], "B": [[0.5, 0.0], [0.0, 0.5], [0.3, 0.3]],
           "counts": [2, 4]}
DIAGONAL_A = [[0.9, 0.0, 0.0], [0.0, 0.85, 0.0], [0.0, 0.0, 0.8]]
COUPLED_A = [[0.9, 0.05, 0.0], [0.0, 0.85, 0.04], [0.03, 0.0, 0.8]]
CORR3D_CASES = {  # name: (cells per axis, A)
    "8x8x8, diagonal A": (8, DIAGONAL_A),
    "10x10x10, diagonal A": (10, DIAGONAL_A),
    "10x10x10, coupled A": (10, COUPLED_A),
}

_CORR3D_WORKER = r"""
import json, resource, sys, time
import numpy as np
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.model import LinearStochasticSystem
import stochsynth.abstraction.kernels._sparse as sparse_kernel
spec = json.loads(sys.argv[1])
sparse_kernel.EXACT_BIVARIATE_BUDGET = 10**12  # the code before issue 25 refuses the 10x10x10 builds
system = LinearStochasticSystem(np.array(spec["A"]), np.array(spec["B"]), Bw=np.array(spec["Bw"]),
                                states=([-2.0] * 3, [2.0] * 3), inputs=([-1.0] * 2, [1.0] * 2))
grid = Grid(system.states, (spec["n"],) * 3)
inputs = InputGrid.from_box(system.inputs, spec["counts"])
t = time.perf_counter()
ab = build_abstraction(system, grid, inputs, kernel="exact")
build = time.perf_counter() - t
kernel = ab.transition_kernel
if hasattr(kernel, "cdf_evaluations"):
    counted = kernel.cdf_evaluations()
else:  # before issue 25: one CDF value per corner of every node window of every row
    counted = kernel.noise.cdf_evaluations(grid.n_cells * inputs.n_inputs, kernel.window(grid, kernel.noise))
W = np.random.default_rng(0).uniform(size=grid.n_cells)
t = time.perf_counter()
E = ab.max_expectation(W)
sweep = time.perf_counter() - t
print(json.dumps({"build_s": build, "sweep_s": sweep, "stored": bool(kernel.stored), "counted": int(counted),
                  "checksum": float(np.sum(E)), "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

_CDF = r"""
import json, sys, time
import numpy as np
from scipy import stats
from stochsynth.abstraction._bivariate import bivariate_normal_cdf
out = {}
rng = np.random.default_rng(0)
for rho in (0.5, 0.95):
    h, k = rng.uniform(-8, 8, 2_000_000), rng.uniform(-8, 8, 2_000_000)
    new = []
    for _ in range(5):
        t = time.perf_counter(); ours = bivariate_normal_cdf(h, k, rho); new.append(time.perf_counter() - t)
    m = 20_000
    pts = np.stack([h[:m], k[:m]], -1)
    t = time.perf_counter()
    old = stats.multivariate_normal.cdf(pts, mean=np.zeros(2), cov=[[1, rho], [rho, 1]], abseps=1e-14, releps=1e-14)
    t_old = time.perf_counter() - t
    out[str(rho)] = {"new_per_s": h.size / min(new), "old_per_s": m / t_old,
                     "max_abs_diff": float(np.max(np.abs(ours[:m] - old)))}
print(json.dumps(out))
"""


def _run(code: str, arg: str, src: Path) -> dict:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(src)}
    proc = subprocess.run([sys.executable, "-c", code, arg], capture_output=True, text=True, env=env, timeout=3600)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "failed"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _old_source(commit: str) -> Path:
    tmp = Path(tempfile.mkdtemp(prefix="stochsynth-old-"))
    archive = tmp / "src.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), commit, "src"], check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(tmp, filter="data")
    return tmp / "src"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--old-commit", default="f94aa4e")
    parser.add_argument("--skip-old", action="store_true")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--corr3d", action="store_true", help="the 3-D correlated builds of issue 25, before and after")
    parser.add_argument("--before-commit", default="1a0a400")
    args = parser.parse_args(argv)
    if args.corr3d:
        return _corr3d(args)
    args.out = args.out or ROOT / "benchmarks" / "results" / "kernels.json"
    new_src = ROOT / "src"
    old_src = None if args.skip_old else _old_source(args.old_commit)
    results = {"machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]},
               "cdf": _run(_CDF, "", new_src), "cases": {}}
    for name, (dim, n, counts, kernel, cov) in CASES.items():
        entry = {"new": _run(_WORKER, json.dumps([dim, n, counts, kernel, cov, args.repeats, False]), new_src)}
        if old_src is not None:
            old_repeats = 1 if kernel == "exact" else args.repeats
            entry["old"] = _run(_WORKER, json.dumps([dim, n, counts, kernel, cov, old_repeats, False]), old_src)
            if name in UNBUDGETED_OLD:
                entry["old_budget_lifted"] = _run(_WORKER, json.dumps([dim, n, counts, kernel, cov, 1, True]), old_src)
        results["cases"][name] = entry
        print(name, json.dumps(entry), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    _print_table(results)
    return 0


def _print_table(results: dict) -> None:
    print("\n| case | cells x inputs | window | old build (s) | new build (s) | ratio | new rect/s | new peak MB |")
    print("|---|---|---|---|---|---|---|---|")
    for name, entry in results["cases"].items():
        new, old = entry["new"], entry.get("old", {})
        if "build_s" not in new:
            print(f"| {name} | - | - | - | {new} | - | - | - |")
            continue
        lifted = entry.get("old_budget_lifted", {})
        if "build_s" in old:
            old_s, ratio = f"{old['build_s']:.3f}", f"{old['build_s'] / new['build_s']:.0f}x"
        elif "build_s" in lifted:
            old_s = f"refused; {lifted['build_s']:.3f} with the budget lifted"
            ratio = f"{lifted['build_s'] / new['build_s']:.0f}x"
        else:
            old_s, ratio = old.get("refused", old.get("error", "-")).split(":")[0], "-"
        rate = f"{new['rectangles'] / new['build_s']:.2e}" if name.startswith("exact") else "-"
        print(f"| {name} | {new['cells']} x {new['inputs']} | {new['window']} | {old_s} | {new['build_s']:.3f} | "
              f"{ratio} | {rate} | {new['peak_rss_mb']:.0f} |")
    for rho, c in results["cdf"].items():
        print(f"bivariate CDF rho={rho}: new {c['new_per_s']:.2e}/s, old (scipy Genz) {c['old_per_s']:.2e}/s, "
              f"x{c['new_per_s'] / c['old_per_s']:.0f}, max |diff| {c['max_abs_diff']:.1e}")


def _corr3d(args) -> int:
    """Issue 25: before and after, alternating fresh interpreters, medians; a stamped table."""
    from _stamp import stamp

    out = args.out or ROOT / "benchmarks" / "results" / "corr3d.md"
    sources = {"before": _old_source(args.before_commit), "after": ROOT / "src"}
    runs = {name: {side: [] for side in sources} for name in CORR3D_CASES}
    for _ in range(args.repeats):
        for name, (n, A) in CORR3D_CASES.items():
            for side, src in sources.items():
                runs[name][side].append(_run(_CORR3D_WORKER, json.dumps({**ISSUE25, "A": A, "n": n}), src))
                print(name, side, json.dumps(runs[name][side][-1]), flush=True)
    rows = []
    for name, sides in runs.items():
        med = {side: _median_run(r) for side, r in sides.items()}
        rows.append(f"| {name} | {med['before']['counted'] / 1e6:.1f} M | {med['after']['counted'] / 1e6:.1f} M | "
                    f"{med['before']['build_s']:.2f} | {med['after']['build_s']:.2f} | "
                    f"{med['before']['build_s'] / med['after']['build_s']:.1f}x | "
                    f"{_sweep(med['before'])} | {_sweep(med['after'])} | "
                    f"{abs(med['before']['checksum'] - med['after']['checksum']):.1e} |")
    text = "\n".join([
        "# The exact kernel with 3-D correlated noise, before and after issue 25 (benchmarks/bench_kernels.py)", "",
        stamp("bench_kernels.py"), "",
        f"`python benchmarks/bench_kernels.py --corr3d --repeats {args.repeats} --before-commit {args.before_commit}`.  "
        "3-D linear system on the box [-2, 2]^3, noise `Bw = L` with correlations 0.45 / 0.35 / 0.55 "
        "(`ISSUE25`), `B` 3 x 2, 2 x 4 inputs, `kernel=\"exact\"`, truncation 1e-12.  One build per fresh "
        f"interpreter, before and after alternating, median of {args.repeats}; before ran with its CDF "
        f"budget ({100_000_000:,}) lifted where it refuses.  CDF values: what the budget counts "
        "(before: one per corner of every node window of every row; after: the corners of the wanted "
        "rectangles of the distinct windows).  Sweep: one `max_expectation` (stored rows; recomputed "
        "rows when not stored).  Last column: the two sweeps' sums of values (the same kernel up to 3e-15 "
        "per entry).", "",
        "| case | CDF values before | after | build before [s] | after [s] | ratio | sweep before [s] | after [s] | "
        "sum difference |",
        "|---|---|---|---|---|---|---|---|---|", *rows, ""])
    out.write_text(text)
    out.with_suffix(".json").write_text(json.dumps({"cases": runs}, indent=2))
    print(text)
    return 0


def _median_run(runs: list) -> dict:
    ok = [r for r in runs if "build_s" in r]
    if not ok:
        raise RuntimeError(f"every run failed: {runs}")
    return sorted(ok, key=lambda r: r["build_s"])[len(ok) // 2]


def _sweep(run: dict) -> str:
    return f"{run['sweep_s']:.3f}" + ("" if run["stored"] else " (recomputed)")


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark of the explicit Storm export of the car park product MDP, old (f94aa4e) against new.

Usage::

    python benchmarks/bench_export.py [--repeats 3] [--old-commit f94aa4e] [--old-cells 20]
                                      [--cells 20 30 40] [--exact-cells 40] [--interval-cells 30]
                                      [--skip-old]
                                      [--out benchmarks/results/export.md]

The case is the shipped ``car_park`` (sec. 7.1: A = 0.9 I, B = 0.5 I, Bw = sqrt(0.5) I, 3 x 3
inputs, ``!p2 U p1``, 3 DFA states) on an n x n grid.  Every export runs in a fresh interpreter
(median of ``--repeats`` exports in it; the abstraction is built once, outside the timing);
peak memory is the peak RSS of that process, and the RSS before the first export is reported
too.  The old code is taken from ``git archive <old-commit>`` and run in its own interpreter,
in the same run; its files are compared with the new ones (same lines, kernel probabilities
equal as floats, sink remainders at most the old ones and within 1e-13).  Kernel ``interval``
is the interval MDP (``export_imdp``, exact kernel, Storm DRN), which has no old counterpart.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

_WORKER = r"""
import json, sys, time
from pathlib import Path
import numpy as np
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.export import export_prism
from stochsynth.model import BoxRegion, RegionSet
from stochsynth.model import LinearStochasticSystem
from stochsynth.spec import scltl_to_dfa

def status_mb(key):  # VmHWM is reset by exec (ru_maxrss keeps the forked parent's)
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key):
                return int(line.split()[1]) / 1024

n, kernel, repeats, out = json.loads(sys.argv[1])
interval = kernel == "interval"
if interval:
    from stochsynth.export import export_imdp
    kernel = "exact"
system = LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), np.sqrt(0.5) * np.eye(2),
                                states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
regions = RegionSet([BoxRegion("p1", [3, -1], [5, 0]), BoxRegion("p2", [3, 0], [5, 1])])
dfa = scltl_to_dfa("!p2 U p1", atoms=regions.atoms)
ab = build_abstraction(system, Grid(system.states, (n, n)), InputGrid.from_box(system.inputs, 3), kernel=kernel)
before = status_mb("VmRSS:")
times = []
for _ in range(repeats):
    t = time.perf_counter()
    res = (export_imdp if interval else export_prism)(ab, dfa, regions, out, flavour="storm")
    times.append(time.perf_counter() - t)
size = sum(p.stat().st_size for p in Path(out).iterdir())
print(json.dumps({"export_s": float(np.median(times)), "times": times, "states": res.n_states,
                  "transitions": res.n_transitions, "bytes": size, "rss_before_mb": before,
                  "estimated_bytes": getattr(res, "estimated_bytes", None),
                  "peak_rss_mb": status_mb("VmHWM:")}))
"""


def _run(arg: list, src: Path, timeout: float) -> dict:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(src)}
    try:
        proc = subprocess.run([sys.executable, "-c", _WORKER, json.dumps(arg)], capture_output=True, text=True,
                              env=env, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s"}
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit status {proc.returncode}"
        return {"error": tail}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _old_source(commit: str) -> Path:
    tmp = Path(tempfile.mkdtemp(prefix="stochsynth-old-"))
    archive = tmp / "src.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), commit, "src"], check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(tmp, filter="data")
    return tmp / "src"


def _load(path: Path):
    import numpy as np

    rows = np.loadtxt(path, skiprows=1, dtype=np.float64)
    return rows[:, :3].astype(np.int64), rows[:, 3]


def compare_files(old_dir: Path, new_dir: Path) -> dict:
    """Same lines in the same order; probabilities equal as floats except the sink's remainder."""
    import numpy as np

    old_keys, old_p = _load(old_dir / "model.tra")
    new_keys, new_p = _load(new_dir / "model.tra")
    if old_keys.shape != new_keys.shape or not np.array_equal(old_keys, new_keys):
        return {"same_lines": False}
    sink = int(new_keys[:, 0].max())
    to_sink = new_keys[:, 2] == sink
    kernel_equal = bool(np.array_equal(old_p[~to_sink], new_p[~to_sink]))
    diff = old_p[to_sink] - new_p[to_sink]
    same_labels = (old_dir / "model.lab").read_bytes() == (new_dir / "model.lab").read_bytes()
    same_states = (old_dir / "model.sta").read_bytes() == (new_dir / "model.sta").read_bytes()
    return {"same_lines": True, "kernel_probabilities_equal": kernel_equal,
            "sink_new_le_old": bool(np.all(diff >= 0)), "sink_max_lowering": float(diff.max(initial=0.0)),
            "lab_identical": same_labels, "sta_identical": same_states}


def main(argv=None) -> int:
    from _stamp import machine_description

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--old-commit", default="f94aa4e")
    parser.add_argument("--old-cells", type=int, nargs="*", default=[20])
    parser.add_argument("--cells", type=int, nargs="*", default=[20, 30, 40])
    parser.add_argument("--exact-cells", type=int, nargs="*", default=[40])
    parser.add_argument("--interval-cells", type=int, nargs="*", default=[30],
                        help="grids of the interval MDP export (export_imdp, exact kernel, DRN)")
    parser.add_argument("--skip-old", action="store_true")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "export.md")
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="stochsynth-export-bench-"))
    new_src = ROOT / "src"
    old_src = None if args.skip_old else _old_source(args.old_commit)
    runs = []
    try:
        jobs = ([("tensor", n) for n in args.cells] + [("exact", n) for n in args.exact_cells]
                + [("interval", n) for n in args.interval_cells])
        for kernel, n in jobs:
            entry = {"kernel": kernel, "cells": n}
            new_dir = work / f"new-{kernel}-{n}"
            entry["new"] = _run([n, kernel, args.repeats, str(new_dir)], new_src, 1800)
            print(kernel, n, "new", json.dumps(entry["new"]), flush=True)
            if old_src is not None and kernel == "tensor" and n in args.old_cells:
                old_dir = work / f"old-{kernel}-{n}"
                entry["old"] = _run([n, kernel, 1, str(old_dir)], old_src, 1800)
                print(kernel, n, "old", json.dumps(entry["old"]), flush=True)
                if "error" not in entry["old"] and "error" not in entry["new"]:
                    entry["comparison"] = compare_files(old_dir, new_dir)
                    print("comparison", json.dumps(entry["comparison"]), flush=True)
                shutil.rmtree(old_dir, ignore_errors=True)
            shutil.rmtree(new_dir, ignore_errors=True)
            runs.append(entry)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    machine = machine_description(dict(os.environ))
    text = _report(runs, machine, args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    args.out.with_suffix(".json").write_text(json.dumps({"machine": machine, "runs": runs}, indent=2))
    print(text)
    return 0


def _report(runs, machine, args) -> str:
    from _stamp import stamp

    lines = [
        "# Explicit export: streamed (new) against f94aa4e (old) (benchmarks/bench_export.py)",
        "",
        stamp("bench_export.py"),
        "",
        f"`python benchmarks/bench_export.py --repeats {args.repeats} --old-cells "
        f"{' '.join(str(c) for c in args.old_cells)}`; car park (sec. 7.1), 3 x 3 inputs, "
        "3 DFA states, Storm flavour, default threshold 1e-15 (kernel 'interval': `export_imdp` on the exact "
        "kernel, DRN).  New: median of "
        f"{args.repeats} exports in one fresh process; old: one export in its own fresh process "
        f"(`git archive {args.old_commit}`), in the same run.  Peak = peak RSS (VmHWM) of the process "
        "(VmHWM: interpreter, libraries and abstraction included; 'before' is the RSS just before the first export).",
        "",
        f"Machine: {machine['cpu']}, {machine['cores']} cores (shared), {machine['ram_gb']:.0f} GB RAM, "
        f"Python {machine['python']}, numpy {machine['numpy']}, scipy {machine['scipy']}, "
        f"OPENBLAS_NUM_THREADS=1.",
        "",
        "| kernel | cells | product states | transitions | file MB | old export [s] | old peak [MB] | "
        "new export [s] | new peak [MB] (before) | speed-up | estimate / written |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        new, old = r["new"], r.get("old")
        if "error" in new:
            lines.append(f"| {r['kernel']} | {r['cells']}x{r['cells']} | | | | | | {new['error']} | | | |")
            continue
        old_t = f"{old['export_s']:.2f}" if old and "export_s" in old else (old.get("error", "-") if old else "-")
        old_m = f"{old['peak_rss_mb']:.0f}" if old and "peak_rss_mb" in old else "-"
        ratio = f"{old['export_s'] / new['export_s']:.1f}x" if old and "export_s" in old else "-"
        est = f"{new['estimated_bytes'] / new['bytes']:.3f}" if new.get("estimated_bytes") else "-"
        lines.append(
            f"| {r['kernel']} | {r['cells']}x{r['cells']} | {new['states']} | {new['transitions']:,} | "
            f"{new['bytes'] / 1e6:.0f} | {old_t} | {old_m} | {new['export_s']:.2f} | "
            f"{new['peak_rss_mb']:.0f} ({new['rss_before_mb']:.0f}) | {ratio} | {est} |")
    comps = [(r["cells"], r["comparison"]) for r in runs if "comparison" in r]
    if comps:
        lines += ["", "Old and new files compared line by line:"]
        for n, c in comps:
            lines.append(f"* {n}x{n}: same lines in the same order: {c['same_lines']}; kernel probabilities equal "
                         f"as floats: {c.get('kernel_probabilities_equal')}; sink remainders never above the old "
                         f"ones: {c.get('sink_new_le_old')} (largest lowering {c.get('sink_max_lowering', 0):.1e}); "
                         f"label file identical: {c.get('lab_identical')}, state file identical: "
                         f"{c.get('sta_identical')}.")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())

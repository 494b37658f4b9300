"""The stored policy's evaluation: accelerated (certified warm start) beside sweeps from 0.

Usage::

    python benchmarks/bench_evaluation.py [--cases car_park package_delivery ...] [--repeats 3]
                                          [--out benchmarks/results/evaluation.md]

Per shipped unbounded case: ``run_case`` once, then the optimal sweeps (the solve) and the stored
stationary policy's evaluation by both methods on the same operator (the accelerated one given
the solve's last iterate, as ``synthesize`` does), interleaved, ``--repeats`` times each; medians, sweeps, the share of the
synthesis time the evaluation would take (optimal sweeps + evaluation), and the largest
differences of the values (accelerated minus from 0).  Peak RSS of the process at the end.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from _stamp import stamp
from stochsynth._threads import blas_threads
from stochsynth.synthesis._evaluate import evaluate_stationary
from stochsynth.synthesis._fixed_point import iterate
from stochsynth.synthesis._operator import ProductOperator
from stochsynth.workflow import load_case, run_case

CASES = ["car_park", "package_delivery", "package_delivery_grid_only", "package_delivery_heterogeneous",
         "package_delivery_syscore", "car_park_paper", "package_delivery_paper"]


def _interleaved(result, operator, termination, repeats: int, times: dict, outs: dict) -> None:
    """Each method once per round, ``repeats`` rounds; times and the last outputs by method."""
    for _ in range(repeats):
        for method in times:
            t0 = time.perf_counter()
            if method == "solve":
                iterate(ProductOperator(result.problem), termination, record=True, discount=result.stats.discount)
                times[method].append(time.perf_counter() - t0)
                continue
            given = {} if method == "sweeps" else {"solved": result.fixed_point_values,
                                                    "solve_discount": result.stats.discount}
            outs[method] = evaluate_stationary(operator, termination, evaluation=method, **given)
            times[method].append(time.perf_counter() - t0)


def measure(name: str, repeats: int) -> str:
    report = run_case(load_case(name), quiet=True)
    result = getattr(report.result, "sub_result", report.result)
    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    termination = result.stats.termination
    # the optimal sweeps are timed in the same loop (Alg. 2's surrogate switches aside: its fixed
    # layers come from a second abstraction, so that case keeps its run's own timing, marked *)
    surrogate = result.switching == "surrogate"
    times: dict[str, list[float]] = {"accelerated": [], "sweeps": []} | ({} if surrogate else {"solve": []})
    outs = {}
    with blas_threads(None):  # the library's thread count, as in run_case
        _interleaved(result, operator, termination, repeats, times, outs)
    med = {m: statistics.median(t) for m, t in times.items()}
    solve = result.stats.timings["sweeps"] if surrogate else med.pop("solve")
    fast, slow = outs["accelerated"], outs["sweeps"]
    diff = [np.asarray(getattr(fast.values, k)) - np.asarray(getattr(slow.values, k))
            for k in ("grid", "waypoint") if getattr(fast.values, k) is not None]
    up, down = max(float(d.max()) for d in diff), min(float(d.min()) for d in diff)
    share = {m: med[m] / (solve + med[m]) for m in ("accelerated", "sweeps")}
    mark = "*" if surrogate else ""
    return (f"| `{name}` | {solve:.2f}{mark} | {med['sweeps']:.2f} ({slow.sweeps}) | {med['accelerated']:.2f} "
            f"({fast.sweeps}) | {med['sweeps'] / med['accelerated']:.1f} | {100 * share['sweeps']:.0f}% -> "
            f"{100 * share['accelerated']:.0f}% | {up:.1e} / {down:.1e} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=CASES)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    rows = [measure(name, args.repeats) for name in args.cases]
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    lines = [f"# Policy evaluation: accelerated beside sweeps from 0 ({os.cpu_count()} cores, load average at the "
             f"end {os.getloadavg()[0]:.2f}, peak RSS {peak_mb:.0f} MB)", "", stamp("bench_evaluation.py"), "",
             f"Median of {args.repeats} interleaved runs of each case's optimal sweeps and of the evaluations of its "
             "stored policy (its own tolerance; * the run's own timing of the sweeps, Alg. 2's surrogate switches); "
             "share: evaluation / (optimal sweeps + evaluation).", "",
             "| case | optimal sweeps (s) | from 0: s (sweeps) | accelerated: s (sweeps) | speed-up | share of the "
             "synthesis | values: accelerated - from 0, max / min |", "|---|---|---|---|---|---|---|", *rows]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())

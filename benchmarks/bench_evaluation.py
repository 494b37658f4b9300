"""The stored policy's evaluation: accelerated (certified warm start) beside sweeps from 0.

Usage::

    python benchmarks/bench_evaluation.py [--cases car_park package_delivery ...] [--repeats 3]
                                          [--out benchmarks/results/evaluation.md] [--json FILE]

Per shipped unbounded case: ``run_case`` once, then the optimal sweeps (the solve) and the stored
stationary policy's evaluation by both methods on the same operator (the accelerated one given
the solve's last iterate, as ``synthesize`` does), interleaved, ``--repeats`` times each; medians, sweeps, the share of the
synthesis time the evaluation would take (optimal sweeps + evaluation), and the largest
differences of the values (accelerated minus from 0).  Peak RSS of the process at the end.
``--json`` writes the rows' numbers (``share``: the accelerated evaluation's share; the speed
issue's target is at most 25% on every case, :data:`SHARE_TARGET`).
"""

from __future__ import annotations

import argparse
import json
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

#: Every shipped unbounded case but ``package_delivery_waypoints_only`` (its roadmap reaches no
#: goal from x0: 2 sweeps, 1 of evaluation, nothing to measure).
CASES = ["car_park", "package_delivery", "package_delivery_grid_only", "package_delivery_heterogeneous",
         "package_delivery_syscore", "car_park_paper", "package_delivery_paper",
         "package_delivery_heterogeneous_paper", "patrol_robot", "van_der_pol"]
#: The speed issue's target: the (accelerated) evaluation's share of the synthesis on every case.
SHARE_TARGET = 0.25


def _solve_operator(result) -> ProductOperator:
    """The operator of the solve: with Alg. 2's surrogate switches, their fixed layers (the recorded
    layer decisions of the live states, which the solve took from them)."""
    if result.switching != "surrogate":
        return ProductOperator(result.problem)
    live = result.problem.dfa.live_indices
    fixed = np.asarray(result.policy.decisions.grid_layer)[:, live, :].astype(np.int64)
    return ProductOperator(result.problem, fixed_layer=fixed)


def _interleaved(result, operator, termination, repeats: int, times: dict, outs: dict) -> None:
    """Each method once per round, ``repeats`` rounds; times and the last outputs by method."""
    for _ in range(repeats):
        for method in times:
            t0 = time.perf_counter()
            if method == "solve":
                run = iterate(_solve_operator(result), termination, record=True, discount=result.stats.discount)
                times[method].append(time.perf_counter() - t0)
                assert run.sweeps == result.stats.sweeps, (run.sweeps, result.stats.sweeps)  # the same solve
                continue
            given = {} if method == "sweeps" else {"solved": result.fixed_point_values,
                                                    "solve_discount": result.stats.discount}
            outs[method] = evaluate_stationary(operator, termination, evaluation=method, **given)
            times[method].append(time.perf_counter() - t0)


def measure(name: str, repeats: int) -> dict:
    """Times, sweeps, shares and value differences of one case (see the module's docstring)."""
    report = run_case(load_case(name), quiet=True)
    result = getattr(report.result, "sub_result", report.result)
    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    termination = result.stats.termination
    # the optimal sweeps are timed in the same loop (with Alg. 2's surrogate switches, on their
    # fixed layers; building them from the second abstraction stays outside, as the labelling)
    times: dict[str, list[float]] = {"accelerated": [], "sweeps": [], "solve": []}
    outs = {}
    with blas_threads(None):  # the library's thread count, as in run_case
        _interleaved(result, operator, termination, repeats, times, outs)
    med = {m: statistics.median(t) for m, t in times.items()}
    solve = med.pop("solve")
    fast, slow = outs["accelerated"], outs["sweeps"]
    diff = [np.asarray(getattr(fast.values, k)) - np.asarray(getattr(slow.values, k))
            for k in ("grid", "waypoint") if getattr(fast.values, k) is not None]
    up, down = max(float(d.max()) for d in diff), min(float(d.min()) for d in diff)
    return dict(case=name, solve_s=solve, sweeps_s=med["sweeps"], sweeps=int(slow.sweeps),
                accelerated_s=med["accelerated"], accelerated_sweeps=int(fast.sweeps),
                share_sweeps=med["sweeps"] / (solve + med["sweeps"]),
                share=med["accelerated"] / (solve + med["accelerated"]), max_difference=up, min_difference=down,
                times_s=dict(times))


def table_row(row: dict) -> str:
    """One markdown row of :func:`measure`'s result."""
    return (f"| `{row['case']}` | {row['solve_s']:.2f} | {row['sweeps_s']:.2f} ({row['sweeps']}) | "
            f"{row['accelerated_s']:.2f} ({row['accelerated_sweeps']}) | {row['sweeps_s'] / row['accelerated_s']:.1f} | "
            f"{100 * row['share_sweeps']:.0f}% -> {100 * row['share']:.0f}% | "
            f"{row['max_difference']:.1e} / {row['min_difference']:.1e} |")


def target_line(rows: list[dict]) -> str:
    """The speed issue's target on ``rows`` (:func:`measure`'s results): the largest share, met or missed."""
    worst = max(rows, key=lambda row: row["share"])
    over = [f"`{row['case']}` {row['share']:.1%}" for row in rows if row["share"] > SHARE_TARGET]
    return (f"largest share {worst['share']:.1%} (`{worst['case']}`) of {len(rows)} case(s) (target <= "
            f"{SHARE_TARGET:.0%} on every case): " + ("met" if not over else "MISSED (" + ", ".join(over) + ")"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=CASES)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=None)
    parser.add_argument("--json", default=None, help="the rows (times, sweeps, shares) as JSON")
    args = parser.parse_args(argv)
    measured = [measure(name, args.repeats) for name in args.cases]
    rows = [table_row(row) for row in measured]
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    generated = stamp("bench_evaluation.py")
    lines = [f"# Policy evaluation: accelerated beside sweeps from 0 ({os.cpu_count()} cores, load average at the "
             f"end {os.getloadavg()[0]:.2f}, peak RSS {peak_mb:.0f} MB)", "", generated, "",
             f"Median of {args.repeats} interleaved runs of each case's optimal sweeps and of the evaluations of its "
             "stored policy (its own tolerance; with Alg. 2's surrogate switches, the sweeps on their fixed layers); "
             "share: evaluation / (optimal sweeps + evaluation).", "",
             "| case | optimal sweeps (s) | from 0: s (sweeps) | accelerated: s (sweeps) | speed-up | share of the "
             "synthesis | values: accelerated - from 0, max / min |", "|---|---|---|---|---|---|---|", *rows, "",
             f"Target (speed issue): the accelerated evaluation's {target_line(measured)}."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    if args.json:
        Path(args.json).write_text(json.dumps(dict(generated=generated, repeats=args.repeats, peak_mb=peak_mb,
                                                    rows=measured), indent=1) + "\n",
                                   encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())

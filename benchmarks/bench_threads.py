"""BLAS threads of the hot loops: ``stochsynth run CASE`` with 1, 2, ... threads and the default.

Usage::

    python benchmarks/bench_threads.py [--case car_park] [--repeat 3] [--out benchmarks/results/threads.md]

Every run is a fresh process with no thread-related environment variable set (as a user runs the
command), the variants interleaved so that they see the same machine load; medians are reported
with their ratio to the best.  The default (no ``--threads``) must be within 10% of the best.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _stamp import stamp

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")


def run_once(case: str, threads: int | None) -> float:
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    exe = str(Path(sys.executable).with_name("stochsynth"))
    cmd = [exe, "run", case, "--quiet"] + ([] if threads is None else ["--threads", str(threads)])
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", default="car_park")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    variants = [None] + list(range(1, (os.cpu_count() or 1) + 1))
    times = {v: [] for v in variants}
    for _ in range(args.repeat):
        for v in variants:
            times[v].append(run_once(args.case, v))
    med = {v: statistics.median(t) for v, t in times.items()}
    best = min(med.values())
    lines = [f"# BLAS threads: `stochsynth run {args.case}` ({os.cpu_count()} cores, load average at the end "
             f"{os.getloadavg()[0]:.2f})", "", stamp("bench_threads.py"), "",
             "| threads | median wall time (s) | runs (s) | ratio to the best |", "|---|---|---|---|"]
    for v in variants:
        label = "default (no --threads, no environment variable)" if v is None else str(v)
        lines.append(f"| {label} | {med[v]:.2f} | {', '.join(f'{t:.2f}' for t in times[v])} | {med[v] / best:.2f} |")
    ok = med[None] <= 1.10 * best
    lines += ["", f"Default within 10% of the best: {'yes' if ok else 'NO'} ({med[None] / best:.2f})."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Time of one ``step`` of the online controller: the grid fast path beside the general protocol path.

Usage::

    python benchmarks/bench_online.py [--cases car_park package_delivery bas4d] [--repeats 5]
                                      [--steps 3000] [--out benchmarks/results/online.md]

Per case: ``run_case``, then one closed loop of ``--steps`` steps from the case's x0 through the
online controller (``reset`` / ``step`` on the true model; the noise from a seeded generator).
Its measured states are replayed through the controller as it ships (a grid-only controller
keeps its memory as scalars: ``GridRun``) and through the general path every controller has
(``ProtocolRun``: the vectorised simulation protocol for one run), interleaved, ``--repeats``
times each; the medians are reported with their ratio.  Both replays must give the same inputs
bit for bit.  "until decided" is the prefix of the loop before the DFA accepts or traps (the
steps a user's run needs); the whole loop also holds the steps after, off the grid, where every
step re-anchors.  Peak RSS of the process at the end.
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
from stochsynth.controller._online import ProtocolRun
from stochsynth.workflow import load_case, run_case


def closed_loop(ctrl, system, x0, steps: int, seed: int):
    """Measured states of one closed loop of the online controller, and the step it was decided."""
    rng = np.random.default_rng(seed)
    ctrl.reset(x0, rng=np.random.default_rng(seed + 1))
    x, states, decided_at = np.asarray(x0, float), [], None
    for t in range(steps):
        states.append(x.copy())
        u = ctrl.step(x)
        if decided_at is None and ctrl.decided:
            decided_at = t + 1
        x = system.mean_next(x, u) + system.Bw @ rng.standard_normal(system.nw)
    return states, steps if decided_at is None else decided_at


def replay(ctrl, states, seed: int, *, general: bool) -> tuple[float, list]:
    """Seconds per step of one replay and its inputs."""
    ctrl.reset(states[0], rng=np.random.default_rng(seed + 1))
    if general:  # the same online run through the general protocol path
        run = ctrl._online
        run.run = ProtocolRun(ctrl, run.x0, np.random.default_rng(seed + 1))
    t0 = time.perf_counter()
    inputs = [ctrl.step(x) for x in states]
    return (time.perf_counter() - t0) / len(states), inputs


def measure(name: str, steps: int, repeats: int) -> list[str]:
    case = load_case(name)
    report = run_case(case, quiet=True)
    ctrl = report.result.controller()
    system = ctrl.system
    states, decided_at = closed_loop(ctrl, system, np.asarray(report.bound.x0, float), steps, seed=7)
    rows = []
    for label, part in (("until decided", states[:max(decided_at, 2)]), ("whole loop", states)):
        fast, slow = [], []
        for _ in range(repeats):
            t_fast, u_fast = replay(ctrl, part, 7, general=False)
            t_slow, u_slow = replay(ctrl, part, 7, general=True)
            if not all(np.array_equal(a, b) for a, b in zip(u_fast, u_slow, strict=True)):
                raise SystemExit(f"{name}: the fast path's inputs differ from the protocol path's")
            fast.append(t_fast)
            slow.append(t_slow)
        mf, ms = statistics.median(fast) * 1e6, statistics.median(slow) * 1e6
        rows.append(f"| `{name}` ({type(ctrl).__name__}) | {label} | {len(part)} | {mf:.1f} | {ms:.1f} | "
                    f"{ms / mf:.2f} |")
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=["car_park", "package_delivery", "bas4d"])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    rows = [row for name in args.cases for row in measure(name, args.steps, args.repeats)]
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    lines = [f"# Online `step`: grid fast path against the general protocol path ({os.cpu_count()} cores, "
             f"load average at the end {os.getloadavg()[0]:.2f}, peak RSS {peak_mb:.0f} MB)", "", stamp("bench_online.py"), "",
             f"Median of {args.repeats} interleaved replays of one closed loop; the inputs of the two paths "
             "are equal bit for bit.", "",
             "| case | steps replayed | steps | fast path (us/step) | protocol path (us/step) | ratio |",
             "|---|---|---|---|---|---|", *rows]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())

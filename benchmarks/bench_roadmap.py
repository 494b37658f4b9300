"""Time and peak memory of building the waypoint roadmap of the shipped heterogeneous case.

Usage::

    python benchmarks/bench_roadmap.py [--repeat N]

Configurations, each in fresh subprocesses (median time of ``--repeat`` runs, peak memory of
the run: ``ru_maxrss`` after the build minus the resident size after the imports; then the same
build once more under ``tracemalloc`` for its allocation peak, not timed):

* ``uniform``: Alg. 1 with the case's settings (48 samples per round, 10 rounds, App. B);
* ``goal``: the goal-directed sampler, ``entry_box`` = the case's grid region, the covariance
  tube, 40 rounds.

(A ``before`` configuration loaded the roadmap module of an older revision into this tree; the
packages have been reorganised since, so its numbers, measured at f94aa4e, are only those of
docs/theory/waypoints.md section 7.)

The time excludes the imports (cvxpy is imported before the clock starts).  Not part of the
test suite.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

_WORKER = r"""
import json, resource, sys, time, tracemalloc
import numpy as np
import cvxpy  # noqa: F401  (imported by the QP fallback; keep it out of the build)
import stochsynth as ss
from stochsynth.roadmap import GoalSampler, UniformSampler, WaypointTube, build_roadmap as build
from stochsynth.spec import scltl_to_dfa

def rss():
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0

config = sys.argv[1]
case = ss.load_case("package_delivery_heterogeneous")
dfa = scltl_to_dfa(case.formula, atoms=case.regions.atoms)
wp = case.waypoints
kwargs = dict(sampler=UniformSampler(wp.samples, max_rounds=wp.max_rounds),
              tube=WaypointTube(K=wp.K, steps=wp.steps, delta_w=wp.delta))
if config == "goal":
    kwargs = dict(sampler=GoalSampler(wp.samples, entry_box=case.grid.region, max_rounds=40),
                  tube=WaypointTube(K=wp.K, steps=wp.steps, delta_w=wp.delta, tube="covariance"))
def run():
    return build(case.system, case.regions, dfa, rng=np.random.default_rng(wp.seed), **kwargs)

base = rss()
t0 = time.perf_counter()
rm = run()
seconds = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
del rm
tracemalloc.start()
rm = run()  # the same build again, for the allocation peak (tracemalloc slows it down)
_, traced = tracemalloc.get_traced_memory()
tracemalloc.stop()
stats = getattr(rm, "stats", None)
print(json.dumps(dict(seconds=seconds, rss_growth=max(0, peak - base), traced_peak=traced,
                      waypoints=int(rm.n_waypoints), edges=int(len(rm.edges)),
                      coverage=None if stats is None else stats.coverage,
                      lp=None if stats is None else stats.lp_solves,
                      qp=None if stats is None else stats.qp_solves)))
"""


def _run(config: str) -> dict:
    out = subprocess.run([sys.executable, "-c", _WORKER, config], check=True,
                         capture_output=True, text=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    rows = [(config, [_run(config) for _ in range(args.repeat)]) for config in ("uniform", "goal")]
    mb = 1024 * 1024
    print(f"roadmap of package_delivery_heterogeneous, {args.repeat} fresh processes each")
    print("| config | time (s, median) | peak RSS growth (MB, max) | tracemalloc peak (MB, max) "
          "| waypoints | edges | coverage | LPs | QPs |")
    print("|---|---|---|---|---|---|---|---|---|")
    for config, runs in rows:
        last = runs[-1]
        cov = "n.a." if last["coverage"] is None else f"{last['coverage']:.3f}"
        print(f"| {config} | {statistics.median(r['seconds'] for r in runs):.3f} | "
              f"{max(r['rss_growth'] for r in runs) / mb:.1f} | {max(r['traced_peak'] for r in runs) / mb:.1f} | "
              f"{last['waypoints']} | {last['edges']} | {cov} | {last['lp']} | {last['qp']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Cases nobody tuned (issue 21): the shipped field cases with only the system, regions, formula and grid.

Usage::

    python benchmarks/untuned.py [--cases NAME ...] [--out benchmarks/results/untuned.md]

Each shipped case's ``[grid]`` is cut to its ``cells`` and ``inputs`` (no kernel, sub-lattice,
region, start, relation or gain: the defaults choose), the rest of the file kept; each runs once
in a fresh process (``run_case``), with its Monte Carlo from x0.  The table puts the certified
bound beside the closed loop of the same controller and says how far below it the bound is.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import textwrap
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE / "results" / "untuned.md"
CASES = ("car_park", "package_delivery", "package_delivery_syscore", "bas4d", "integrator_chain_2",
         "van_der_pol", "patrol_robot")
#: The [grid] keys an untuned case keeps.
KEPT = ("cells", "inputs")

_WORKER = textwrap.dedent("""
    import json, resource, sys, time, tomllib
    from stochsynth.workflow import parse_case, run_case, shipped_case_path
    name, keep = sys.argv[1], json.loads(sys.argv[2])
    data = tomllib.loads(shipped_case_path(name).read_text(encoding="utf-8"))
    data["grid"] = {k: v for k, v in data["grid"].items() if k in keep}
    data.setdefault("simulate", {})["runs"] = 1000
    t0 = time.perf_counter()
    report = run_case(parse_case(data, source=name + " (untuned)"), quiet=True)
    sim = report.simulation
    print(json.dumps(dict(bound=report.probability_x0, certified=report.certified, relation=report.grid.relation_used,
                          rate=sim.rate, ci_low=sim.ci_low, ci_high=sim.ci_high, horizon=sim.horizon,
                          in_relation=sim.in_relation, runs=sim.runs,
                          grid=data["grid"], time_s=time.perf_counter() - t0,
                          peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)))
""")


def run_one(name: str) -> dict:
    proc = subprocess.run([sys.executable, "-c", _WORKER, name, json.dumps(KEPT)], capture_output=True, text=True,
                          timeout=1800, check=False)
    if proc.returncode != 0:
        return dict(error=proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "failed")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def write_markdown(rows: dict, path: Path) -> None:
    sys.path.insert(0, str(HERE))
    from _stamp import stamp

    lines = ["# Cases nobody tuned: the bound beside its closed loop", "", stamp("untuned.py"), "",
             "Each shipped field case with its `[grid]` cut to `cells` and `inputs` (the defaults choose the "
             "kernel, the relation and its gain; no sub-lattice, region or point start); one run each in a "
             "fresh process; closed loop: 1000 runs of the same controller from x0, 99% Clopper-Pearson.  "
             "The bound counts the loss of its relation (the abstract state leaving the grid, for a delta = 0 "
             "relation) as failure, so it bounds the runs that succeed with no relation loss before their decision "
             "(the next column); a run may lose it, e.g. leave the grid and come back, and still satisfy the "
             "formula, which the plain closed loop counts.  Gap: how far below that rate the bound is, relative "
             "to it (in brackets: below the plain rate).", "",
             "| case | grid kept | relation | certified at x0 | closed loop | with no relation loss | gap "
             "| time (s) | peak RSS (MB) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        if "error" in r:
            lines.append(f"| `{name}` | | | error: {r['error']} | | | | | |")
            continue
        grid = ", ".join(f"{k} {'x'.join(str(c) for c in v)}" for k, v in r["grid"].items())
        k, lo, hi = r["in_relation"]
        inside = k / r["runs"]
        gap = (inside - r["bound"]) / inside if inside > 0 else float("nan")
        plain = (r["rate"] - r["bound"]) / r["rate"] if r["rate"] > 0 else float("nan")
        cert = "" if r["certified"] else " (NOT certified)"
        lines.append(f"| `{name}` | {grid} | {r['relation']} | {r['bound']:.4f}{cert} | {r['rate']:.4f} "
                     f"[{r['ci_low']:.4f}, {r['ci_high']:.4f}] ({r['horizon']} steps) | {inside:.4f} [{lo:.4f}, "
                     f"{hi:.4f}] | {100 * gap:.1f}% ({100 * plain:.1f}%) | {r['time_s']:.1f} | {r['peak_mb']:.0f} |")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="*", default=list(CASES))
    parser.add_argument("--out", default=str(DEFAULT_OUT))
    args = parser.parse_args(argv)
    rows = {}
    for name in args.cases:
        print(f"[untuned] {name}", file=sys.stderr, flush=True)
        rows[name] = run_one(name)
        print(f"[untuned] {name}: {rows[name]}", file=sys.stderr, flush=True)
    write_markdown(rows, Path(args.out))
    print(f"[untuned] wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Heterogeneous against grid only on the shipped package delivery, side by side (the speed issue).

Usage::

    python benchmarks/bench_heterogeneous.py [--repeat 3] [--out benchmarks/results/heterogeneous.md]

The two runs a user would compare, both with the default relation (delta = 0, the gain chosen
by the tool): the shipped ``package_delivery_heterogeneous`` (a 318 x 225 grid on
[-9, 5] x [-7, 3] and a waypoint roadmap for the rest of [-20, 5]^2) and its grid-only
counterpart, ``package_delivery_grid_only`` with its ``eps`` removed (568 x 563 cells on the
whole [-20, 5]^2, the same cell size).  Each run is ``run_case`` in a fresh interpreter without
its simulation: time from the parsed case to the certified result (imports excluded), peak RSS
of the process (the imports included, about 110 MB, reported beside it), and the bounds at the
case's x0 and at two more starts of ``docs/reproduction.md``'s table.  Median of ``--repeat``
interleaved runs.  Targets: time <= 50%, memory <= 80% of grid only.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import textwrap
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE / "results" / "heterogeneous.md"
#: The case's x0 and two more starts of docs/reproduction.md (benchmarks/reproduce.py: STARTS).
STARTS = ([-15.0, -15.0], [-19.0, 4.0], [3.0, -19.0])
TIME_TARGET, MEMORY_TARGET = 0.5, 0.8

_WORKER = textwrap.dedent("""
    import json, resource, sys, time, tomllib
    from stochsynth.workflow import parse_case, run_case, shipped_case_path
    name, drop, starts = sys.argv[1], json.loads(sys.argv[2]), json.loads(sys.argv[3])
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    data = tomllib.loads(shipped_case_path(name).read_text(encoding="utf-8"))
    data.pop("simulate", None)
    for key in drop:
        data["grid"].pop(key, None)
    case = parse_case(data, source=name)
    t0 = time.perf_counter()
    report = run_case(case, quiet=True)
    elapsed = time.perf_counter() - t0
    print(json.dumps(dict(time_s=elapsed, peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                          import_mb=base, relation=report.grid.relation_used, certified=report.certified,
                          bounds=[float(report.result.probability(x)) for x in starts])))
""")

#: (label, shipped case, [grid] keys dropped).
RUNS = (("heterogeneous (shipped)", "package_delivery_heterogeneous", []),
        ("grid only, default relation", "package_delivery_grid_only", ["eps"]))


def run_one(name: str, drop: list) -> dict:
    proc = subprocess.run([sys.executable, "-c", _WORKER, name, json.dumps(drop), json.dumps(STARTS)],
                          capture_output=True, text=True, check=True, timeout=1800)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def measure(repeat: int) -> dict:
    out = {label: [] for label, _, _ in RUNS}
    for _ in range(repeat):  # interleaved: both see the same machine load
        for label, name, drop in RUNS:
            out[label].append(run_one(name, drop))
            print(f"[heterogeneous] {label}: {out[label][-1]}", file=sys.stderr, flush=True)
    return out


def ratios(runs: dict) -> dict:
    """Heterogeneous over grid only, medians of ``runs`` (:func:`measure`'s result or the JSON).

    ``time`` and ``memory`` (peak RSS) are the targets' ratios; ``memory_net`` leaves out the
    imports of both.
    """
    def med(label, key):
        return statistics.median(r[key] for r in runs[label])

    het, grid = (label for label, _, _ in RUNS)
    return dict(time=med(het, "time_s") / med(grid, "time_s"), memory=med(het, "peak_mb") / med(grid, "peak_mb"),
                memory_net=(med(het, "peak_mb") - med(het, "import_mb")) / (med(grid, "peak_mb") - med(grid, "import_mb")))


def write_markdown(runs: dict, repeat: int, path: Path) -> None:
    sys.path.insert(0, str(HERE))
    from _stamp import stamp

    def med(label, key):
        return statistics.median(r[key] for r in runs[label])

    het, grid = (label for label, _, _ in RUNS)
    lines = ["# Heterogeneous against grid only (shipped package delivery)", "", stamp("bench_heterogeneous.py"), "",
             __doc__.split("\n\n", 2)[2].strip().replace("\n", " "), "",
             "| run | relation | certified | time (s), median (min-max) | peak RSS (MB) | of it imports (MB) | "
             "bound at " + " / ".join(f"({x:g}, {y:g})" for x, y in STARTS) + " |",
             "|---|---|---|---|---|---|---|"]
    for label in (het, grid):
        r0 = runs[label][0]
        times = [r["time_s"] for r in runs[label]]
        lines.append(f"| {label} | {r0['relation']} | {'yes' if r0['certified'] else 'NO'} | {med(label, 'time_s'):.2f} "
                     f"({min(times):.2f}-{max(times):.2f}) | {med(label, 'peak_mb'):.0f} | {med(label, 'import_mb'):.0f} | "
                     + " / ".join(f"{b:.4f}" for b in r0["bounds"]) + " |")
    r = ratios(runs)
    t_ratio, m_ratio, m_net = r["time"], r["memory"], r["memory_net"]
    lines += ["", f"Time: {t_ratio:.0%} of grid only (target <= {TIME_TARGET:.0%}: "
              f"{'met' if t_ratio <= TIME_TARGET else 'MISSED'}).  Peak memory: {m_ratio:.0%} of grid only (target "
              f"<= {MEMORY_TARGET:.0%}: {'met' if m_ratio <= MEMORY_TARGET else 'MISSED'}); without the imports "
              f"{m_net:.0%}.  Median of {repeat} interleaved runs."]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", default=str(DEFAULT_OUT))
    args = parser.parse_args(argv)
    runs = measure(args.repeat)
    write_markdown(runs, args.repeat, Path(args.out))
    (Path(args.out).with_suffix(".json")).write_text(json.dumps(runs, indent=1) + "\n", encoding="utf-8")
    print(f"[heterogeneous] wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

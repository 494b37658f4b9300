"""stochsynth against Storm on the same product MDP (eps = delta = 0), side by side.

Usage::

    python benchmarks/bench_storm.py [--cells 20 30 40 50 60] [--repeats 3]
                                     [--out benchmarks/results/storm.md]

The case is the car park (sec. 7.1; tensor kernel, 3 x 3 inputs, ``!p2 U p1``, 3 DFA states)
on n x n grids.  For each grid, in fresh interpreters:

* stochsynth, as the user waits: ``build_abstraction`` and ``synthesize`` on
  ``GridLayers(abstraction, eps=0, delta=0)`` (one layer, so the robust Bellman operator is the
  plain one of the product MDP) with its policy evaluation (the certified values
  ``values.grid[0]``), tolerance 1e-11 (and the time at the default 1e-6); median of
  ``--synth-repeats`` runs.
* Storm: the product written by ``export_prism(..., flavour="storm",
  limits=ExportLimits(threshold=0.0))`` (every kernel entry), ``stormpy.build_model_from_explicit``
  (build time), then ``model_checking(Pmax=? [F "accept"])`` with ``environments.sound()`` at
  relative precision 1e-10 (Storm's sound value iteration; median of ``--repeats`` checks on the
  built model).

Values are compared on every product state: the run fails (exit status 1) when Storm's value is
more than 1e-8 above ours (ours are lower bounds of the abstraction's optimum, Storm's within
1e-10 of it) or ours more than 2e-10 above Storm's.  Before each Storm run its peak memory is extrapolated from the
previous grids; a grid whose estimated peak
memory (a line through the last two grids, plus 20 %) exceeds half the available memory, or
whose files would exceed 60 % of the free disk, is skipped (and the larger ones), with the reason
recorded.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

#: stochsynth's tolerance, Storm's relative precision, and how far Storm's value may lie above ours
#: (ours below the optimum by about tolerance / (1 - contraction)) or ours above Storm's.
TOLERANCE = 1e-10
STORM_PRECISION = 1e-10
AGREEMENT = 1e-8
ABOVE = 2e-10
#: The #25 targets: Storm's check time over ours (everything between the model and the certified values).
TARGET_RATIOS = {30: 20.0, 50: 100.0}

_COMMON = r"""
import json, sys, time
import numpy as np
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.model import BoxRegion, RegionSet
from stochsynth.model import LinearStochasticSystem
from stochsynth.spec import scltl_to_dfa
system = LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), np.sqrt(0.5) * np.eye(2),
                                states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
regions = RegionSet([BoxRegion("p1", [3, -1], [5, 0]), BoxRegion("p2", [3, 0], [5, 1])])
dfa = scltl_to_dfa("!p2 U p1", atoms=regions.atoms)
def peak_mb():  # VmHWM is reset by exec (ru_maxrss keeps the forked parent's)
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
"""

_SYNTH = _COMMON + r"""
from stochsynth.synthesis import GridLayers, SynthesisProblem, Tolerance, synthesize
n, repeats, tolerance, out = json.loads(sys.argv[1])
def run(tol):
    t = time.perf_counter()
    ab = build_abstraction(system, Grid(system.states, (n, n)), InputGrid.from_box(system.inputs, 3))
    problem = SynthesisProblem(system, dfa, regions, grid=GridLayers(ab, eps=0.0, delta=0.0))
    r = synthesize(problem, termination=Tolerance(tol, 100000), progress=False)
    return time.perf_counter() - t, r
times, result = [], None
for _ in range(repeats):
    dt, result = run(tolerance)
    times.append(dt)
np.save(out, result.values.grid[0].T.ravel())  # product state s = cell * n_q + q
default_times = []
for _ in range(repeats):
    dt, default = run(1e-6)
    default_times.append(dt)
np.save(out.replace(".npy", "-default.npy"), default.values.grid[0].T.ravel())
print(json.dumps({"time_s": float(np.median(times)), "times": times,
                  "time_default_tol_s": float(np.median(default_times)), "times_default_tol": default_times,
                  "peak_mb": peak_mb()}))
"""

_EXPORT = _COMMON + r"""
from stochsynth.export import ExportLimits, export_prism
n, directory = json.loads(sys.argv[1])
ab = build_abstraction(system, Grid(system.states, (n, n)), InputGrid.from_box(system.inputs, 3))
t = time.perf_counter()
res = export_prism(ab, dfa, regions, directory, flavour="storm", limits=ExportLimits(threshold=0.0))
print(json.dumps({"export_s": time.perf_counter() - t, "states": res.n_states, "choices": res.n_choices,
                  "transitions": res.n_transitions, "bytes": res.n_bytes, "sink": res.sink, "peak_mb": peak_mb()}))
"""

_STORM = r"""
import json, sys, time
import numpy as np
import stormpy
from stormpy import environments
def peak_mb():
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
tra, lab, repeats, precision, out = json.loads(sys.argv[1])
t = time.perf_counter()
model = stormpy.build_model_from_explicit(tra, lab)
build = time.perf_counter() - t
prop = stormpy.parse_properties('Pmax=? [F "accept"]')[0]
env = environments.sound()
env.solver().min_max().precision = environments.Rational(precision)  # relative (the sound default)
times = []
for _ in range(repeats):
    t = time.perf_counter()
    result = stormpy.model_checking(model, prop, environment=env)
    times.append(time.perf_counter() - t)
np.save(out, np.array(result.get_value_vector()))
print(json.dumps({"build_s": build, "check_s": float(np.median(times)), "checks": times,
                  "states": model.nr_states, "transitions": model.nr_transitions,
                  "peak_mb": peak_mb()}))
"""


def _run(code: str, arg: list, timeout: float = 3600) -> dict:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(ROOT / "src")}
    try:
        proc = subprocess.run([sys.executable, "-c", code, json.dumps(arg)], capture_output=True, text=True,
                              env=env, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:.0f} s"}
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-3:] if proc.stderr.strip() else [f"exit status {proc.returncode}"]
        return {"error": " | ".join(tail)}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _extrapolate(observed, transitions: int) -> float:
    """Storm's peak MB at ``transitions``: the line through the last two grids (one: proportional)."""
    if len(observed) == 1:
        (t0, m0), = observed
        return m0 * transitions / t0
    (t0, m0), (t1, m1) = observed[-2:]
    slope = max((m1 - m0) / (t1 - t0), m1 / t1 / 2)
    return m1 + slope * (transitions - t1)


def _available_mb() -> float:
    sys.path.insert(0, str(ROOT / "src"))
    from stochsynth._memory import available_memory_bytes

    return available_memory_bytes() / 2**20


def main(argv=None) -> int:
    import numpy as np

    from _stamp import machine_description

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", type=int, nargs="*", default=[20, 30, 40, 50, 60])
    parser.add_argument("--repeats", type=int, default=3, help="Storm checks per grid")
    parser.add_argument("--synth-repeats", type=int, default=7, help="stochsynth runs per grid")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "storm.md")
    parser.add_argument("--workdir", type=Path, default=None, help="where the exported files go (temporary)")
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="stochsynth-storm-", dir=args.workdir))
    rows, observed = [], []  # (transitions, Storm peak MB) of the grids run so far
    failed = []
    try:
        for n in args.cells:
            row = {"cells": n}
            rows.append(row)
            ours = work / f"ours-{n}.npy"
            row["stochsynth"] = _run(_SYNTH, [n, args.synth_repeats, TOLERANCE, str(ours)])
            print(n, "stochsynth", json.dumps(row["stochsynth"]), flush=True)
            directory = work / f"model-{n}"
            row["export"] = _run(_EXPORT, [n, str(directory)])
            print(n, "export", json.dumps(row["export"]), flush=True)
            if "error" in row["export"] or "error" in row["stochsynth"]:
                continue
            transitions = row["export"]["transitions"]
            if observed:
                estimate = 1.2 * _extrapolate(observed, transitions)
                row["storm_estimate_mb"] = estimate
                avail = _available_mb()
                if estimate > 0.5 * avail:
                    row["storm"] = {"skipped": f"estimated {estimate:,.0f} MB for Storm, {avail:,.0f} MB available"}
                    print(n, "storm skipped", row["storm"], flush=True)
                    shutil.rmtree(directory, ignore_errors=True)
                    break
            storm_values = work / f"storm-{n}.npy"
            row["storm"] = _run(_STORM, [str(directory / "model.tra"), str(directory / "model.lab"), args.repeats,
                                         STORM_PRECISION, str(storm_values)])
            print(n, "storm", json.dumps(row["storm"]), flush=True)
            shutil.rmtree(directory, ignore_errors=True)
            if "error" in row["storm"]:
                break
            observed.append((transitions, row["storm"]["peak_mb"]))
            sink = row["export"]["sink"]
            storm, mine = np.load(storm_values), np.load(ours)
            below, above = float(np.max(storm[:sink] - mine)), float(np.max(mine - storm[:sink]))
            row["max_abs_difference"] = max(below, above)
            row["storm_above_ours"], row["ours_above_storm"] = below, above
            default = np.load(str(ours).replace(".npy", "-default.npy"))
            row["max_abs_difference_default_tol"] = float(np.max(np.abs(storm[:sink] - default)))
            row["sink_value"] = float(storm[sink])
            if below > AGREEMENT or above > ABOVE or storm[sink] != 0.0:
                failed.append(f"{n}x{n}: Storm - stochsynth in [{-above:.2e}, {below:.2e}], allowed "
                              f"[{-ABOVE:g}, {AGREEMENT:g}] (sink value {storm[sink]})")
            # the next grid's files must fit the disk
            free_mb = shutil.disk_usage(work).free / 2**20
            if n != args.cells[-1]:
                nxt = args.cells[args.cells.index(n) + 1]
                guess = row["export"]["bytes"] / 2**20 * (nxt / n) ** 4
                if guess > 0.6 * free_mb:
                    rows.append({"cells": nxt, "storm": {"skipped": f"files of about {guess:,.0f} MB, "
                                                                    f"{free_mb:,.0f} MB free on disk"}})
                    break
    finally:
        shutil.rmtree(work, ignore_errors=True)
    machine = machine_description(dict(os.environ))
    text = _report(rows, machine, args, failed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    args.out.with_suffix(".json").write_text(json.dumps({"machine": machine, "rows": rows, "failed": failed}, indent=2))
    print(text)
    if failed:
        print("FAILED: " + "; ".join(failed), file=sys.stderr)
        return 1
    return 0


def _report(rows, machine, args, failed) -> str:
    from _stamp import stamp

    lines = [
        "# stochsynth against Storm on the same product MDP (benchmarks/bench_storm.py)",
        "",
        stamp("bench_storm.py"),
        "",
        f"`python benchmarks/bench_storm.py --repeats {args.repeats} --synth-repeats {args.synth_repeats}`.  "
        "Car park (sec. 7.1), tensor kernel, "
        "3 x 3 inputs, 3 DFA states, eps = delta = 0.  stochsynth, as the user waits: `build_abstraction` and "
        f"`synthesize` with its policy evaluation (the certified values), tolerance {TOLERANCE:g}, median of "
        f"{args.synth_repeats}; in brackets the time at the default tolerance 1e-6.  Storm (stormpy "
        f"{_stormpy_version()}): explicit engine, `build_model_from_explicit` on the exported files (every "
        "kernel entry, threshold 0), then `model_checking(Pmax=? [F \"accept\"])` with "
        f"`environments.sound()` (sound value iteration, relative precision {STORM_PRECISION:g}), median of "
        f"{args.repeats} checks.  Each side runs in its own fresh process; peak = peak RSS (VmHWM) of that "
        f"process.  Ratios are Storm time / stochsynth time (tolerance {TOLERANCE:g}).",
        "",
        "| cells | product states | transitions | stochsynth [s] | Storm build [s] | Storm check [s] | "
        "check / stochsynth | (build + check) / stochsynth | max abs difference | peak stochsynth / Storm [MB] |",
        "|---|---|---|---|---|---|---|---|---|---|",
        f"| | | | tol {TOLERANCE:g} (1e-6) | | | tol {TOLERANCE:g} (1e-6) | tol {TOLERANCE:g} (1e-6) "
        f"| tol {TOLERANCE:g} (1e-6) | |",
    ]
    for r in rows:
        n = r["cells"]
        s, e, st = r.get("stochsynth", {}), r.get("export", {}), r.get("storm", {})
        if "skipped" in st or "error" in st or "error" in s or "error" in e:
            why = st.get("skipped") or st.get("error") or s.get("error") or e.get("error")
            t = f"{s['time_s']:.3f} ({s['time_default_tol_s']:.3f})" if "time_s" in s else ""
            states = f"{e['states']:,}" if "states" in e else ""
            trans = f"{e['transitions']:,}" if "transitions" in e else ""
            lines.append(f"| {n}x{n} | {states} | {trans} | {t} | not run: {why} | | | | | |")
            continue
        t, t6 = s["time_s"], s["time_default_tol_s"]
        lines.append(
            f"| {n}x{n} | {e['states']:,} | {e['transitions']:,} | {t:.3f} ({s['time_default_tol_s']:.3f}) | "
            f"{st['build_s']:.2f} | {st['check_s']:.2f} | {st['check_s'] / t:.0f}x ({st['check_s'] / t6:.0f}x) | "
            f"{(st['build_s'] + st['check_s']) / t:.0f}x ({(st['build_s'] + st['check_s']) / t6:.0f}x) | "
            f"{r['max_abs_difference']:.1e} ({r['max_abs_difference_default_tol']:.1e}) | "
            f"{s['peak_mb']:.0f} / {st['peak_mb']:.0f} |")
    lines += ["", f"Every row: on every product state Storm's value is at most {AGREEMENT:g} above our certified "
              f"value (tolerance {TOLERANCE:g}) and never more than {ABOVE:g} (its own precision) below it; the "
              "sink's Storm value is 0." if not failed else "FAILED: " + "; ".join(failed)]
    lines += ["", "Targets (speed issue): " + "; ".join(_target_lines(rows))]
    return "\n".join(lines) + "\n"


def target_ratios(rows) -> dict[int, float | None]:
    """Storm's check time over ours on each grid of :data:`TARGET_RATIOS` (``None``: not run).

    Parameters
    ----------
    rows : list of dict
        The ``rows`` of ``storm.json``.
    """
    out: dict[int, float | None] = {}
    for n in TARGET_RATIOS:
        row = next((r for r in rows if r["cells"] == n and "check_s" in r.get("storm", {})), None)
        out[n] = None if row is None else row["storm"]["check_s"] / row["stochsynth"]["time_s"]
    return out


def _target_lines(rows) -> list[str]:
    out = []
    for n, ratio in target_ratios(rows).items():
        goal = TARGET_RATIOS[n]
        if ratio is None:
            out.append(f"{n}x{n}: not run")
            continue
        out.append(f"{n}x{n} check / stochsynth {ratio:.0f}x {'>=' if ratio >= goal else '<'} {goal:.0f}x: "
                   + ("met" if ratio >= goal else "MISSED"))
    return out


def _stormpy_version() -> str:
    try:
        import stormpy

        return stormpy.__version__
    except ImportError:
        return "not installed"


if __name__ == "__main__":
    sys.exit(main())

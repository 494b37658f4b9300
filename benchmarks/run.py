"""Benchmarks of stochsynth on the paper's cases, a naive baseline, a scaling study (issue 9) and the speed targets (issue 25).

Usage::

    python benchmarks/run.py [--quick] [--repeat N] [--out DIR] [--blas-threads K] [--cases ...]

Every measurement runs in a fresh subprocess (``--worker``), so peak resident memory
(``ru_maxrss`` at the end of the worker) and caches do not leak between cases.  "Time" is the
whole pipeline (abstraction + quantification + roadmap + synthesis), without the Python and
library import time, which is reported separately.  Writes ``benchmarks.json``,
``benchmarks.md`` and ``scaling.png`` to ``--out`` (default ``benchmarks/results``), and beside
them what the targets of issue 25 are measured by, each file stamped with the commit:

* with stormpy installed, the side-by-side comparison with Storm (``bench_storm.py``:
  ``storm.md``, ``storm.json``; 30x30 and 50x50, the quick run 30x30 only, one Storm check);
* ``stochsynth run package_delivery_syscore --json FILE`` end to end, imports included, in fresh
  processes (``field.time_case``): ``end_to_end.md``, ``end_to_end.json``;
* the policy evaluation's share of the synthesis (``bench_evaluation.py``: ``evaluation.md``,
  ``evaluation.json``; the quick run on :data:`EVALUATION_QUICK` only);
* heterogeneous against grid only (``bench_heterogeneous.py``: ``heterogeneous.md``,
  ``heterogeneous.json``).

``benchmarks.md`` opens with the section "Targets (issue 25)": per target the measured figure,
the target, met or missed.  ``--repeat`` (default 3, quick 1) is also the repeat count of the
end-to-end, evaluation and heterogeneous runs.

Not part of the test suite; ``make bench`` runs it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE / "results"

#: Cases of the full run; the quick run uses the same cases once.
CASE_NAMES = (
    "car_park_optimal", "car_park_surrogate", "package_delivery_optimal", "package_delivery_surrogate",
    "heterogeneous_48", "heterogeneous_180", "grid_only",
)
#: Scaling study: target cell counts (per dimension, ``n = round(N ** (1 / d))`` per axis).
SCALING_FULL = (1e4, 3e4, 1e5, 3e5, 1e6, 3e6, 1e7)
SCALING_QUICK = (1e4, 3e4, 1e5, 3e5)
BASELINE_FULL = (40, 50)
BASELINE_QUICK = (30,)
#: Grids of the Storm comparison (the speed issue's targets are at 30x30 and 50x50).
STORM_FULL = (30, 50)
STORM_QUICK = (30,)
#: The speed issue's end-to-end case and its target (``stochsynth run NAME --json FILE``, seconds).
END_TO_END_CASE, END_TO_END_TARGET_S = "package_delivery_syscore", 10.0
#: Cases of the quick run's policy-evaluation benchmark (the full run: all of ``bench_evaluation.CASES``).
EVALUATION_QUICK = ("car_park", "package_delivery_heterogeneous")


# ============================================================================================
# worker side (runs in a fresh interpreter)
# ============================================================================================
def _rss_bytes() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def _peak_bytes() -> int:
    import resource

    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024  # kB on Linux


def _import_libraries() -> float:
    """Import numpy, scipy, cvxpy and stochsynth; returns the seconds it took."""
    t0 = time.perf_counter()
    sys.path.insert(0, str(HERE))
    import cvxpy  # noqa: F401  (quantify imports it on first use)
    import numpy  # noqa: F401
    import scipy.sparse  # noqa: F401
    import scipy.stats  # noqa: F401

    import cases  # noqa: F401  (imports stochsynth)

    return time.perf_counter() - t0


def _profile_top(func, n_top: int = 8) -> tuple:
    """Run ``func`` under cProfile; returns its result and the top functions by own time."""
    import cProfile
    import pstats

    prof = cProfile.Profile()
    result = prof.runcall(func)
    stats = pstats.Stats(prof)
    rows = []
    for (path, line, name), (_cc, nc, tt, ct, _) in stats.stats.items():
        rows.append(dict(function=f"{Path(path).name}:{line}({name})", calls=int(nc),
                         tottime=float(tt), cumtime=float(ct)))
    rows.sort(key=lambda r: -r["tottime"])
    return result, rows[:n_top]


def _work_case(task: dict) -> dict:
    import cases

    def run():
        return cases.run_benchmark(task["name"])

    t0 = time.perf_counter()
    if task.get("profile"):
        (phases, info), top = _profile_top(run)
    else:
        (phases, info), top = run(), None
    return dict(time_s=time.perf_counter() - t0, phases=phases, info=info, profile=top)


def _work_baseline(task: dict) -> dict:
    import numpy as np

    import baseline
    from stochsynth.abstraction import Grid, InputGrid, build_abstraction
    from stochsynth.spec import scltl_to_dfa
    from stochsynth.synthesis import GridLayers, SynthesisProblem, Tolerance, synthesize
    from stochsynth.workflow import load_case

    case = load_case("car_park")
    n = int(task["cells"])
    grid = Grid(case.system.states, (n, n))
    inputs = InputGrid.from_box(case.system.inputs, case.grid.inputs)
    dfa = scltl_to_dfa(case.formula, atoms=case.regions.atoms)
    tol = case.synthesis.tolerance
    out = dict(cells=grid.n_cells, inputs=inputs.n_inputs, spec=case.formula, eps=0.0, delta=0.0)

    t0 = time.perf_counter()
    mats = baseline.naive_transition_matrices(case.system, grid, inputs)
    build = time.perf_counter() - t0
    V, iters, t_sweeps = baseline.naive_value_iteration(mats, dfa, case.regions, grid, case.system.C, tolerance=tol)
    out["baseline"] = dict(build_s=build, sweeps=iters, sweeps_s=t_sweeps, per_sweep_s=t_sweeps / iters,
                           total_s=build + t_sweeps, nnz=int(sum(P.nnz for P in mats)),
                           matrix_mb=sum(P.data.nbytes + P.indices.nbytes + P.indptr.nbytes for P in mats) / 2**20)
    del mats
    for kernel in ("exact", "tensor"):
        t0 = time.perf_counter()
        ab = build_abstraction(case.system, grid, inputs, kernel=kernel)
        build = time.perf_counter() - t0
        problem = SynthesisProblem(case.system, dfa, case.regions, grid=GridLayers(ab, eps=0.0, delta=0.0))
        res = synthesize(problem, termination=Tolerance(tol), progress=False)
        t = res.stats.timings
        sweeps = res.stats.sweeps
        entry = dict(build_s=build, sweeps=int(sweeps), sweeps_s=t["sweeps"],
                     per_sweep_s=t["sweeps"] / sweeps, synthesis_s=t["total"],
                     total_s=build + t["total"],
                     max_abs_diff_to_baseline=float(np.max(np.abs(res.fixed_point_values.grid[0] - V))))
        out[kernel] = entry
    # Same kernel (exact cell masses), same operator: the values must agree.
    diff = out["exact"]["max_abs_diff_to_baseline"]
    assert diff <= 1e-6, f"baseline and stochsynth (exact kernel) values differ by {diff:.3e} > 1e-6"
    assert out["exact"]["sweeps"] == out["baseline"]["sweeps"], "sweep counts differ"
    return out


def _scaling_system(dim: int):
    import numpy as np

    from stochsynth import Box, LinearStochasticSystem, RegionSet

    system = LinearStochasticSystem(0.9 * np.eye(dim), 0.5 * np.eye(dim), 0.5 * np.eye(dim),
                                    states=Box([-5.0] * dim, [5.0] * dim), inputs=Box([-1.0] * dim, [1.0] * dim))
    regions = RegionSet({"p": {"lower": [3.0] * dim, "upper": [5.0] * dim}})
    return system, regions


def _work_scaling(task: dict) -> dict:
    import numpy as np

    from stochsynth._memory import MB, SynthesisSizes, estimate_abstraction_bytes, estimate_synthesis_bytes
    from stochsynth.abstraction import Grid, InputGrid, build_abstraction
    from stochsynth.spec import scltl_to_dfa
    from stochsynth.synthesis import GridLayers, SynthesisProblem, synthesize

    dim, n = int(task["dim"]), int(task["n"])
    system, regions = _scaling_system(dim)
    grid = Grid(system.states, (n,) * dim)
    inputs = InputGrid.from_box(system.inputs, (3,) * dim)
    dfa = scltl_to_dfa("F p", atoms=regions.atoms)
    t0 = time.perf_counter()
    ab = build_abstraction(system, grid, inputs, kernel="tensor")
    build = time.perf_counter() - t0
    live = dfa.live_indices
    estimate = (estimate_abstraction_bytes(grid.n_cells, inputs.n_inputs, dim, kernel="tensor")
                + estimate_synthesis_bytes(SynthesisSizes(grid.n_cells, inputs.n_inputs, 1, len(dfa.states),
                                                          n_live=live.size),
                                           kernel="tensor", blurred_shape=ab.blurred_shape))
    times = []
    for _ in range(int(task["sweeps"])):  # one fixed-horizon sweep per call (it records the policy)
        problem = SynthesisProblem(system, dfa, regions, grid=GridLayers(ab, eps=0.0, delta=0.0), horizon=1)
        res = synthesize(problem, progress=False)
        times.append(res.stats.timings["sweeps"])
    return dict(dim=dim, n_axis=n, cells=grid.n_cells, halfwidth=list(ab.halfwidth), build_s=build,
                per_sweep_s=float(np.median(times)), sweep_times=times, estimate_mb=estimate / MB)


WORKERS = {"case": _work_case, "baseline": _work_baseline, "scaling": _work_scaling}


def worker_main(task_json: str, result_path: str) -> None:
    """Entry point of a measurement subprocess: run one task, write its JSON result."""
    task = json.loads(task_json)
    rss_start = _rss_bytes()
    import_s = _import_libraries()
    rss_imported = _rss_bytes()
    result = WORKERS[task["kind"]](task)
    result.update(import_s=import_s, rss_start_mb=rss_start / 2**20, rss_after_import_mb=rss_imported / 2**20,
                  peak_mb=_peak_bytes() / 2**20)
    Path(result_path).write_text(json.dumps(result))


# ============================================================================================
# driver side
# ============================================================================================
def run_worker(task: dict, *, env: dict, timeout: float = 900.0) -> dict:
    """Run ``task`` in a fresh interpreter; returns its result (or ``{"error": ...}``)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(task), str(out)]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
        if proc.returncode != 0 or not out.exists():
            return {"error": (proc.stderr or proc.stdout)[-2000:], "returncode": proc.returncode}
        return json.loads(out.read_text())


def _median(xs):
    s = sorted(xs)
    m = len(s) // 2
    return s[m] if len(s) % 2 else 0.5 * (s[m - 1] + s[m])


def bench_case(name: str, repeat: int, env: dict, profile: bool, log) -> dict:
    """``repeat`` fresh runs of one case (and one cProfile run): times, memory, phases."""
    runs = []
    for _ in range(repeat):
        r = run_worker({"kind": "case", "name": name}, env=env)
        if "error" in r:
            return {"error": r["error"]}
        runs.append(r)
    times = [r["time_s"] for r in runs]
    med = sorted(runs, key=lambda r: r["time_s"])[len(runs) // 2]
    phases = {k: _median([r["phases"].get(k, 0.0) for r in runs]) for k in med["phases"]}
    out = dict(time_median_s=_median(times), time_min_s=min(times), time_max_s=max(times), times_s=times,
               peak_mb_median=_median([r["peak_mb"] for r in runs]), peak_mb_max=max(r["peak_mb"] for r in runs),
               rss_after_import_mb=_median([r["rss_after_import_mb"] for r in runs]),
               import_s_median=_median([r["import_s"] for r in runs]), phases_median_s=phases, info=med["info"])
    if profile:
        p = run_worker({"kind": "case", "name": name, "profile": True}, env=env)
        out["profile"] = p.get("profile")
        out["profiled_time_s"] = p.get("time_s")
    log(f"  {name}: median {out['time_median_s']:.2f} s [{out['time_min_s']:.2f}, {out['time_max_s']:.2f}], "
        f"peak {out['peak_mb_max']:.0f} MB, sweeps {out['info'].get('sweeps')}")
    return out


def bench_baseline(sizes, env: dict, log) -> list:
    out = []
    for n in sizes:
        r = run_worker({"kind": "baseline", "cells": n}, env=env)
        if "error" in r:
            log(f"  baseline {n}x{n}: FAILED\n{r['error']}")
            out.append(dict(cells_axis=n, error=r["error"]))
            continue
        b, t, e = r["baseline"], r["tensor"], r["exact"]
        r["ratios"] = dict(
            build_tensor=b["build_s"] / max(t["build_s"], 1e-9), build_exact=b["build_s"] / max(e["build_s"], 1e-9),
            per_sweep_tensor=b["per_sweep_s"] / t["per_sweep_s"], per_sweep_exact=b["per_sweep_s"] / e["per_sweep_s"],
            total_tensor=b["total_s"] / t["total_s"], total_exact=b["total_s"] / e["total_s"],
        )
        r["cells_axis"] = n
        log(f"  baseline {n}x{n}: total {b['total_s']:.2f} s vs tensor {t['total_s']:.3f} s "
            f"(x{r['ratios']['total_tensor']:.0f}), exact {e['total_s']:.3f} s (x{r['ratios']['total_exact']:.0f}); "
            f"|dV| {e['max_abs_diff_to_baseline']:.1e}")
        out.append(r)
    return out


def _scaling_estimate_mb(dim: int, n: int) -> float:
    """Memory estimate (MB) of one scaling point, from the sizes alone (nothing allocated)."""
    from stochsynth._memory import MB, SynthesisSizes, estimate_abstraction_bytes, estimate_synthesis_bytes
    from stochsynth.abstraction import Grid
    from stochsynth.abstraction._normal import tail_halfwidth

    system, _ = _scaling_system(dim)
    grid = Grid(system.states, (n,) * dim)
    sigma = 0.5  # Bw = 0.5 I
    G = [c + 2 * tail_halfwidth(sigma, float(h), 1e-12) + 1 for c, h in zip(grid.cells, grid.h)]
    N, M = grid.n_cells, 3**dim
    total = estimate_abstraction_bytes(N, M, dim, kernel="tensor") + estimate_synthesis_bytes(
        SynthesisSizes(N, M, 1, 2, n_live=1), kernel="tensor", blurred_shape=G)
    return total / MB


def bench_scaling(sizes, env: dict, budget_mb: float, log) -> dict:
    """Time per sweep against cells, 2-D and 3-D; sizes over the memory budget are skipped."""
    out = {}
    for dim in (2, 3):
        points, skipped = [], []
        for N in sizes:
            n = max(2, int(round(N ** (1.0 / dim))))
            est = _scaling_estimate_mb(dim, n)
            if est > budget_mb:
                skipped.append(dict(cells=n**dim, estimate_mb=est, reason=f"estimate {est:.0f} MB > budget {budget_mb:.0f} MB"))
                log(f"  scaling {dim}-D n={n}: skipped (estimate {est:.0f} MB > budget {budget_mb:.0f} MB)")
                continue
            sweeps = 3 if n**dim >= 1e6 else 5
            r = run_worker({"kind": "scaling", "dim": dim, "n": n, "sweeps": sweeps}, env=env)
            if "error" in r:
                skipped.append(dict(cells=n**dim, reason="failed: " + r["error"][-300:]))
                log(f"  scaling {dim}-D n={n}: FAILED {r['error'][-300:]}")
                continue
            points.append(r)
            log(f"  scaling {dim}-D {r['cells']:>9} cells: {1e3 * r['per_sweep_s']:.1f} ms/sweep, "
                f"peak {r['peak_mb']:.0f} MB (estimate {r['estimate_mb']:.0f} MB + libraries)")
        out[str(dim)] = dict(points=points, skipped=skipped, exponent=_fit_exponent(points))
    return out


def _fit_exponent(points) -> dict | None:
    """Least-squares fit of ``log t = a + b log N``; ``b`` is the exponent."""
    import numpy as np

    if len(points) < 2:
        return None
    x = np.log([p["cells"] for p in points])
    y = np.log([p["per_sweep_s"] for p in points])
    b, a = np.polyfit(x, y, 1)
    tail = [p for p in points if p["cells"] >= 1e5]
    b_tail = float(np.polyfit(np.log([p["cells"] for p in tail]), np.log([p["per_sweep_s"] for p in tail]), 1)[0]) \
        if len(tail) >= 2 else None
    return dict(exponent=float(b), log_prefactor=float(a), exponent_from_1e5=b_tail)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="one run per case, small baseline and scaling, no profile")
    parser.add_argument("--repeat", type=int, default=None, help="runs per case (default 3, quick 1)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    parser.add_argument("--blas-threads", type=int, default=1,
                        help="OPENBLAS_NUM_THREADS of the workers (default 1; 0: leave the environment's). "
                             "On a loaded 2-core machine OpenBLAS worker threads spin and starve the main "
                             "thread (5-6x slower sweeps measured), so one thread is the robust default")
    parser.add_argument("--memory-budget-mb", type=float, default=None,
                        help="largest scaling point (default: half the available memory, at most 6 GB)")
    parser.add_argument("--cases", nargs="*", default=None, help="subset of cases")
    parser.add_argument("--worker", nargs=2, metavar=("TASK", "RESULT"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        worker_main(*args.worker)
        return 0
    return drive(args)


def bench_storm(cells, out: Path, log, *, quick: bool = False) -> tuple[str, dict]:
    """Storm beside stochsynth on the same product MDP (``bench_storm.py``).

    Returns a line saying how it went and Storm's check time over ours on the target grids
    (``bench_storm.target_ratios``; empty when it did not run).
    """
    import importlib.util

    if importlib.util.find_spec("stormpy") is None:
        log("storm: skipped (stormpy is not installed: pip install -e '.[test]')")
        return "skipped: stormpy is not installed", {}
    from bench_storm import main as storm_main
    from bench_storm import target_ratios

    log(f"storm: bench_storm.py on {', '.join(f'{n}x{n}' for n in cells)}")
    code = storm_main(["--cells", *map(str, cells), "--out", str(out / "storm.md"), *(["--repeats", "1"] if quick else [])])
    ratios = target_ratios(json.loads((out / "storm.json").read_text())["rows"])
    return ("agreed" if code == 0 else "FAILED: the values disagree (storm.md)"), ratios


def _bound(p) -> str:
    return "-" if p is None else f"{p:.6f}"


def bench_end_to_end(repeat: int, env: dict, out: Path, log) -> dict:
    """``stochsynth run END_TO_END_CASE --json FILE`` in fresh processes (``field.time_case``).

    Wall time of the whole command, imports included, and the child's peak RSS; writes
    ``end_to_end.md`` and ``end_to_end.json``.
    """
    from _stamp import stamp
    from field import time_case

    log(f"end to end: stochsynth run {END_TO_END_CASE} --json FILE, {repeat} fresh process(es)")
    try:
        timing = time_case(END_TO_END_CASE, repeat, env)
    except RuntimeError as exc:
        log(f"  FAILED: {exc}")
        return dict(case=END_TO_END_CASE, error=str(exc)[-2000:])
    report = timing.pop("report")
    timing.update(case=END_TO_END_CASE, target_s=END_TO_END_TARGET_S, probability_x0=report.get("probability_x0"),
                  certified=report.get("certified"), generated=stamp("run.py"))
    met = timing["time_s"] <= END_TO_END_TARGET_S
    log(f"  median {timing['time_s']:.1f} s {timing['times_s']}, peak {timing['peak_mb']:.0f} MB")
    lines = [f"# End to end: `stochsynth run {END_TO_END_CASE}`", "", timing["generated"], "",
             f"`stochsynth run {END_TO_END_CASE} --quiet --json FILE` (benchmarks/field.py's `time_case`), "
             f"{repeat} run(s), each in a fresh process: wall time of the whole command (imports, the synthesis, "
             "the case's closed-loop simulation and the JSON included) and the child's peak RSS (`ru_maxrss`).", "",
             "| time (s), median (min-max) | peak RSS (MB) | bound at x0 | certified |", "|---|---|---|---|",
             f"| {timing['time_s']:.2f} ({min(timing['times_s']):.2f}-{max(timing['times_s']):.2f}) | "
             f"{timing['peak_mb']:.0f} | {_bound(timing['probability_x0'])} | {'yes' if timing['certified'] else 'NO'} |",
             "",
             f"Target (speed issue): <= {END_TO_END_TARGET_S:g} s: {'met' if met else 'MISSED'}."]
    (out / "end_to_end.md").write_text("\n".join(lines) + "\n")
    (out / "end_to_end.json").write_text(json.dumps(timing, indent=1) + "\n")
    return timing


def bench_evaluation(cases, repeat: int, env: dict, out: Path, log) -> dict:
    """``bench_evaluation.py`` in a fresh process (it times in its own): ``evaluation.md`` and ``.json``."""
    log(f"policy evaluation: bench_evaluation.py on {', '.join(cases)}, {repeat} repeat(s)")
    cmd = [sys.executable, str(HERE / "bench_evaluation.py"), "--cases", *cases, "--repeats", str(repeat),
           "--out", str(out / "evaluation.md"), "--json", str(out / "evaluation.json")]
    code = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL).returncode  # its stderr: the log
    if code != 0:
        log(f"  FAILED (exit status {code}; its error above)")
        return dict(error=f"exit status {code}")
    rows = json.loads((out / "evaluation.json").read_text())["rows"]
    for row in rows:
        log(f"  {row['case']}: evaluation {row['accelerated_s']:.2f} s, optimal sweeps {row['solve_s']:.2f} s, "
            f"share {row['share']:.1%}")
    return dict(rows=rows)


def bench_heterogeneous(repeat: int, env: dict, out: Path, log) -> dict:
    """``bench_heterogeneous.py``: ``heterogeneous.md`` and ``.json``.

    In a process of its own, small when it forks its workers: a child's ``ru_maxrss`` starts at
    its parent's resident memory, which this driver's would raise above the workers' imports.
    """
    from bench_heterogeneous import ratios

    log(f"heterogeneous: bench_heterogeneous.py, {repeat} interleaved run(s) of each")
    cmd = [sys.executable, str(HERE / "bench_heterogeneous.py"), "--repeat", str(repeat),
           "--out", str(out / "heterogeneous.md")]
    code = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL).returncode  # its stderr: the log
    if code != 0:
        log(f"  FAILED (exit status {code}; its error above)")
        return dict(error=f"exit status {code}")
    result = ratios(json.loads((out / "heterogeneous.json").read_text()))
    log(f"  time {result['time']:.0%}, memory {result['memory']:.0%} of grid only")
    return result


def target_lines(results: dict, *, quick: bool) -> list[str]:
    """One line per target of issue 25: the measured figure, the target, met or missed."""
    from bench_evaluation import CASES as EVALUATION_CASES
    from bench_evaluation import target_line
    from bench_heterogeneous import MEMORY_TARGET, TIME_TARGET
    from bench_storm import TARGET_RATIOS

    def verdict(ok: bool) -> str:
        return "met" if ok else "MISSED"

    ratios = results.get("storm_ratios", {})
    storm = []
    for n, goal in TARGET_RATIOS.items():
        r = ratios.get(n)
        why = (results["storm"] if results["storm"].startswith("skipped") else
               "not in the quick run" if quick and n not in STORM_QUICK else "see storm.md")
        storm.append(f"{n}x{n} not run ({why})" if r is None else
                     f"{n}x{n} {r:.0f}x (target >= {goal:.0f}x): {verdict(r >= goal)}")
    lines = ["1. Storm's check over stochsynth's time to the certified values (`storm.md`): " + "; ".join(storm) + "."]
    e2e = results["end_to_end"]
    lines.append(f"2. `stochsynth run {END_TO_END_CASE} --json FILE`, fresh process, imports included "
                 "(`end_to_end.md`): " + (f"FAILED: {e2e['error'].strip().splitlines()[-1]}" if "error" in e2e else
                                          f"{e2e['time_s']:.1f} s, median of {len(e2e['times_s'])} run(s) (target <= "
                                          f"{END_TO_END_TARGET_S:g} s): {verdict(e2e['time_s'] <= END_TO_END_TARGET_S)}") + ".")
    ev = results["evaluation"]
    subset = (f"; the quick run: {len(ev['rows'])} of its {len(EVALUATION_CASES)} cases"
              if "rows" in ev and quick else "")
    figure = f"FAILED ({ev['error']})" if "error" in ev else target_line(ev["rows"])
    lines.append(f"3. Policy evaluation's share of the synthesis (`evaluation.md`, the unbounded cases of "
                 f"bench_evaluation.py{subset}): {figure}.")
    het = results["heterogeneous"]
    lines.append("4. Heterogeneous against grid only (`heterogeneous.md`): " + (
        f"FAILED ({het['error']})" if "error" in het else
        f"time {het['time']:.0%} (target <= {TIME_TARGET:.0%}): {verdict(het['time'] <= TIME_TARGET)}; peak memory "
        f"{het['memory']:.0%} (target <= {MEMORY_TARGET:.0%}): {verdict(het['memory'] <= MEMORY_TARGET)}") + ".")
    return lines


def drive(args) -> int:
    """Run every benchmark and write the results."""
    sys.path.insert(0, str(HERE.parent / "src"))
    from _stamp import machine_description
    from bench_report import write_markdown, write_plot
    from stochsynth._memory import MB, available_memory_bytes

    env = dict(os.environ)
    if args.blas_threads and args.blas_threads > 0:
        env["OPENBLAS_NUM_THREADS"] = env["OMP_NUM_THREADS"] = str(args.blas_threads)
    repeat = args.repeat or (1 if args.quick else 3)
    budget = args.memory_budget_mb or min(0.5 * available_memory_bytes() / MB, 6144.0)
    args.out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    def log(msg):
        print(msg, flush=True)

    results = dict(machine=machine_description(env), repeat=repeat, quick=bool(args.quick), cases={})
    log(f"cases ({repeat} run(s) each, fresh subprocess per run):")
    for name in args.cases or CASE_NAMES:
        results["cases"][name] = bench_case(name, repeat, env, profile=not args.quick, log=log)
    log("baseline (naive scipy.sparse value iteration, car park, eps = delta = 0):")
    results["baseline"] = bench_baseline(BASELINE_QUICK if args.quick else BASELINE_FULL, env, log)
    log(f"scaling (F p, tensor kernel, 3 inputs per axis; memory budget {budget:.0f} MB):")
    results["scaling"] = bench_scaling(SCALING_QUICK if args.quick else SCALING_FULL, env, budget, log)
    results["memory_budget_mb"] = budget
    results["storm"], results["storm_ratios"] = bench_storm(STORM_QUICK if args.quick else STORM_FULL, args.out, log,
                                                            quick=args.quick)
    results["end_to_end"] = bench_end_to_end(repeat, env, args.out, log)
    from bench_evaluation import CASES as EVALUATION_CASES

    results["evaluation"] = bench_evaluation(EVALUATION_QUICK if args.quick else EVALUATION_CASES, repeat, env,
                                             args.out, log)
    results["heterogeneous"] = bench_heterogeneous(repeat, env, args.out, log)
    results["targets"] = target_lines(results, quick=args.quick)
    log("targets (issue 25):\n" + "\n".join(results["targets"]))
    results["machine"]["load_average_end"] = os.getloadavg()
    results["wall_s"] = time.perf_counter() - t_start
    (args.out / "benchmarks.json").write_text(json.dumps(results, indent=1))
    write_plot(results, args.out / "scaling.png")
    write_markdown(results, args.out / "benchmarks.md")
    log(f"wrote {args.out / 'benchmarks.json'}, benchmarks.md, scaling.png in {results['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

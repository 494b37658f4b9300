"""The field's benchmarks (LTI and nonlinear) as shipped cases, run end to end, beside the published figures.

Usage::

    python benchmarks/field.py [--repeat 3] [--cases NAME ...] [--no-tradeoff]
                               [--out docs/field_benchmarks.md] [--json FILE]

For every shipped benchmark case (:data:`CASES`) the command ``stochsynth run NAME --json FILE``
is timed ``--repeat`` times, each in a fresh subprocess: wall time of the whole command
(imports included) and the child's peak resident memory (``ru_maxrss`` from ``os.wait4``); the
table gives the medians.  One more run in a fresh worker (``--worker``) computes what needs the
value arrays: for the integrator chains the share of the box ``[-10, 10]^n`` whose certified bound
is at least 0.8 (:func:`certified_share`).  The trade-off rows of the integrator chains
(:data:`TRADEOFF`) are case variants, one worker run each.  Writes the markdown table
``docs/field_benchmarks.md`` (published figures: ``docs/notes/benchmarks.md``).

Not part of the test suite.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
DEFAULT_OUT = ROOT / "docs" / "field_benchmarks.md"
DEFAULT_JSON = HERE / "results" / "field.json"
DEFAULT_REPRODUCTION = ROOT / "docs" / "reproduction.md"

#: The shipped benchmark cases, in table order.
CASES = ("bas4d", "bas4d_variance", "integrator_chain_2", "integrator_chain_3", "package_delivery_syscore",
         "van_der_pol", "patrol_robot")
#: Van der Pol target (issue 22): certified bound at x0, within 5 minutes end to end.
VDP_TARGET = 0.5
#: Patrol robot: the share of X whose certified bound is at least this (issue 22).
ROBOT_THRESHOLD = 0.9
#: The tag of a trade-off row measured after the reused ones.
LATER_RUN = " [later run]"
#: Certified share threshold of the integrator-chain figure (SReachTools ARCH 2020).
SHARE_THRESHOLD = 0.8
#: Best achievable share >= 0.8 for n = 2 (fine-grid dynamic programming, benchmarks note):
#: a certified share above it is unsound.
OPTIMAL_SHARE_N2 = 0.638
#: Time target of every shipped benchmark case (seconds, ``stochsynth run NAME``).
TIME_TARGET_S = 60.0
#: BAS 4-D target (standard-deviation reading): certified bound at x0 (the tight-certificates
#: issue; the field-benchmarks issue asked for 0.9).
BAS_TARGET = 0.99
#: Integrator chains: certified share within this fraction of SReachTools' figure.
SHARE_TOLERANCE = 0.10

SREACH = "SReachTools ARCH 2020 (sreachtools/ARCH2020, code/matfiles/results/table.csv)"
PUBLISHED = {
    "bas4d": dict(
        figure="lower bound 0.997837 at x3 = x4 = 20, 2.2-2.4 s", value=0.997837, time_s=(2.2, 2.4), source=SREACH,
        notes="std reading, c1 = 3.3378, band [19.5, 20.5]^2 at t = 0..6; also 0.969 of the 2-D safe area "
              "certified >= 0.8.  AMYTISS bas4d.cfg (variance reading, band +-1, U = [17, 20]): 0.99 in "
              "0.16 s, and IMPaCT BA_4d (same variant, 10 steps, 1,225 x 4 state-input pairs, 0.38 s) "
              "solve a different problem and are not comparable"),
    "bas4d_variance": dict(
        figure="about 0.26 (Monte Carlo of a simple feedback, benchmarks note); no tool publishes this "
               "exact variant", value=0.26, source="benchmarks note (ArchCompStochasticModels.jl cs1_bas reading)",
        notes="ArchCompStochasticModels.jl reads the numbers as variances with the +-0.5 band; AMYTISS and "
              "IMPaCT read variances too but widen the band to +-1"),
    "integrator_chain_2": dict(
        figure="share of [-10, 10]^2 certified >= 0.8: 0.629 (best achievable about 0.638)", value=0.629,
        source=SREACH, notes="best probability 0.9999"),
    "integrator_chain_3": dict(
        figure="share of the slice x3 = 0 of [-10, 10]^3 certified >= 0.8 (its area over 20^2): 0.596",
        value=0.596, source=SREACH,
        notes="SReachTools computes the set on the affine hull x3 = 0 (code/chainOfIntegrators.m: "
              "x_fixed_init = zeros, ratio_volume = 2-D area / (2 xmax_safe)^2), not in the 3-D box"),
    "package_delivery_syscore": dict(
        figure="no probability published; 'Expected runtime = approx 10 seconds' (MATLAB)", value=None,
        source="SySCoRe tutorial (BirgitVanHuijgevoort/SySCoRe-software, Tutorials/PackageDelivery.m)",
        notes="eps = 0.075, 400 x 400, 3 x 3 inputs"),
    "van_der_pol": dict(
        figure="no probability published; 'expected runtime = approx 60 minutes' (MATLAB: a PWA approximation "
               "on 41 x 41, 600 x 600 cells, eps = 0.1, its remainder sampled, not certified)", value=None,
        source="SySCoRe tutorial (BirgitVanHuijgevoort/SySCoRe-software, Tutorials/VanderPol.m)",
        notes="Bw = sqrt(0.2) I and X = [-3, 3]^2 as the benchmarks note reads SySCoRe 2.0; another snapshot "
              "of its files has Bw = 0.2 I and X = [-4, 4]^2"),
    "patrol_robot": dict(
        figure="no probability published; IMPaCT: 1,681 states x 441 inputs, abstraction 20.7 s (lower) / "
               "59.8 s (upper), synthesis 1,047-1,549 s on 2x AMD EPYC 7702", value=None,
        source="IMPaCT (Wooding et al. 2024, robot example) and AMYTISS code",
        notes="the origin lies in the obstacle (bound 0 by the specification); x0 = (0, -4) instead"),
}

#: Trade-off rows: (group, label, case, overrides).  Overrides are ``{section: {key: value or
#: None}}``; ``None`` deletes the key.  ``"__identity_output__"`` replaces the output map of an
#: integrator chain by ``C = I`` with the plain boxes (the same event; the default weighting D = I).
_LMI = {"relation": None}  # back to Lemma A.1's (eps, delta) relation (the paper's)
_CELL_START = {"start": None, "region": None}  # bas4d: x0's cell, on the grid of the whole X
#: bas4d's grid before the shipped one (x3, x4 on [27.75, 35.75], 9 inputs).
_BAS_80 = {"cells": [80, 80, 32, 32], "inputs": [9],
           "region": {"lower": [19.5, 19.5, 27.75, 27.75], "upper": [20.5, 20.5, 35.75, 35.75]}}
_NO_RELATION = {"__identity_output__": True, "grid": {"relation": None, "eps": [0.0], "delta": [[0.0]], "K": None}}
TRADEOFF = (
    ("chain", "reach, 2000^2, sub-lattice 2, 21 inputs (shipped)", "integrator_chain_2", {}),
    ("chain", "reach, 2000^2, sub-lattice 2, 9 inputs", "integrator_chain_2", {"grid": {"inputs": [9]}}),
    ("chain", "reach, 2000^2, sub-lattice 2", "integrator_chain_2", {"grid": {"inputs": [5]}}),
    ("chain", "reach, 1200^2, sub-lattice 2, 21 inputs", "integrator_chain_2", {"grid": {"cells": [1200, 1200]}}),
    ("chain", "reach, 1200^2, sub-lattice 2", "integrator_chain_2", {"grid": {"cells": [1200, 1200], "inputs": [5]}}),
    ("chain", "reach, 1000^2, tensor", "integrator_chain_2",
     {"grid": {"cells": [1000, 1000], "sublattice": 1, "inputs": [5]}}),
    ("chain", "reach, 2800^2, sub-lattice 2", "integrator_chain_2", {"grid": {"cells": [2800, 2800], "inputs": [5]}}),
    ("chain", "LMI, 1200^2, sub-lattice 2, K auto, eps 0.2", "integrator_chain_2",
     {"grid": {**_LMI, "cells": [1200, 1200], "inputs": [5], "eps": [0.2], "K": "auto"}}),
    ("chain", "LMI, 1200^2, sub-lattice 2, K auto, eps 0.2, optimize_D", "integrator_chain_2",
     {"grid": {**_LMI, "cells": [1200, 1200], "inputs": [5], "eps": [0.2], "K": "auto", "optimize_D": True}}),
    ("chain", "no relation (eps = 0, delta = 0: NOT a bound), 2000^2, sub-lattice 2, 5 inputs on U",
     "integrator_chain_2", {**_NO_RELATION, "grid": {**_NO_RELATION["grid"], "inputs": [5]}}),
    ("chain", "no relation (eps = 0, delta = 0: NOT a bound), 2000^2, sub-lattice 2, 21 inputs on U",
     "integrator_chain_2", _NO_RELATION),
    ("chain", "n = 3: reach, 300x300x71, sub-lattice 2, 3 inputs (shipped)", "integrator_chain_3", {}),
    ("chain", "n = 3: reach, 100^3, sub-lattice 2, 5 inputs", "integrator_chain_3",
     {"grid": {"cells": [100, 100, 100], "inputs": [5]}}),
    ("chain", "n = 3: reach, 200x200x41, sub-lattice 2, 3 inputs", "integrator_chain_3",
     {"grid": {"cells": [200, 200, 41]}}),
    ("chain", "n = 3: reach, 280x280x61, sub-lattice 2, 3 inputs", "integrator_chain_3",
     {"grid": {"cells": [280, 280, 61]}}),
    ("chain", "n = 3: LMI, 100^3, sub-lattice 2, 5 inputs, K auto, eps 0.5", "integrator_chain_3",
     {"grid": {**_LMI, "cells": [100, 100, 100], "inputs": [5], "eps": [0.5], "K": "auto"}}),
    ("chain", "n = 3, no relation (eps = 0, delta = 0: NOT a bound), 260x260x41, sub-lattice 2, 3 inputs on U",
     "integrator_chain_3", {**_NO_RELATION, "grid": {**_NO_RELATION["grid"], "cells": [260, 260, 41]}}),
    ("bas", "variance reading: 60x60x24x24, reach (shipped)", "bas4d_variance", {}),
    ("bas", "variance reading: 40x40x24x24, reach", "bas4d_variance", {"grid": {"cells": [40, 40, 24, 24]}}),
    ("bas", "variance reading: 25x25x24x24, reach", "bas4d_variance", {"grid": {"cells": [25, 25, 24, 24]}}),
    ("bas", "variance reading: 25x25x24x24, LMI eps 0.32 (delta = 0)", "bas4d_variance",
     {"grid": {**_LMI, "cells": [25, 25, 24, 24], "eps": [0.32]}}),
    ("bas", "120x120x22x29 (x3 on [30.25, 35.75], x4 on [28.5, 35.75]), 33 inputs, reach, point start (shipped)",
     "bas4d", {}),
    ("bas", "120x120x22x29, 17 inputs, reach, point start", "bas4d", {"grid": {"inputs": [17]}}),
    ("bas", "80x80x32x32 (x3, x4 on [27.75, 35.75]), 33 inputs, reach, point start", "bas4d",
     {"grid": {**_BAS_80, "inputs": [33]}}),
    ("bas", "80x80x32x32 (x3, x4 on [27.75, 35.75]), 9 inputs, reach, point start", "bas4d", {"grid": _BAS_80}),
    ("bas", "50x50x32x32 (x3, x4 on [27.75, 35.75]), 9 inputs, reach, point start", "bas4d",
     {"grid": {**_BAS_80, "cells": [50, 50, 32, 32]}}),
    ("bas", "80x80x32x32, 9 inputs, reach", "bas4d", {"grid": {**_CELL_START, **_BAS_80, "region": None}}),
    ("bas", "50x50x32x32, 9 inputs, reach", "bas4d",
     {"grid": {**_CELL_START, **_BAS_80, "region": None, "cells": [50, 50, 32, 32]}}),
    ("bas", "100x100x32x32, 9 inputs, reach", "bas4d",
     {"grid": {**_CELL_START, **_BAS_80, "region": None, "cells": [100, 100, 32, 32]}}),
    ("bas", "50x50x32x32, 9 inputs, LMI eps 0.168 (delta = 0)", "bas4d",
     {"grid": {**_LMI, **_CELL_START, "cells": [50, 50, 32, 32], "inputs": [9], "eps": [0.168]}}),
    ("bas", "50x50x32x32, 9 inputs, LMI eps 0.15", "bas4d",
     {"grid": {**_LMI, **_CELL_START, "cells": [50, 50, 32, 32], "inputs": [9], "eps": [0.15]}}),
    ("bas", "no relation (eps = 0, delta = 0: NOT a bound), 50x50x32x32, 9 inputs", "bas4d",
     {"grid": {**_LMI, **_CELL_START, "cells": [50, 50, 32, 32], "inputs": [9], "eps": [0.0], "delta": [[0.0]]}}),
)


# ============================================================================================
# what is computed from a result
# ============================================================================================
def cell_bounds(result) -> np.ndarray:
    """Certified bound at every cell centre from the cell's own values, shape ``(N,)``.

    For the centre ``c`` of cell ``i`` the DFA first reads ``L(C c)``: ``q = tau(q0, L(C c))``;
    the value is the best layer's ``values.grid[layer, q, i]`` (1 on accepting, 0 on trap
    states).  :meth:`SynthesisResult.probability` at ``c`` is at least this (it also tries the
    other related cells), so the count below is a lower bound on the cells it certifies.

    Parameters
    ----------
    result : SynthesisResult
        A result with a grid layer.
    """
    grid = result.grid
    dfa = result.dfa
    centres = grid.centers()
    letters = result.problem.regions.label(centres @ np.asarray(result.problem.system.C).T)
    q = np.asarray(dfa.table)[dfa.initial_index, letters]
    V = np.asarray(result.values.grid)
    return V[:, q, np.arange(grid.n_cells)].max(axis=0)


def certified_share(result, threshold: float = SHARE_THRESHOLD) -> float:
    """Share of the grid's cell centres whose certified bound is ``>= threshold``.

    The integrator chains grid exactly the box ``[-10, 10]^n`` with equal cells, so this is
    the share of the box (on the cell-centre lattice) that the published figure counts.

    Parameters
    ----------
    result : SynthesisResult
    threshold : float
    """
    return float(np.mean(cell_bounds(result) >= threshold))


def slice_share(result, threshold: float = SHARE_THRESHOLD) -> float:
    """Share of the slice ``x_3 = ... = x_n = 0`` of the box whose certified bound is ``>= threshold``.

    SReachTools' figure for ``n >= 3`` (``code/chainOfIntegrators.m`` of sreachtools/ARCH2020)
    is this one: the set is computed on the affine hull ``x_3 = ... = x_n = 0``
    (``x_fixed_init = zeros``) and its 2-D area is divided by ``20^2``.  The bound of a cell
    holds on the whole closed cell, so a point of the slice has the bound of a cell that
    contains it; where the slice runs along a face, the smaller of the two cells is taken.  For
    ``n = 2`` this is :func:`certified_share`.

    Parameters
    ----------
    result : SynthesisResult
    threshold : float
    """
    grid = result.grid
    bounds = cell_bounds(result).reshape(tuple(int(c) for c in grid.cells))
    for axis in range(grid.dim - 1, 1, -1):
        position = (0.0 - float(grid.lower[axis])) / float(grid.h[axis])
        nearest = round(position)
        cells = [nearest - 1, nearest] if abs(position - nearest) < 1e-9 else [int(np.floor(position))]
        cells = [c for c in cells if 0 <= c < grid.cells[axis]]
        if not cells:
            raise ValueError(f"the slice x{axis + 1} = 0 is outside the grid")
        bounds = bounds.take(cells, axis=axis).min(axis=axis)
    return float(np.mean(bounds >= threshold))


def edge_cells_check(result, system, *, cells: int = 12, runs: int = 1000, seed: int = 0) -> list[dict]:
    """The closed loop from the edge of the certified set: the cells with bounds just above 0.8.

    Up to ``cells`` cells of the slice (x3..xn = 0; the whole box for n = 2) whose bound is
    in [0.8, 0.85] (spread over that range), ``runs`` runs of the refined controller from one
    uniform point of each with x3..xn = 0.  A sound bound is below the upper end of the run's
    Clopper-Pearson interval, at 99% for all cells together (Bonferroni).

    Returns
    -------
    list of dict
        ``bound``, ``rate``, ``ci_low``, ``ci_high`` per cell.
    """
    from stochsynth import RefinedController, simulate

    grid = result.grid
    rng = np.random.default_rng(seed)
    bounds = cell_bounds(result)
    multi = np.stack(np.unravel_index(np.arange(grid.n_cells), tuple(int(c) for c in grid.cells)), axis=-1)
    lower, h = np.asarray(grid.lower, float), np.asarray(grid.h, float)
    # the cells a start on the slice is projected to (on a face: the one Grid.project picks)
    on_slice = np.all(multi[:, 2:] == grid.lattice_index(np.zeros(grid.dim))[2:], axis=1)
    edge = np.flatnonzero(on_slice & (bounds >= SHARE_THRESHOLD) & (bounds <= SHARE_THRESHOLD + 0.05))
    picked = edge[np.argsort(bounds[edge], kind="stable")][:: max(1, edge.size // cells)][:cells]
    controller = RefinedController(result)
    level = 1.0 - 0.01 / max(1, picked.size)  # 99% for all cells together (Bonferroni)
    out = []
    for cell in picked:
        x0 = lower + (multi[cell] + rng.uniform(0, 1, grid.dim)) * h
        x0[2:] = 0.0
        assert int(grid.project(x0[None, :])[0]) == cell
        sim = simulate(system, controller, x0, runs=runs, horizon=int(result.horizon), rng=rng)
        lo, hi = sim.interval(level=level)
        out.append(dict(bound=float(bounds[cell]), x0=x0.tolist(), rate=sim.rate, ci_low=float(lo), ci_high=float(hi)))
    return out


def apply_overrides(data: dict, overrides: dict) -> dict:
    """A copy of the decoded case file ``data`` with ``overrides`` applied (see :data:`TRADEOFF`).

    Parameters
    ----------
    data : dict
        Decoded TOML of a case.
    overrides : dict
        ``{section: {key: value or None}}``, plus ``"__identity_output__": True`` to use
        ``C = I`` with the regions as boxes.
    """
    data = copy.deepcopy(data)
    overrides = dict(overrides)
    if overrides.pop("__identity_output__", False):
        n = len(data["system"]["A"])
        data["system"]["C"] = np.eye(n).tolist()
        for name, bound in (("safe", 10.0), ("target", 8.0)):
            data["regions"][name] = {"lower": [-bound] * n, "upper": [bound] * n}
    for section, keys in overrides.items():
        table = data.setdefault(section, {})
        for key, value in keys.items():
            if value is None:
                table.pop(key, None)
            else:
                table[key] = value
    return data


# ============================================================================================
# worker side (a fresh interpreter per measurement)
# ============================================================================================
def _worker(case_name: str, overrides: dict, out: Path) -> None:
    import resource

    from stochsynth.workflow import parse_case, run_case, shipped_case_path

    path = shipped_case_path(case_name)
    data = apply_overrides(tomllib.loads(path.read_text(encoding="utf-8")), overrides)
    case = parse_case(data, source=f"{path} (variant)" if overrides else str(path), path=path)
    start = time.perf_counter()
    report = run_case(case, quiet=True)
    elapsed = time.perf_counter() - start
    # a point start bounds the formula from x0 only: its cells carry the sub-problem's values
    # (from x1, DFA re-rooted), which are not bounds of the formula from a cell
    point = report.bound.sub_problem is not None
    result = report.result.sub_result if point else report.result
    bounds = cell_bounds(result)
    x0 = report.bound.x0
    x0_cell = (None if x0 is None or point else int(np.ravel(result.grid.nearest_cell(np.asarray(x0)[None, :]))[0]))
    grid = report.grid
    sim = report.simulation
    row = dict(
        case=case_name, overrides=overrides, certified=report.certified,
        not_certified_because=list(report.not_certified_because),
        probability_x0=report.probability_x0, x0=list(x0) if x0 else None,
        eps=grid.eps, delta=grid.delta, deviation=grid.deviation, K=grid.K,
        cells=list(case.grid.cells), inputs=list(case.grid.inputs),
        kernel="robust" if grid.relation_used == "robust" else case.grid.kernel,
        sublattice=case.grid.sublattice, n_cells=int(case.grid.n_cells),
        share=slice_share(result) if case_name.startswith("integrator_chain") else None,
        volume_share=None if point else float(np.mean(bounds >= SHARE_THRESHOLD)),
        max_bound=None if point else float(bounds.max()),
        share_robot=None if point else float(np.mean(bounds >= ROBOT_THRESHOLD)),
        x0_cell_value=None if x0_cell is None else float(bounds[x0_cell]),
        simulation=None if sim is None else dict(runs=sim.runs, successes=sim.successes, rate=sim.rate,
                                                 ci_low=sim.ci_low, ci_high=sim.ci_high, horizon=sim.horizon),
        time_s=elapsed, peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    )
    if case_name.startswith("integrator_chain") and report.certified and not overrides:
        row["edge_cells"] = edge_cells_check(result, case.system)
    out.write_text(json.dumps(row) + "\n", encoding="utf-8")


def _run_child(argv: list[str], env: dict) -> tuple[float, float, int, str]:
    """Run ``argv``; wall seconds, the child's peak RSS (MB), exit code and stderr tail."""
    start = time.perf_counter()
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
    _, status, usage = os.wait4(proc.pid, 0)
    elapsed = time.perf_counter() - start
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    proc.stderr.close()
    return elapsed, usage.ru_maxrss / 1024.0, proc.returncode, err[-2000:]


def _stochsynth_command() -> list[str]:
    exe = Path(sys.executable).parent / "stochsynth"
    return [str(exe)] if exe.exists() else [sys.executable, "-c", "from stochsynth.cli.main import main; main()"]


def time_case(name: str, repeat: int, env: dict) -> dict:
    """``stochsynth run NAME`` ``repeat`` times in fresh processes: medians and the last JSON."""
    times, peaks = [], []
    report = None
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "report.json"
        for _ in range(repeat):
            elapsed, peak, code, err = _run_child(_stochsynth_command() + ["run", name, "--quiet", "--json", str(out)], env)
            if code != 0:
                raise RuntimeError(f"stochsynth run {name} failed ({code}):\n{err}")
            times.append(elapsed)
            peaks.append(peak)
            report = json.loads(out.read_text(encoding="utf-8"))
    return dict(times_s=times, time_s=statistics.median(times), peaks_mb=peaks,
                peak_mb=statistics.median(peaks), report=report)


def worker_run(name: str, overrides: dict, env: dict) -> dict:
    """One worker run of ``name`` with ``overrides`` (fresh process); its JSON row."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "row.json"
        argv = [sys.executable, str(Path(__file__).resolve()), "--worker", name,
                "--override", json.dumps(overrides), "--result", str(out)]
        elapsed, peak, code, err = _run_child(argv, env)
        if code != 0:
            return dict(case=name, overrides=overrides, error=err.strip().splitlines()[-1] if err.strip() else f"exit {code}")
        row = json.loads(out.read_text(encoding="utf-8"))
    row["process_time_s"], row["process_peak_mb"] = elapsed, peak
    return row


# ============================================================================================
# report
# ============================================================================================
def _f(x, digits=4) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float) and (abs(x) >= 1e-3 or x == 0):
        return f"{x:.{digits}f}"
    return f"{x:.2e}" if isinstance(x, float) else str(x)


def _delta(row) -> str:
    d = row.get("delta")
    return "n/a" if d is None else ", ".join(_f(v[0] if isinstance(v, list) else v, 4) for v in d)


def _grid_json(report: dict) -> dict:
    """The grid part of a ``stochsynth run --json`` document: its ``grid`` object (schema version 2),
    or the flat document itself (version 1, as in results written before it)."""
    if report.get("schema_version", 1) >= 2:
        return report.get("grid") or {}
    return report


def _sim(sim) -> str:
    if not sim:
        return "n/a"
    return (f"{sim['rate']:.4f} [{sim['ci_low']:.4f}, {sim['ci_high']:.4f}] "
            f"({sim['runs']} runs, {sim['horizon']} steps)")


def _sim_json(report) -> dict | None:
    s = report.get("simulation")
    if not s:
        return None
    return dict(rate=s["rate"], ci_low=s["ci_low"], ci_high=s["ci_high"], runs=s["runs"], horizon=s["horizon"])


def _ours(name: str, timing: dict, row: dict) -> str:
    if name == "integrator_chain_2":
        return f"share >= 0.8: {row['share']:.3f} (max bound {row['max_bound']:.4f})"
    if name.startswith("integrator_chain"):
        return (f"share >= 0.8 of the slice x3 = 0: {row['share']:.3f}; of the 3-D box: "
                f"{row['volume_share']:.3f} (max bound {row['max_bound']:.4f})")
    if name == "patrol_robot":
        return (f"{_f(timing['report']['probability_x0'])} at x0; share of X with bound >= {ROBOT_THRESHOLD}: "
                f"{row.get('share_robot', float('nan')):.3f}")
    return f"{_f(timing['report']['probability_x0'])} at x0"


def _targets(name: str, timing: dict, row: dict) -> list[str]:
    out = [f"time {timing['time_s']:.1f} s {'<' if timing['time_s'] < TIME_TARGET_S else '>='} "
           f"{TIME_TARGET_S:.0f} s: {'met' if timing['time_s'] < TIME_TARGET_S else 'MISSED'}"]
    if name == "bas4d":
        p = timing["report"]["probability_x0"]
        out.append(f"bound {p:.4f} {'>=' if p >= BAS_TARGET else '<'} {BAS_TARGET}: "
                   + ("met" if p >= BAS_TARGET else f"MISSED by {BAS_TARGET - p:.3f}"))
    if name == "van_der_pol":
        p = timing["report"]["probability_x0"]
        out.append(f"bound {p:.4f} {'>=' if p >= VDP_TARGET else '<'} {VDP_TARGET}: "
                   + ("met" if p >= VDP_TARGET else f"MISSED by {VDP_TARGET - p:.3f}"))
    if name.startswith("integrator_chain"):
        ref = PUBLISHED[name]["value"]
        low = (1 - SHARE_TOLERANCE) * ref
        share = row["share"]
        ok = share >= low
        out.append(f"share {share:.3f} vs >= {low:.3f} (within 10% of {ref}): "
                   + ("met" if ok else f"MISSED by {low - share:.3f} ({share / ref:.0%} of SReachTools')"))
        if name == "integrator_chain_2":
            out.append(f"share {share:.4f} {'>=' if share >= ref else '<'} {ref} (SReachTools' own): "
                       + ("met" if share >= ref else f"MISSED by {ref - share:.4f}"))
            out.append(f"share <= {OPTIMAL_SHARE_N2} (optimum): {'yes' if share <= OPTIMAL_SHARE_N2 else 'NO: UNSOUND'}")
        edge = row.get("edge_cells")
        if edge:
            ok = all(c["bound"] <= c["ci_high"] for c in edge)
            out.append(f"closed loop from {len(edge)} cells at the edge of the certified set (bounds "
                       f"{min(c['bound'] for c in edge):.3f}-{max(c['bound'] for c in edge):.3f}, "
                       f"{'x3 = 0, ' if len(edge[0]['x0']) > 2 else ''}1000 runs each): rates "
                       f"{min(c['rate'] for c in edge):.3f}-{max(c['rate'] for c in edge):.3f}, every bound below "
                       f"its upper end (99% for all cells together): {'yes' if ok else 'NO'}")
    sim = _sim_json(timing["report"])
    p = timing["report"]["probability_x0"]
    if sim is not None and p is not None:
        out.append(f"bound at x0 <= closed-loop upper {sim['ci_high']:.4f}: {'yes' if p <= sim['ci_high'] else 'NO'}")
    return out


def results_table(timings: dict, rows: dict) -> list[str]:
    """The results table (one row per shipped case) and its note, as markdown lines."""
    lines = ["| case | our certified result | closed loop of our controller, 99% Clopper-Pearson "
             "| time (s), median (min-max) | peak RSS (MB) | published | source |",
             "|---|---|---|---|---|---|---|"]
    for name, timing in timings.items():
        row = rows.get(name, {})
        pub = PUBLISHED[name]
        lines.append(f"| `{name}` | {_ours(name, timing, row)} | {_sim(_sim_json(timing['report']))} | "
                     f"{timing['time_s']:.1f} ({min(timing['times_s']):.1f}-{max(timing['times_s']):.1f}) | "
                     f"{timing['peak_mb']:.0f} | {pub['figure']} | {pub['source']} |")
    return lines + ["", "Closed loop: the controller of the same run, simulated from x0 for the specification's "
                    "horizon, or for the steps its case file gives (1000 for the unbounded package delivery, whose "
                    "bound holds for success at some step, with no step count); a certified bound must not exceed "
                    "the upper end of the interval."]


def target_lines(timings: dict, rows: dict) -> list[str]:
    """One bullet per shipped case: the issue's targets, met or missed by how much."""
    return [f"- `{name}`: " + "; ".join(_targets(name, timing, rows.get(name, {}))) + "."
            for name, timing in timings.items()]


#: The section of ``docs/reproduction.md`` that :func:`reproduction_section` writes.
REPRODUCTION_HEADING = "## The field's benchmarks"


def _remeasured_note(remeasured: dict) -> str:
    """``"; re-measured later: NAME (date), ..."`` for the cases run again on a reused measurement."""
    if not remeasured:
        return ""
    return "; re-measured later: " + ", ".join(f"`{name}` ({date})" for name, date in sorted(remeasured.items()))


def reproduction_section(measured: dict | None) -> str:
    """The field-benchmark section of ``docs/reproduction.md`` (with the table of ``measured``).

    Parameters
    ----------
    measured : dict or None
        The JSON that :func:`main` writes (``benchmarks/results/field.json``); without it only
        the text.
    """
    lines = [REPRODUCTION_HEADING, "",
             "The standard benchmarks of the field are shipped as case files, each with its sources and "
             "conventions in its header comment: `bas4d` (BAS 4-D, ARCH-COMP CS1, noise as standard deviations, "
             "SReachTools' reading), `bas4d_variance` (the same numbers read as variances), `integrator_chain_2`, "
             "`integrator_chain_3` (SReachTools ARCH 2020: safe at t = 0..4, target at t = 5) and "
             "`package_delivery_syscore` (the SySCoRe tutorial); the nonlinear `van_der_pol` (SySCoRe's "
             "tutorial) and `patrol_robot` (AMYTISS/IMPaCT) through the robust abstraction "
             "([theory](theory/nonlinear.md)).  `python benchmarks/field.py` runs them "
             "(`stochsynth run NAME`, median of 3 fresh processes) and writes "
             "[`field_benchmarks.md`](field_benchmarks.md): the trade-offs (grid, kernel, relation), the BAS "
             "standard-deviation/variance comparison and the parameters of each case."]
    if measured:
        m = measured["machine"]
        when = measured.get("generated", "an earlier run") + _remeasured_note(measured.get("remeasured", {}))
        lines += ["", f"Measured on {when} ({m['cpu']}, {m['cores']} cores, "
                  f"load average at the start {', '.join(f'{v:.2f}' for v in m['load_average_start'])}):", "",
                  *results_table(measured["timings"], measured["rows"]), "", "Targets of the issue:", "",
                  *target_lines(measured["timings"], measured["rows"])]
    return "\n".join(lines)


def write_reproduction_section(path: Path, measured: dict) -> None:
    """Replace the field-benchmark section of ``path`` (to the next ``## `` heading) by a new one."""
    text = path.read_text(encoding="utf-8")
    start = text.find(REPRODUCTION_HEADING)
    if start < 0:
        head, tail = text.rstrip("\n") + "\n\n", ""
    else:
        end = text.find("\n## ", start + len(REPRODUCTION_HEADING))
        head, tail = text[:start], "" if end < 0 else text[end:].lstrip("\n")
    section = reproduction_section(measured)
    path.write_text(head + section + ("\n\n" + tail if tail else "\n"), encoding="utf-8")


def write_markdown(path: Path, machine: dict, env_note: str, timings: dict, rows: dict, tradeoff: list,
                   reused: str | None = None) -> None:
    """Write the field-benchmark table (``reused``: when the measurements come from an earlier run)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _stamp import stamp
    lines = ["# The field's benchmarks: stochsynth beside the published figures", "",
             stamp("field.py") + " Definitions, conventions and published numbers: `docs/notes/benchmarks.md`; "
             "the parameters and their reasons are in the header comment of each case file "
             "(`src/stochsynth/cases/`).", "",
             "Machine: " + f"{machine['cpu']}, {machine['cores']} cores, "
             f"{machine['ram_gb']:.0f} GB RAM, Python {machine['python']}, numpy {machine['numpy']}, "
             f"scipy {machine['scipy']}, BLAS {machine['blas']} ({env_note}); load average at the start "
             f"{', '.join(f'{v:.2f}' for v in machine['load_average_start'])} (a shared machine). "
             "Time: median wall time of `stochsynth run NAME` (the whole command, imports included) over "
             f"{len(next(iter(timings.values()))['times_s']) if timings else 0} runs, each in a fresh "
             "process; memory: the median of the child's peak resident set size.", "",
             *([f"Measurements reused from an earlier run ({reused}); rows marked [later run] were measured "
                "afterwards, on the same machine.", ""] if reused else []),
             "## Results", "", *results_table(timings, rows), "", "## Targets", "", *target_lines(timings, rows),
             "", "## Parameters of the shipped cases", "",
              "| case | grid | kernel | inputs | eps | deviation | delta per step | K |", "|---|---|---|---|---|---|---|---|"]
    for name, timing in timings.items():
        rep, row = _grid_json(timing["report"]), rows.get(name, {})
        cells = "x".join(str(c) for c in row.get("cells", [])) or "?"
        kernel = row.get("kernel", "?") + (f", sub-lattice {row['sublattice']}" if row.get("sublattice", 1) > 1 else "")
        K = rep.get("K")
        lines.append(f"| `{name}` | {cells} | {kernel} | {'x'.join(str(i) for i in row.get('inputs', []))} | "
                     f"{', '.join(_f(e, 3) for e in (rep.get('eps') or []))} | "
                     f"{', '.join(_f(v, 4) for v in (rep.get('deviation') or []))} | {_delta(rep)} | "
                     f"{'none' if K is None else np.round(np.asarray(K), 3).tolist()} |")
    if "bas4d" in timings and "bas4d_variance" in timings:
        s, v = timings["bas4d"]["report"], timings["bas4d_variance"]["report"]
        lines += ["", "## BAS 4-D: the noise read as standard deviations or as variances", "",
                  "The numbers (0.0774, 0.0774, 0.3872, 0.3098) are standard deviations for SReachTools and SySCoRe "
                  "(`Bw = diag(...)`, file `bas4d`) and variances for ArchCompStochasticModels.jl, AMYTISS and "
                  "IMPaCT (`noise_cov = diag(...)`, file `bas4d_variance`; the standard deviations are then "
                  "0.278, 0.278, 0.622, 0.557).  Same A, B, c, U, band and x0.", "",
                  "| reading | certified bound at x0 | closed loop | published / reference |", "|---|---|---|---|",
                  f"| standard deviations | {_f(s['probability_x0'])} | {_sim(_sim_json(s))} | 0.997837 (SReachTools); "
                  "about 0.9997 (simple feedback, Monte Carlo, note) |",
                  f"| variances | {_f(v['probability_x0'])} | {_sim(_sim_json(v))} | about 0.26 (simple feedback, "
                  "Monte Carlo, note) |", "",
                  "Under the variance reading the zone temperatures have standard deviation 0.28 per step against "
                  "a band of half width 0.5: even the best controller keeps them in the band for 6 steps with "
                  "probability about 0.26, and every label margin takes a visible share of what is left."]
    if "van_der_pol" in timings or "patrol_robot" in timings:
        lines += ["", "## Nonlinear benchmarks: definitions and sources", "",
                  "Both run through the robust abstraction ([theory](theory/nonlinear.md)): the state is in its "
                  "cell, the mean in the cell's rigorous enclosure of f (a second-order Taylor form with an "
                  "interval Hessian, outward rounding), every step takes the worst mean of that box; no "
                  "simulation relation and no delta.  Peers abstract these systems differently (SySCoRe: a PWA "
                  "approximation with a sampled remainder; IMPaCT and AMYTISS: interval MDPs of grid points), "
                  "and none publishes a probability for them, so the comparison is of model size and time.", "",
                  "| case | dynamics | noise | X, U | specification, x0 | source |", "|---|---|---|---|---|---|",
                  "| `van_der_pol` | x1+ = x1 + 0.1 x2, x2+ = x2 + 0.1 (-x1 + (1 - x1^2) x2) + u | Bw = sqrt(0.2) I "
                  "| [-3, 3]^2, [-1, 1] | p1 U p2, P1 = X, P2 = [-1.4, -0.7] x [-2.9, -2.0]; x0 = (-1, 1) | "
                  "SySCoRe's tutorial `Tutorials/VanderPol.m` as the benchmarks note reads version 2.0 (another "
                  "snapshot of its files has Bw = 0.2 I and X = [-4, 4]^2); several peers' files write "
                  "(1 - x1)^2 x2, another system |",
                  "| `patrol_robot` | x+ = x + 2 u1 [cos u2, sin u2] | covariance 0.75 I | [-10, 10]^2, [-1, 1]^2 | "
                  "(inside & !obstacle) U target, target [5, 8]^2, obstacle [-1.5, 1.5]^2; x0 = (0, -4) (the "
                  "origin lies in the obstacle: bound 0 by the specification) | AMYTISS and IMPaCT code "
                  "(IMPaCT's paper writes 10 u1); IMPaCT's model sizes 1,681 states x 441 inputs |"]
    chain = [(label, row) for group, label, row in tradeoff if group == "chain"]
    bas = [(label, row) for group, label, row in tradeoff if group == "bas"]
    if chain:
        lines += ["", "## Integrator chains: the trade-off", "",
                  "Share: cells whose centre's certified bound (the cell's own value at the DFA state reached "
                  "after reading the centre's label, best layer; `benchmarks/field.py: certified_share`) is "
                  ">= 0.8, over all cells of the grid on [-10, 10]^n; for n = 3 the published figure is that "
                  "of the slice x3 = 0 (`slice_share`: SReachTools computes its set on the affine hull x3 = 0 "
                  "and divides the 2-D area by 20^2), and the share of the 3-D box is in the next column.  "
                  "Deviation: the kernel's per-axis bound "
                  "(tensor: a cell; with a k-sub-lattice h/2 + h/(2k)); 5 steps lose up to 5 delta.  Each row "
                  "is one run in a fresh process (time: `run_case` without the imports).",
                  "",
                  "| variant | cells | deviation | eps | delta per step | K | share >= 0.8 (n = 3: slice x3 = 0) "
                  "| share of the 3-D box | bound at x0 | time (s) | peak RSS (MB) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for label, row in chain:
            if "error" in row:
                lines.append(f"| {label} | | | | | | error: {row['error']} | | | | |")
                continue
            K = row.get("K")
            share = f"{row['share']:.3f}" + ("" if row["certified"] else " (not certified)")
            volume = "" if len(row["cells"]) < 3 else f"{row['volume_share']:.3f}"
            at_x0 = (_f(row["probability_x0"]) if row["certified"] else
                     f"{_f(row.get('x0_cell_value'))} (x0's cell, not a bound)")
            dev = ", ".join(_f(v, 3) for v in row["deviation"]) if row.get("deviation") else "n/a"
            lines.append(f"| {label} | {row['n_cells']:,} | {dev} | "
                         f"{_f(row['eps'][0], 3)} | {_delta(row)} | "
                         f"{'none' if K is None else np.round(np.asarray(K), 2).tolist()} | {share} | {volume} | "
                         f"{at_x0} | {row['time_s']:.1f} | {row['peak_mb']:.0f} |")
        lines += ["", "eps: Lemma A.1's precision; for the reach relation (delta = 0, "
                  "`docs/theory/reach_relation.md`) the largest label margin, at the last step.  Under Lemma A.1 "
                  "the chains pay delta every step: the Jordan block of A contracts only through an interface "
                  "gain and a weighting D that couples the axes (optimize_D), and 5 steps lose up to 5 delta; for "
                  "n = 3 the single input is too weak (B = [1.7e-4, 0.005, 0.1]), delta stays near the "
                  "total-variation distance between the noise and its shift by the deviation, and a share > 0 "
                  "would need delta < 0.04: some 1250^3 = 2e9 cells.  The reach relation pays no delta; its "
                  "price is the margin, the snap errors of 5 steps added up without contraction (n = 3, shipped "
                  "grid: 0.40, 0.57, 1.20 at t = 5, about 6 of its cells on x1).  For n = 3 the axis that costs "
                  "the most is x1, which the input cannot move (B1 = 1.7e-4), so the shipped grid is fine on "
                  "x1, x2 and coarse on x3; this also costs the share of the 3-D box, whose x3 margin is large.  "
                  "The rows without a relation are the abstraction's own share (not a bound): what the grid "
                  "could give."]
    if bas:
        lines += ["", "## BAS 4-D: the trade-off", "",
                  "One run per row in a fresh process (time: `run_case` without the imports; single runs on a "
                  "shared machine whose load varied, so the times scatter: the shipped case's 3-run median is "
                  "in the results table).", "",
                  "| variant | deviation | eps | delta per step | bound at x0 | closed loop | time (s) | peak RSS (MB) |",
                  "|---|---|---|---|---|---|---|---|"]
        for label, row in bas:
            if "error" in row:
                lines.append(f"| {label} | | | error: {row['error']} | | | | |")
                continue
            dev = ", ".join(_f(v, 3) for v in row["deviation"]) if row.get("deviation") else "n/a"
            bound = (_f(row["probability_x0"]) if row["certified"] else
                     f"{_f(row.get('x0_cell_value'))} (value of x0's cell, not a bound)")
            lines.append(f"| {label} | {dev} | {_f(row['eps'][0], 3)} | {_delta(row)} | {bound} | "
                         f"{_sim(row.get('simulation'))} | {row['time_s']:.1f} | {row['peak_mb']:.0f} |")
        lines += ["", "Lemma A.1 needs the relation ||x - xh||_D <= eps to be invariant; the zone errors contract "
                  "only by the factor ~0.69 per step (A is stable, but a single input drives both zones, so K "
                  "does not help), so delta = 0 needs eps >= 0.167 with 50 cells on the band, and smaller eps "
                  "pays delta every step.  The labels then use only [19.5 + eps, 20.5 - eps], and the closed "
                  "loop sits about 0.2 off centre (x1 ~ 20.2, x2 ~ 19.8: one input for two zones), so every 0.01 "
                  "of eps costs a visible share of the bound.  The reach relation (delta = 0) starts from the "
                  "half cell and grows with the snap errors step by step: with the cell start its margin at "
                  "t = 6 is 0.074 on 80x80x32x32 (mostly the 0.5 cell of x3, x4 reaching the zones through "
                  "A13 = 0.026 every step).  The shipped case takes the first step exactly from x0 (point "
                  "start, `docs/theory/reach_relation.md` section 5), so its grid covers x3, x4 only where "
                  "they go from t = 1 on ([27.75, 35.75], cells of 0.25): margin 0.052.  The row without a "
                  "relation shows what the grid itself could give."]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timed runs per case (default 3)")
    parser.add_argument("--cases", nargs="*", default=list(CASES), help="shipped case names")
    parser.add_argument("--no-tradeoff", action="store_true", help="skip the integrator trade-off rows")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="markdown file to write")
    parser.add_argument("--json", default=str(DEFAULT_JSON), help="raw measurements as JSON (default %(default)s)")
    parser.add_argument("--reproduction", default=str(DEFAULT_REPRODUCTION),
                        help="markdown whose field-benchmark section gets the results table (default %(default)s)")
    parser.add_argument("--reuse", help="JSON of an earlier run: take its measurements, run only what it lacks")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--override", default="{}", help=argparse.SUPPRESS)
    parser.add_argument("--result", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        _worker(args.worker, json.loads(args.override), Path(args.result))
        return 0
    sys.path.insert(0, str(HERE))
    from _stamp import machine_description

    env = dict(os.environ)
    machine = current = machine_description(env)
    env_note = f"OPENBLAS_NUM_THREADS={env.get('OPENBLAS_NUM_THREADS', 'unset')}"
    timings, rows, old_tradeoff, remeasured = {}, {}, {}, {}
    if args.reuse:
        old = json.loads(Path(args.reuse).read_text(encoding="utf-8"))
        timings, rows, machine = old["timings"], old["rows"], old["machine"]
        old.setdefault("generated", time.strftime("%Y-%m-%d %H:%M", time.localtime(Path(args.reuse).stat().st_mtime)))
        # keyed by the label without its "[later run]" tag, so a reused later row is not run again
        old_tradeoff = {entry[1].removesuffix(LATER_RUN): entry[2] for entry in old["tradeoff"] if len(entry) == 3}
        remeasured = dict(old.get("remeasured", {}))
    for name in args.cases:
        if name in timings and name in rows:
            continue
        print(f"[field] {name}: {args.repeat} timed runs of stochsynth run", file=sys.stderr, flush=True)
        timings[name] = time_case(name, args.repeat, env)
        print(f"[field] {name}: times {[round(t, 1) for t in timings[name]['times_s']]}", file=sys.stderr, flush=True)
        rows[name] = worker_run(name, {}, env)
        if args.reuse:  # the reused rows' machine is the old one: say on which this row ran
            remeasured[name] = f"{time.strftime('%Y-%m-%d %H:%M')} on {current['cpu']}"
    tradeoff = []
    if not args.no_tradeoff:
        for group, label, name, overrides in TRADEOFF:
            if name not in args.cases:
                continue
            if label in old_tradeoff and "error" not in old_tradeoff[label]:
                old_label = next(e[1] for e in old["tradeoff"] if e[1].removesuffix(LATER_RUN) == label)
                tradeoff.append((group, old_label, old_tradeoff[label]))
                continue
            print(f"[field] trade-off: {label}", file=sys.stderr, flush=True)
            tag = LATER_RUN if args.reuse else ""
            tradeoff.append((group, label + tag, worker_run(name, overrides, env)))
    timings = {name: timings[name] for name in args.cases}
    reused = None if not args.reuse else old.get("generated") + _remeasured_note(remeasured)
    write_markdown(Path(args.out), machine, env_note, timings, rows, tradeoff, reused=reused)
    measured = dict(generated=old.get("generated") if args.reuse else time.strftime("%Y-%m-%d %H:%M"),
                    machine=machine, timings=timings, rows=rows, tradeoff=tradeoff, remeasured=remeasured)
    if args.json:
        Path(args.json).write_text(json.dumps(measured, indent=2, default=str) + "\n")
    if args.reproduction and set(args.cases) == set(CASES):
        write_reproduction_section(Path(args.reproduction), json.loads(json.dumps(measured, default=str)))
    print(f"[field] wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``relation = "auto"``'s fallback to the paper's relation, measured (issue 21, reach_relation.md section 9).

Usage::

    python benchmarks/fallback.py [--out benchmarks/results/fallback.md] [--runs 2000]

Part 1, the refused regime (the delta = 0 relation refused: an unstable ``A`` whose input moves
the state by less than a snap error per step): the fallback's bound at x0 beside every relation
it chose from, each run as its own ``relation = "lmi"`` case (the ladder together, each rung
alone), and the closed loop of the fallback's controller; the fallback's time.

Part 2, where the delta = 0 relation is not refused: that relation alone (``relation = "reach"``),
the best of the same candidates (each as its own ``"lmi"`` case), and what ``"auto"`` gives (the
paper's relation computed beside a weak delta = 0 relation, the larger bound kept).

Part 3: the share of the narrowest region the delta = 0 relation's margins take in every shipped
case the default relation runs (below 0.5: the paper's relation is not computed beside it).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from stochsynth.abstraction import Grid
from stochsynth.abstraction.kernels import kernel_deviation
from stochsynth.similarity import lmi_precisions
from stochsynth.workflow import load_case, parse_case, run_case, shipped_cases

HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE / "results" / "fallback.md"
CAR_PARK_REGIONS = {"p1": {"lower": [3.0, -1.0], "upper": [5.0, 0.0]}, "p2": {"lower": [3.0, 0.0], "upper": [5.0, 1.0]}}


def plane(*, a=1.02, b=0.045, bw=0.3, cells=101, kernel="exact", x0=(2.5, -0.5), formula="!p2 U p1",
          horizon=None) -> dict:
    """Section 9's refused system ``x+ = a x + b u + bw w`` on [-5, 5]^2, U = [-1, 1]^2, the car park's regions."""
    data = {"name": f"plane a={a} b={b} bw={bw} {kernel} {cells}x{cells}", "x0": list(x0),
            "system": {"A": (a * np.eye(2)).tolist(), "B": (b * np.eye(2)).tolist(), "Bw": (bw * np.eye(2)).tolist(),
                       "states": {"lower": [-5.0, -5.0], "upper": [5.0, 5.0]},
                       "inputs": {"lower": [-1.0, -1.0], "upper": [1.0, 1.0]}},
            "regions": CAR_PARK_REGIONS, "spec": {"formula": formula},
            "grid": {"cells": [cells, cells], "inputs": [3, 3], "kernel": kernel},
            "synthesis": {"tolerance": 1e-6, "max_iterations": 3000}}
    if horizon is not None:
        data["spec"]["horizon"] = horizon
    return data


def line(*, bw=0.6, x0=1.0, horizon=None) -> dict:
    """The test's 1-D system ``x+ = 1.1 x + 0.1 u + bw w`` on [-5, 5], U = [-1, 1], 50 exact cells."""
    data = {"name": f"line bw={bw}", "x0": [x0],
            "system": {"A": [[1.1]], "B": [[0.1]], "Bw": [[bw]], "states": {"lower": [-5.0], "upper": [5.0]},
                       "inputs": {"lower": [-1.0], "upper": [1.0]}},
            "regions": {"goal": {"lower": [3.0], "upper": [4.0]}, "bad": {"lower": [4.0], "upper": [5.0]}},
            "spec": {"formula": "!bad U goal"}, "grid": {"cells": [50], "inputs": [5], "kernel": "exact"},
            "synthesis": {"tolerance": 1e-7, "max_iterations": 3000}}
    if horizon is not None:
        data["spec"]["horizon"] = horizon
    return data


def car_park(cells=81) -> dict:
    data = plane(a=0.9, b=0.5, bw=float(np.sqrt(0.5)), cells=cells, kernel="tensor", x0=(-2.0, 2.0))
    data["name"] = f"car park {cells}x{cells}"
    return data


def candidates(data: dict) -> list[list[float]]:
    """The precisions the fallback chooses from for this case: the ladder together, then each rung."""
    case = parse_case(data)
    g = case.grid
    choice = lmi_precisions(case.system, kernel_deviation(Grid(g.region, g.cells), g.kernel, g.sublattice), K="auto")
    return [list(choice.precisions)] + [[float(s.precisions[0])] for s in choice.singles]


def as_lmi(data: dict, eps: list[float]) -> dict:
    return {**data, "grid": {**data["grid"], "relation": "lmi", "eps": eps, "K": "auto"}}


def bound(data: dict) -> float:
    return float(run_case(parse_case(data), quiet=True).probability_x0)


def refused_row(data: dict, runs: int) -> str:
    start = time.perf_counter()
    report = run_case(parse_case({**data, "simulate": {"runs": runs, "horizon": 300, "seed": 0}}), quiet=True)
    wall = time.perf_counter() - start
    t = report.cost.timings_s
    tried = "; ".join(f"[{', '.join(f'{e:.4g}' for e in eps)}] {bound(as_lmi(data, eps)):.4f}"
                      for eps in candidates(data))
    sim = report.simulation
    kept = ", ".join(f"{e:.4g}" for e in report.grid.eps)
    return (f"| {data['name']}, x0 {tuple(data['x0'])} | {report.probability_x0:.4f} (eps [{kept}]) | {tried} | "
            f"{sim.rate:.3f} [{sim.ci_low:.3f}, {sim.ci_high:.3f}] | {wall:.1f} ({t.quantification:.1f} + "
            f"{t.abstraction + t.synthesis:.1f} + {t.relation_selection or 0.0:.1f}) |")


def margin_share(case) -> float | None:
    """``GainChoice.margin_share`` of the run's own delta = 0 relation (``None``: a gain the case gives)."""
    from stochsynth.workflow._run import _reach  # the relation alone, without a synthesis

    choice = _reach(case, case.grid).gain_choice
    return None if choice is None else choice.margin_share


def not_refused_row(data: dict) -> str:
    start = time.perf_counter()
    auto = run_case(parse_case(data), quiet=True)
    wall = time.perf_counter() - start
    reach = run_case(parse_case({**data, "grid": {**data["grid"], "relation": "reach"}}), quiet=True)
    best = max(bound(as_lmi(data, eps)) for eps in candidates(data))
    horizon = data["spec"].get("horizon", "unbounded")
    return (f"| {data['name']}, x0 {tuple(data['x0'])}, horizon {horizon} | {margin_share(parse_case(data)):.3g} | "
            f"{reach.probability_x0:.4f} | {best:.4f} | {auto.probability_x0:.4f} ({auto.grid.relation_used}) | "
            f"{wall:.1f} |")


def shipped_rows() -> list[str]:
    rows = []
    for shipped in shipped_cases():
        case = load_case(shipped.name)
        g = case.grid
        if g is None or g.relation == "lmi" or g.step_loss is not None:
            continue
        share = margin_share(case)
        rows.append(f"| `{shipped.name}` | {'given K' if share is None else f'{share:.3f}'} |")
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(DEFAULT_OUT))
    parser.add_argument("--runs", type=int, default=2000)
    args = parser.parse_args(argv)
    sys.path.insert(0, str(HERE))
    from _stamp import stamp

    refused = [plane(), plane(x0=(2.0, -0.5)), plane(kernel="tensor"), plane(kernel="tensor", bw=1.0),
               plane(kernel="tensor", bw=1.0, cells=201), plane(bw=0.5, formula="F<=5 p1", x0=(2.8, -0.5)), line(),
               line(x0=2.0)]
    lines = ["# `relation = \"auto\"`'s fallback to the paper's relation", "", stamp("fallback.py"), "",
             "## Where the delta = 0 relation is refused", "",
             "The fallback's bound at x0 and the precisions it kept; the bound of each relation it chose from, run "
             "as its own `relation = \"lmi\"` case (`K = \"auto\"`: the ladder together, then each rung alone); the "
             f"closed loop of the fallback's controller ({args.runs} runs, 300 steps, 99% Clopper-Pearson); the "
             "fallback's run in seconds (quantification + the kept candidate's abstraction and synthesis + the "
             "relation selection: the other candidates' abstractions and syntheses).", "",
             "| case | fallback | each candidate as an `lmi` case | closed loop | time (s) |", "|---|---|---|---|---|"]
    for data in refused:
        print(f"[fallback] {data['name']} {data['x0']}", file=sys.stderr, flush=True)
        lines.append(refused_row(data, args.runs))
    lines += ["", "## Where it is not refused", "",
              "The delta = 0 relation alone (`relation = \"reach\"`), its label margins' largest share of the "
              "narrowest region's width (`GainChoice.margin_share`), the best of the same "
              "candidates (each as its own `lmi` case), and `auto` (at a share of 0.5 or more the paper's relation is "
              "computed beside the delta = 0 one and the larger bound at x0 kept) with its time in seconds.", "",
              "| case | margin share | delta = 0 alone | best `lmi` candidate | `auto` | time (s) |",
              "|---|---|---|---|---|---|"]
    stable = line(horizon=30)
    stable["system"]["A"], stable["name"] = [[0.95]], "line a=0.95 bw=0.6"
    for data in (plane(horizon=10), plane(horizon=30), plane(horizon=100, x0=(1.0, -0.5)),
                 plane(bw=1.0, horizon=30), line(horizon=2, x0=2.5), line(horizon=3, x0=2.5), line(horizon=5, x0=2.5),
                 line(horizon=30), line(horizon=30, x0=2.0), stable, car_park()):
        print(f"[fallback] {data['name']} (not refused)", file=sys.stderr, flush=True)
        lines.append(not_refused_row(data))
    lines += ["", "## The shipped cases", "",
              "The margin share of the delta = 0 relation `auto` computes for each (below 0.5: the paper's "
              "relation is not computed beside it, nothing changes).", "",
              "| case | margin share |", "|---|---|", *shipped_rows()]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"[fallback] wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

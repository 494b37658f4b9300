"""The field's benchmark cases (BAS 4-D, integrator chains, SySCoRe package delivery).

Definitions and published numbers: ``docs/notes/benchmarks.md``.  Every shipped case
parses and models what its header says (checked against the definitions, computed here
independently); a reduced version of each (coarser grid, a few seconds) runs and its certified
bound at x0 does not exceed the upper end of the 99% Clopper-Pearson interval of the closed loop;
the full cases run as slow tests.
"""

from __future__ import annotations

import copy
import functools
import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from stochsynth.workflow import load_case, shipped_cases

BENCHMARKS = ("bas4d", "bas4d_variance", "integrator_chain_2", "integrator_chain_3", "package_delivery_syscore")
BAS_NOISE = np.array([0.0774, 0.0774, 0.3872, 0.3098])
#: Best achievable share >= 0.8 of the n = 2 chain (benchmarks note): above it is unsound.
OPTIMAL_SHARE_N2 = 0.638
#: SReachTools ARCH 2020: share of [-10, 10]^2 certified >= 0.8.
SREACH_SHARE_N2 = 0.629
#: SReachTools ARCH 2020, n = 3: share of the slice x3 = 0 of [-10, 10]^3 certified >= 0.8.
SREACH_SHARE_N3 = 0.596

#: Reduced versions: (overrides per section, bound at x0 known to be > 0 for this grid).
REDUCED = {
    "bas4d": ({"grid": {"cells": [20, 20, 24, 24], "inputs": [5]},
               "system": {"states": {"lower": [19.5, 19.5, 19.625, 19.625], "upper": [20.5, 20.5, 37.625, 37.625]}}},
              True),
    "bas4d_variance": ({"grid": {"cells": [20, 20, 24, 24], "inputs": [5]}}, False),
    "integrator_chain_2": ({"grid": {"cells": [600, 600]}}, True),
    "integrator_chain_3": ({"grid": {"cells": [60, 60, 21]}}, True),
    "package_delivery_syscore": ({"grid": {"cells": [200, 200]}}, True),
}


FIELD_PY = Path(__file__).resolve().parents[1] / "benchmarks" / "field.py"

# Every run happens in a fresh interpreter: the full BAS case peaks at about 3 GB, and a big
# pytest process would inflate the ru_maxrss that later tests (tests/test_memory.py) read in
# their own subprocesses (Linux carries the parent's high-water mark across fork and exec).
_RUN = textwrap.dedent("""
    import importlib.util, json, sys, tomllib
    import numpy as np
    from stochsynth.workflow import parse_case, run_case, shipped_case_path

    name, overrides, field_path = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3]
    spec = importlib.util.spec_from_file_location("field_benchmarks", field_path)
    field = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(field)
    data = tomllib.loads(shipped_case_path(name).read_text(encoding="utf-8"))
    for section, keys in overrides.items():
        data[section].update(keys)
    case = parse_case(data, source=name)
    report = run_case(case, quiet=True)
    # a point start's cells carry its sub-problem's values; these tests check the grid machinery on them
    result, sim = getattr(report.result, "sub_result", report.result), report.simulation
    traj = report.simulation_result.trajectories
    finite = np.isfinite(traj)
    bounds = field.cell_bounds(result)
    rng = np.random.default_rng(0)
    cells = np.concatenate([rng.choice(result.grid.n_cells, 60, replace=False), np.flatnonzero(bounds > 0.3)[:20]])
    centres = result.grid.centers()
    V = np.asarray(result.values.grid)
    print(json.dumps(dict(
        certified=report.certified, reasons=list(report.not_certified_because),
        probability_x0=report.probability_x0, horizon=case.horizon, simulate_horizon=case.simulate.horizon,
        sim=dict(runs=sim.runs, horizon=sim.horizon, rate=sim.rate, ci_high=sim.ci_high),
        traj_min=[float(traj[..., i][finite[..., i]].min()) for i in range(traj.shape[-1])],
        traj_max=[float(traj[..., i][finite[..., i]].max()) for i in range(traj.shape[-1])],
        n_finite=int(finite[..., 0].sum()),
        share=field.certified_share(result), max_cell_bound=float(bounds.max()),
        slice_share=field.slice_share(result) if name.startswith("integrator_chain") else None,
        slice_points=(None if result.grid.dim < 3 or not name.startswith("integrator_chain") else float(np.mean(
            [result.probability([a, b] + [0.0] * (result.grid.dim - 2)) >= 0.8
             for a in result.grid.axes[0] for b in result.grid.axes[1]]))),
        cells=[[float(bounds[i]), float(V[:, result.initial_dfa_state(centres[i]), i].max()),
                float(result.probability(centres[i]))] for i in cells],
    )))
""")


@functools.cache
def _run(name: str, reduced: bool = True) -> dict:
    """Run the (reduced) shipped case ``name`` in a fresh interpreter; what the tests read."""
    overrides = copy.deepcopy(REDUCED[name][0]) if reduced else {}
    if reduced:
        overrides.setdefault("simulate", {})["runs"] = 1000
    proc = subprocess.run([sys.executable, "-c", _RUN, name, json.dumps(overrides), str(FIELD_PY)],
                          capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------------
# the shipped files
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", BENCHMARKS)
def test_benchmark_case_parses_and_is_listed(name):
    case = load_case(name)
    assert name in {c.name for c in shipped_cases()}
    assert case.x0 is not None and case.simulate is not None and case.grid is not None
    if case.horizon is not None:
        assert case.simulate.horizon == case.horizon  # the closed loop is judged on the spec's horizon


def test_bas_readings_of_the_noise():
    """Standard deviations: Cov(Bw w) = diag(s^2); variances: diag(s) (benchmarks note)."""
    std, var = load_case("bas4d"), load_case("bas4d_variance")
    cov_std = std.system.Bw @ std.system.Bw.T
    cov_var = var.system.Bw @ var.system.Bw.T
    np.testing.assert_allclose(cov_std, np.diag(BAS_NOISE**2), atol=1e-15)
    np.testing.assert_allclose(cov_var, np.diag(BAS_NOISE), atol=1e-12)
    for attr in ("A", "B", "C", "offset"):
        np.testing.assert_array_equal(getattr(std.system, attr), getattr(var.system, attr))
    A = np.array([[.6682, 0, .02632, 0], [0, .6830, 0, .02096], [1.0005, 0, -.000499, 0], [0, .8004, 0, .1996]])
    np.testing.assert_array_equal(std.system.A, A)
    np.testing.assert_array_equal(std.system.B[:, 0], [.1320, .1402, 0, 0])
    np.testing.assert_array_equal(std.system.offset, [3.3378, 2.9272, 13.0207, 10.4166])
    np.testing.assert_array_equal(std.x0, [20.0] * 4)
    assert std.formula == var.formula == "G<=6 band" and std.horizon == var.horizon == 6


@pytest.mark.parametrize("name", ["bas4d", "bas4d_variance"])
def test_bas_box_holds_x3_x4_while_the_band_holds(name):
    """While x1, x2 are in the band and x3, x4 in the box, the next x3, x4 mean is >= 5.5 sigma inside."""
    case = load_case(name)
    sysm, lo, hi = case.system, case.grid.region.lower, case.grid.region.upper
    sigma = np.sqrt(np.diag(sysm.Bw @ sysm.Bw.T))
    corners = np.array(np.meshgrid(*[[lo[i], hi[i]] for i in range(4)], indexing="ij")).reshape(4, -1).T
    if case.grid.start == "point":  # the grid holds x1, x2, ...: the first step is taken from x0 itself
        corners = np.vstack([corners, case.x0])
    else:
        assert case.grid.region.contains(case.x0)
    means = corners @ sysm.A.T + sysm.offset  # B has no entry on x3, x4
    for axis in (2, 3):
        assert (hi[axis] - means[:, axis].max()) / sigma[axis] >= 5.5
        assert (means[:, axis].min() - lo[axis]) / sigma[axis] >= 5.5
    assert case.system.states.contains(case.x0)


@pytest.mark.parametrize("n", [2, 3])
def test_integrator_chain_model(n):
    """A_ij = tau^(j-i)/(j-i)!, B_i = tau^(n-i+1)/(n-i+1)!, variance 0.01, U = [-1, 1] (note)."""
    case = load_case(f"integrator_chain_{n}")
    tau = 0.1
    A = np.array([[tau ** (j - i) / math.factorial(j - i) if j >= i else 0.0 for j in range(n)] for i in range(n)])
    B = np.array([tau ** (n - i) / math.factorial(n - i) for i in range(n)])
    np.testing.assert_allclose(case.system.A, A, rtol=1e-15)
    np.testing.assert_allclose(case.system.B[:, 0], B, rtol=1e-15)
    np.testing.assert_allclose(case.system.Bw @ case.system.Bw.T, 0.01 * np.eye(n), atol=1e-15)
    assert case.formula == "G<=4 safe & F[5,5] target" and case.horizon == 5
    np.testing.assert_array_equal(case.grid.region.lower, [-10.0] * n)
    np.testing.assert_array_equal(case.grid.region.upper, [10.0] * n)


@pytest.mark.parametrize("n", [2, 3])
def test_integrator_regions_are_the_boxes_of_the_state(n):
    """y = C x in 'safe' iff x in [-10, 10]^n, in 'target' iff x in [-8, 8]^n (away from the faces)."""
    case = load_case(f"integrator_chain_{n}")
    rng = np.random.default_rng(1)
    x = rng.uniform(-12.0, 12.0, size=(40000, n))
    letters = case.regions.label(x @ case.system.C.T)
    bits = {atom: 1 << i for i, atom in enumerate(case.regions.atoms)}
    for atom, half in (("safe", 10.0), ("target", 8.0)):
        away = np.all(np.abs(np.abs(x) - half) > 1e-9, axis=1)
        inside = np.all(np.abs(x) <= half, axis=1)
        np.testing.assert_array_equal((letters[away] & bits[atom]) != 0, inside[away])
        assert inside.any() and (~inside).any()


# ------------------------------------------------------------------------------------------
# reduced runs against the closed loop
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(REDUCED))
def test_reduced_case_bound_within_closed_loop(name):
    run = _run(name)
    assert run["certified"], run["reasons"]
    assert run["sim"]["runs"] == 1000
    expected = run["horizon"] if run["horizon"] is not None else run["simulate_horizon"]
    assert run["sim"]["horizon"] == expected
    assert 0.0 <= run["probability_x0"] <= run["sim"]["ci_high"]
    if REDUCED[name][1]:
        assert run["probability_x0"] > 0.0  # the comparison is not vacuous for this grid


def test_reduced_bas_closed_loop_keeps_x3_x4_in_the_box():
    run = _run("bas4d")  # trajectories up to the step that decides each run
    lower, upper = REDUCED["bas4d"][0]["system"]["states"]["lower"], REDUCED["bas4d"][0]["system"]["states"]["upper"]
    assert run["n_finite"] > 1000
    for axis in (2, 3):
        assert lower[axis] <= run["traj_min"][axis] and run["traj_max"][axis] <= upper[axis]


def test_cell_bounds_agree_with_the_scalar_start():
    """field.cell_bounds (vectorised labels and DFA step) against SynthesisResult's own per-point path."""
    run = _run("integrator_chain_2")
    cells = np.array(run["cells"])
    np.testing.assert_array_equal(cells[:, 0], cells[:, 1])
    assert np.all(cells[:, 2] >= cells[:, 0])  # probability() also tries the other related cells
    assert run["max_cell_bound"] > 0.5


def test_reduced_integrator_share_is_not_above_the_optimum():
    assert 0.0 <= _run("integrator_chain_2")["share"] <= OPTIMAL_SHARE_N2


def _field_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("field_benchmarks", FIELD_PY)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_slice_share_on_a_face_takes_the_smaller_cell_and_refuses_a_slice_outside(monkeypatch):
    """x3 = 0 on the face between two layers of cells: a point there is in both closed cells,
    and the share counts it only where both bounds are >= 0.8 (counted here by hand)."""
    from types import SimpleNamespace

    from stochsynth.abstraction import Grid

    field = _field_module()
    grid = Grid(([-1, -1, -1], [1, 1, 1]), (4, 2, 4))  # x3 = 0 between x3-cells 1 and 2
    bounds = np.zeros((4, 2, 4))
    bounds[:, :, 1] = 0.9
    bounds[:2, :, 2] = 0.9  # both layers >= 0.8 on 4 of the 8 (x1, x2) cells
    bounds[2:, :, 2] = 0.5
    monkeypatch.setattr(field, "cell_bounds", lambda result: bounds.ravel())
    assert field.slice_share(SimpleNamespace(grid=grid)) == 0.5
    odd = Grid(([-1, -1, -1], [1, 1, 1]), (4, 2, 3))  # x3 = 0 inside the middle layer
    bounds = np.zeros((4, 2, 3))
    bounds[:3, :, 1] = 0.85
    monkeypatch.setattr(field, "cell_bounds", lambda result: bounds.ravel())
    assert field.slice_share(SimpleNamespace(grid=odd)) == 0.75
    outside = Grid(([-1, -1, 1], [1, 1, 2]), (4, 2, 3))
    with pytest.raises(ValueError, match="the slice x3 = 0 is outside the grid"):
        field.slice_share(SimpleNamespace(grid=outside))


def test_slice_share_is_the_share_of_the_bounds_at_points_of_the_slice():
    """field.slice_share (SReachTools' measure for n = 3) against result.probability at (x1, x2, 0)."""
    run = _run("integrator_chain_3")
    assert run["slice_points"] is not None and run["slice_share"] > 0.2
    assert run["slice_share"] == run["slice_points"]


# ------------------------------------------------------------------------------------------
# the full shipped cases (each < 60 s on the development machine); van_der_pol's full case (600 x 600
# cells, 70 s of the suite's 10 minutes) is measured against its target by benchmarks/field.py
# (docs/field_benchmarks.md: 0.7812 >= 0.5) and reduced in tests/test_nonlinear.py
# ------------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", ["bas4d", "bas4d_variance", "integrator_chain_2", "integrator_chain_3",
                                  "package_delivery_syscore", "patrol_robot"])
def test_full_case_bound_within_closed_loop(name):
    run = _run(name, reduced=False)
    assert run["certified"], run["reasons"]
    assert run["probability_x0"] <= run["sim"]["ci_high"]
    if name == "bas4d":
        assert run["probability_x0"] >= 0.99  # issue target (0.9910, docs/field_benchmarks.md; SReachTools 0.9978)
    if name == "integrator_chain_2":
        assert run["share"] <= OPTIMAL_SHARE_N2  # soundness: above the true optimum is impossible
        assert run["share"] >= SREACH_SHARE_N2  # the target: at least SReachTools' 0.629 (0.6305)
    if name == "integrator_chain_3":
        # the target: within 10% of SReachTools' 0.596, which is the share of the slice x3 = 0
        assert run["slice_share"] >= 0.9 * SREACH_SHARE_N3  # 0.543 (0.000 under Lemma A.1)
        assert run["share"] >= 0.35  # of the 3-D box: 0.369
    if name == "package_delivery_syscore":
        assert run["probability_x0"] >= 0.995  # issue target (the (eps, delta) relation of SySCoRe: 0.535)
    if name == "patrol_robot":
        assert run["probability_x0"] >= 0.99 and run["share"] >= 0.8  # share of X certified >= 0.8

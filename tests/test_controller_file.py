"""Controllers a user keeps: save, load (no kernel), step, verify, tables; bad files refused.

References: the in-memory result the file was written from (bounds and inputs on the same
states, the same random draws), the closed loop of the loaded controller in a fresh process,
a re-evaluation on a rebuilt abstraction, and a C compiler for the exported step function.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binomtest

from stochsynth import (
    GridLayers,
    LinearStochasticSystem,
    RegionSet,
    SynthesisProblem,
    reach_relation,
    scltl_to_dfa,
    synthesize,
)
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.controller import (
    load_controller,
    read_controller_file,
    save_controller,
    verify_controller,
    write_policy_table,
)
from stochsynth.errors import ControllerFileError, InvalidValueError
from stochsynth.synthesis import point_start, point_start_problem
from stochsynth.workflow import load_case, parse_case, run_case
from support import car_park_regions, car_park_system, resealed, stored_stats

CAR = car_park_system()
CAR_REGIONS = car_park_regions()
X0 = np.array([-4.0, 4.0])


def _car_result(steps=None, formula="!p2 U p1", kernel="tensor"):
    grid = Grid(CAR.states, (41, 41))
    from stochsynth.abstraction.kernels import kernel_deviation

    rel = reach_relation(CAR, kernel_deviation(grid, kernel), 0.5 * np.asarray(grid.h), steps=steps, K=-1.8 * np.eye(2))
    ab = build_abstraction(CAR, grid, InputGrid.from_box(rel.abstract_inputs, (3, 3)), kernel=kernel)
    dfa = scltl_to_dfa(formula, atoms=CAR_REGIONS.atoms)
    return synthesize(SynthesisProblem(CAR, dfa, CAR_REGIONS, grid=GridLayers(ab, rel), horizon=steps))


@pytest.fixture(scope="module")
def unbounded():
    return _car_result()


@pytest.fixture(scope="module")
def bounded():
    return _car_result(steps=12, formula="!p2 U<=12 p1", kernel="exact")


@pytest.fixture(scope="module")
def point():
    grid = Grid(CAR.states, (41, 41))
    rel = reach_relation(CAR, 0.5 * np.asarray(grid.h), 0.5 * np.asarray(grid.h), steps=None, K=-1.8 * np.eye(2))
    ab = build_abstraction(CAR, grid, InputGrid.from_box(rel.abstract_inputs, (3, 3)), kernel="exact")
    dfa = scltl_to_dfa("!p2 U p1", atoms=CAR_REGIONS.atoms)
    sub = synthesize(point_start_problem(ab, dfa, CAR_REGIONS, X0, horizon=None, K=-1.8 * np.eye(2)))
    return point_start(sub, X0, dfa=dfa, horizon=None)


@pytest.fixture(scope="module")
def paper_lmi():
    """The paper's two (eps, delta) layers (car park) on a coarse grid: a coupling with random draws."""
    text = Path(load_case("car_park_paper").path).read_text(encoding="utf-8")
    import tomllib

    data = tomllib.loads(text)
    data["grid"].update(cells=[81, 81], switching="optimal")
    data["grid"].pop("surrogate_cells")
    data.pop("simulate")
    return run_case(parse_case(data, source="c41"), quiet=True).result


@pytest.fixture(scope="module")
def hetero():
    import dataclasses

    case = load_case("package_delivery_heterogeneous")
    case = dataclasses.replace(case, grid=dataclasses.replace(case.grid, cells=(140, 100)), simulate=None)
    return run_case(case, quiet=True).result


@pytest.fixture(scope="module")
def waypoints():
    import dataclasses

    return run_case(dataclasses.replace(load_case("package_delivery_waypoints_only"), simulate=None), quiet=True).result


def _same_inputs(original, loaded, x0, system, steps=60, seed=0):
    """Both controllers on one trajectory with the same coupling draws: the same inputs."""
    rng = np.random.default_rng(seed)
    A, B, Bw, c = (np.asarray(getattr(system, k)) for k in ("A", "B", "Bw", "offset"))
    original.reset(x0, rng=np.random.default_rng(seed + 1))
    loaded.reset(x0, rng=np.random.default_rng(seed + 1))
    x = np.asarray(x0, dtype=float)
    for _ in range(steps):
        u = original.step(x)
        np.testing.assert_array_equal(loaded.step(x), u)
        assert loaded.current_dfa_state == original.current_dfa_state
        if original.decided:
            return
        x = A @ x + B @ u + c + Bw @ rng.standard_normal(Bw.shape[1])


@pytest.mark.parametrize("name", ["unbounded", "bounded", "point", "paper_lmi", "hetero", "waypoints"])
def test_round_trip_keeps_the_bound_and_the_inputs(tmp_path, request, name):
    result = request.getfixturevalue(name)
    path = result.save(tmp_path / f"{name}.ctrl")
    loaded = load_controller(path)
    assert loaded.file is not None and loaded.file.start == ("point" if name == "point" else "cell")
    system = loaded.system
    x0 = np.array([-15.0, -15.0]) if name in ("hetero", "waypoints") else X0
    assert loaded.bound(x0) == result.probability(x0)
    for x in ([-2.0, 1.0], [0.5, -3.0]):
        if name != "point":
            assert loaded.bound(np.array(x)) == result.probability(np.array(x))
    _same_inputs(result.controller(), loaded, x0, system)
    if name in ("unbounded", "bounded"):  # the restored abstraction has no kernel: nothing recomputed
        ab = loaded.result.problem.grid.abstraction
        assert ab.transition_kernel is None
        with pytest.raises(InvalidValueError, match="without its transition kernel"):
            ab.expectation(np.zeros(ab.n_cells))


def test_loaded_controller_closed_loop_in_a_fresh_process(tmp_path, unbounded):
    path = unbounded.save(tmp_path / "c.ctrl")
    code = (f"import numpy as np; from stochsynth.controller import load_controller; from stochsynth import simulate; "
            f"c = load_controller({str(path)!r}); "
            f"out = simulate(c.system, c, np.array([-4.0, 4.0]), runs=1500, horizon=600, rng=np.random.default_rng(5)); "
            f"print(out.successes, out.runs, out.bound)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    successes, runs, bound = proc.stdout.split()
    assert float(bound) == unbounded.probability(X0)
    assert float(bound) <= binomtest(int(successes), int(runs)).proportion_ci(0.999, method="exact").high


def test_verify_passes_and_fails_on_an_altered_policy(tmp_path, bounded, point):
    for name, result in (("bounded", bounded), ("point", point)):
        path = result.save(tmp_path / f"{name}.ctrl")
        report = verify_controller(path)
        assert report.passed, str(report)
        assert report.max_difference <= 1e-9
    # alter one decision of the stored policy and re-seal the file: it loads, but no longer verifies
    path = tmp_path / "bounded.ctrl"
    file, arrays = read_controller_file(path)
    key = "policy/by_step/grid_input/data"
    data = arrays[key].copy()
    flat = data.reshape(-1)
    flat[np.argmax(flat != flat.max())] = flat.max()  # the first decision not already the last input
    arrays[key] = data
    altered = resealed(tmp_path / "altered.ctrl", file.header, arrays)
    load_controller(altered)  # intact as a file
    report = verify_controller(altered)
    assert not report.passed and "differ" in " ".join(report.reasons)


def test_an_accelerated_evaluation_verifies_whatever_the_callers_blas_threads(tmp_path, unbounded):
    """The certificate's shift does not depend on the last bits of the sweeps, and verify runs
    them with the synthesis's threads: the caller's thread count changes nothing."""
    from threadpoolctl import threadpool_limits

    assert unbounded.stats.evaluation_method == "accelerated"
    path = unbounded.save(tmp_path / "unbounded.ctrl")
    for threads in (1, 2):
        with threadpool_limits(limits=threads, user_api="blas"):
            report = verify_controller(path)
        assert report.passed and report.max_difference <= 1e-12, str(report)


@pytest.mark.parametrize("name", ["unbounded", "hetero"])
def test_a_seeded_evaluation_is_stored_and_files_without_the_flag_read_as_unseeded(tmp_path, request, name):
    """The synthesis's evaluation began from its solve's iterate (with waypoints too: their values
    are discounted as the grid's): the file says so and verify does the same, bit for bit; an older
    file without the key reads as unseeded and verify evaluates it from 0; a flag that is no boolean
    is a damaged file."""
    unbounded = request.getfixturevalue(name)
    assert unbounded.stats.evaluation_seeded
    path = unbounded.save(tmp_path / "seeded.ctrl")
    assert load_controller(path).result.stats.evaluation_seeded
    header, stats, arrays = stored_stats(path)
    del stats["evaluation_seeded"]
    older = resealed(tmp_path / "older.ctrl", header, arrays)
    assert not load_controller(older).result.stats.evaluation_seeded
    seeded, unseeded = verify_controller(path), verify_controller(older)
    assert seeded.passed and seeded.max_difference == 0.0, str(seeded)  # the same sweeps, bit for bit
    assert unseeded.sweeps > seeded.sweeps  # from 0, as an older synthesis evaluated
    stats["evaluation_seeded"] = "yes"
    with pytest.raises(ControllerFileError, match="evaluation_seeded") as info:
        load_controller(resealed(tmp_path / "odd.ctrl", header, arrays))
    assert "\n" not in str(info.value)


def test_verify_refuses_stored_values_above_the_recomputed_ones_within_the_tolerance(tmp_path, unbounded, point):
    """The tolerance is two-sided, the certificate is not: stored values raised by 1e-10 (inside
    the 1e-9 tolerance) are above what the re-evaluation certifies and fail; lowered by 1e-10 they
    are still certified and pass. The same for a point start's bound."""
    path = unbounded.save(tmp_path / "u.ctrl")
    file, arrays = read_controller_file(path)
    data = arrays["values/grid/data"]
    for shift, passes in ((1e-10, False), (-1e-10, True)):
        moved = {**arrays, "values/grid/data": np.clip(np.where(data > 1e-3, data + shift, data), 0.0, 1.0)}
        report = verify_controller(resealed(tmp_path / f"u{shift}.ctrl", file.header, moved))
        assert report.passed is passes, str(report)
        assert report.max_difference <= 2e-10
        assert passes or "exceed the recomputed" in " ".join(report.reasons)
    path = point.save(tmp_path / "p.ctrl")
    file, arrays = read_controller_file(path)
    for shift, passes in ((1e-10, False), (-1e-10, True)):
        header = json.loads(json.dumps(file.header))
        header["point_start"]["bound"] += shift
        report = verify_controller(resealed(tmp_path / f"p{shift}.ctrl", header, arrays))
        assert report.passed is passes, str(report)


def test_bad_files_are_refused_in_one_line(tmp_path, unbounded):
    good = unbounded.save(tmp_path / "good.ctrl")
    file, arrays = read_controller_file(good)
    cases = {}
    raw = bytearray(good.read_bytes())
    with zipfile.ZipFile(good) as z:  # one flipped byte in the middle of the largest array's data
        member = max(z.infolist(), key=lambda info: info.compress_size)
    start = member.header_offset
    data = start + 30 + int.from_bytes(raw[start + 26:start + 28], "little") + int.from_bytes(raw[start + 28:start + 30],
                                                                                              "little")
    raw[data + member.compress_size // 2] ^= 0xFF
    cases["corrupted"] = (raw, "checksum mismatch|damaged")
    cases["truncated"] = (good.read_bytes()[: len(raw) // 3], "damaged")
    cases["text"] = (b"x = 1\n", "not a stochsynth controller file")
    cases["long text"] = (b"a text file, long enough for numpy to try it as a pickle\n" * 4,
                          r"not a stochsynth controller file \(not an \.npz archive\)$")
    for name, (content, match) in cases.items():
        bad = tmp_path / f"{name}.ctrl"
        bad.write_bytes(bytes(content))
        with pytest.raises(ControllerFileError, match=match) as info:
            load_controller(bad)
        assert "\n" not in str(info.value) and str(bad) in str(info.value)
    future = resealed(tmp_path / "future.ctrl", {**file.header, "format_version": 99}, arrays)
    with pytest.raises(ControllerFileError, match="format 99.*reads format 1"):
        load_controller(future)
    odd = resealed(tmp_path / "odd.ctrl", {**file.header, "format_version": 99, "written_by": "someone"}, arrays)
    with pytest.raises(ControllerFileError, match=r"format 99 \(stochsynth \?\)"):  # not an AttributeError
        load_controller(odd)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, values=np.zeros(3))
    with pytest.raises(ControllerFileError, match="no header"):
        load_controller(foreign)
    other = resealed(tmp_path / "other.ctrl", {**file.header, "format": "something-else"}, arrays)
    with pytest.raises(ControllerFileError, match="format 'something-else'"):
        load_controller(other)
    with pytest.raises(ControllerFileError, match="no such controller file"):
        load_controller(tmp_path / "missing.ctrl")
    with zipfile.ZipFile(good) as z:  # a member removed, the rest intact
        names = [n for n in z.namelist() if not n.startswith("policy/grid_input/data")]
        with zipfile.ZipFile(tmp_path / "partial.ctrl", "w") as out:
            for n in names:
                out.writestr(n, z.read(n))
    with pytest.raises(ControllerFileError, match="checksum mismatch|missing"):
        load_controller(tmp_path / "partial.ctrl")
    assert not list(tmp_path.glob("*.part"))  # nothing half-written by save


@pytest.mark.parametrize(("member", "dtype", "expected"), [
    ("values/grid/data", np.int64, "a floating-point dtype (float64)"),  # rounded: 0 and 1, inside [0, 1]
    ("fixed_point/grid/data", np.uint8, "a floating-point dtype (float64)"),
    ("values/grid/data", np.bool_, "a floating-point dtype (float64)"),
    ("policy/grid_input/data", np.float64, "an integer dtype"),  # the same inputs, as floats
])
def test_arrays_of_another_dtype_are_refused_in_one_line_naming_the_member(tmp_path, unbounded, member, dtype,
                                                                          expected):
    """What a tamperer writing integer values (or float decisions) gets: the member and the dtype
    expected, not numpy's cast error."""
    file, arrays = read_controller_file(unbounded.save(tmp_path / "good.ctrl"))
    assert member in arrays and arrays[member].dtype != dtype
    bad = {**arrays, member: np.rint(arrays[member]).astype(dtype)}
    path = resealed(tmp_path / "bad.ctrl", file.header, bad)
    with pytest.raises(ControllerFileError) as info:
        load_controller(path)
    message = str(info.value)
    assert message == f"{path}: damaged controller file: member {member!r} has dtype {np.dtype(dtype)}, expected {expected}"


def test_online_stepping_refuses_misuse(unbounded):
    c = unbounded.controller()
    with pytest.raises(InvalidValueError, match=r"reset\(x0\)"):
        c.step(X0)
    c.reset(X0)
    with pytest.raises(InvalidValueError, match="first step must be at the x0"):
        c.step(X0 + 0.1)
    with pytest.raises(Exception, match=r"x must have length 2"):
        c.step(np.zeros(3))
    assert c.bound(X0) == unbounded.probability(X0)


@pytest.mark.parametrize("name, x0", [(name, X0) for name in ("unbounded", "bounded", "point", "paper_lmi")]
                         + [(name, np.array([-6.0, 5.5])) for name in ("unbounded", "bounded", "paper_lmi")],
                         ids=lambda v: v if isinstance(v, str) else ("x0" if v[0] == X0[0] else "outside-grid"))
def test_online_fast_path_equals_the_simulation_protocol(request, name, x0):
    """``step`` (a grid-only run keeps scalars) against the vectorised protocol driven for one run.

    Every seventh noise is tripled so that relations are lost and runs re-anchor; the run goes on
    after the DFA decides, where it leaves the grid.  (A point start serves only starts whose
    first label leads to its DFA state: not the one outside the grid.)
    """
    from stochsynth.controller._grid_run import GridRun

    result = request.getfixturevalue(name)
    online, reference = result.controller(), result.controller()
    system = online.system
    online_draws = np.random.default_rng(5)
    online.reset(x0, rng=online_draws)
    inner = online._online.run if name != "point" else None
    assert inner is None or isinstance(inner, GridRun)
    state, idx, draws = reference.start(x0), np.zeros(1, np.int64), np.random.default_rng(5)
    rng, x, losses = np.random.default_rng(11), np.asarray(x0, float), 0
    for t in range(150):
        u = online.step(x)
        np.testing.assert_array_equal(u, reference.control(state, idx, t, x[None, :])[0])
        assert online.current_dfa_state == result.dfa.states[int(state.q[0])]
        if inner is not None:
            assert inner.related == bool(state.related[0])
        scale = 3.0 if t % 7 == 6 else 1.0
        x_next = system.mean_next(x, u) + scale * (system.Bw @ rng.standard_normal(system.nw))
        reference.observe(state, idx, t, x[None, :], u[None, :], x_next[None, :], rng=draws)
        x = x_next
        losses = int(state.violations[0])
    assert losses > 0  # the re-anchoring was exercised
    np.testing.assert_array_equal(online.step(x), reference.control(state, idx, 150, x[None, :])[0])
    assert online_draws.bit_generator.state == draws.bit_generator.state  # the same coupling draws


def test_online_fast_path_labels_a_state_on_a_face_as_the_protocol_does():
    """A general C: the output of a measured state on a region's face is computed with the same
    product as the vectorised protocol, so both read the same letter (two ways of writing C^T
    differ in the last bit for 12% of states)."""
    C = np.array([[1.0, 0.3], [0.2, 1.0]])
    rng = np.random.default_rng(0)
    while True:  # a state whose output differs in the last bit between the two ways of writing C^T
        x1 = rng.uniform(-1.0, 1.0, 2)
        y = (x1[None, :] @ C.T)[0]
        if y[1] != (x1[None, :] @ np.ascontiguousarray(C.T))[0][1]:
            break
    system = LinearStochasticSystem(A=0.8 * np.eye(2), B=0.5 * np.eye(2), Bw=0.2 * np.eye(2), C=C,
                                    states=([-3, -3], [3, 3]), inputs=([-1, -1], [1, 1]))
    regions = RegionSet({"d": {"lower": [y[0] - 1.0, y[1] - 1.0], "upper": [y[0] + 1.0, y[1]]},
                         "o": {"lower": [2.5, 2.5], "upper": [3.5, 3.5]}})
    grid = Grid(system.states, (30, 30))
    from stochsynth.abstraction.kernels import kernel_deviation

    rel = reach_relation(system, kernel_deviation(grid, "tensor"), grid.h / 2, steps=None, K=-0.5 * np.eye(2))
    ab = build_abstraction(system, grid, InputGrid.from_box(rel.abstract_inputs, (3, 3)))
    dfa = scltl_to_dfa("!o U d", atoms=regions.atoms)
    result = synthesize(SynthesisProblem(system, dfa, regions, grid=GridLayers(ab, rel)))
    x0 = np.array([-2.5, 2.0])
    online, reference = result.controller(), result.controller()
    online.reset(x0, rng=np.random.default_rng(1))
    state, idx = reference.start(x0), np.zeros(1, np.int64)
    u0 = online.step(x0)
    np.testing.assert_array_equal(u0, reference.control(state, idx, 0, x0[None, :])[0])
    u1 = online.step(x1)
    reference.observe(state, idx, 0, x0[None, :], u0[None, :], x1[None, :], rng=np.random.default_rng(1))
    assert online.current_dfa_state == dfa.states[int(state.q[0])]
    np.testing.assert_array_equal(u1, reference.control(state, idx, 1, x1[None, :])[0])


def test_csv_and_c_header_tables(tmp_path, unbounded, bounded, paper_lmi):
    path = unbounded.save(tmp_path / "c.ctrl")
    csv_path, header = write_policy_table(path, csv=tmp_path / "p.csv", c_header=tmp_path / "policy.h")
    lines = csv_path.read_text().splitlines()
    live = len(unbounded.dfa.live_indices)
    assert len(lines) == 1 + live * 41 * 41
    first = lines[1].split(",")
    assert first[0] == unbounded.dfa.states[unbounded.dfa.live_indices[0]] and first[1] == "0"
    u = int(first[6])
    assert u == int(unbounded.policy.at(0).grid_input[0, unbounded.dfa.live_indices[0], 0])
    with pytest.raises(InvalidValueError, match="time-varying"):
        write_policy_table(bounded, csv=tmp_path / "x.csv")
    with pytest.raises(InvalidValueError, match="one grid layer"):
        write_policy_table(paper_lmi, c_header=tmp_path / "x.h")
    if shutil.which("gcc") is None:
        pytest.skip("no C compiler to check the step function")
    main = tmp_path / "main.c"
    main.write_text(C_MAIN, encoding="utf-8")
    exe = tmp_path / "run"
    subprocess.run(["gcc", "-O2", "-std=c99", "-Wall", "-Wextra", "-Werror", "-o", str(exe), str(main), "-lm"],
                   check=True, capture_output=True, cwd=tmp_path)
    loaded = load_controller(path)
    rng = np.random.default_rng(9)
    A, B, Bw = np.asarray(CAR.A), np.asarray(CAR.B), np.asarray(CAR.Bw)
    steps = 0
    starts = [X0 + rng.uniform(-0.5, 0.5, 2) for _ in range(6)] + [np.array([5.3, 0.4]), np.array([-4.9, -4.9])]
    for x in starts:  # the last two start outside the grid and at its corner (relation lost and re-anchored)
        loaded.reset(x)
        xs, us = [], []
        for _ in range(80):
            u = loaded.step(x)
            xs.append(x)
            us.append(u)
            if loaded.decided:
                break
            x = A @ x + B @ u + Bw @ rng.standard_normal(2)
        feed = "\n".join(" ".join(repr(float(v)) for v in p) for p in xs) + "\n"
        out = subprocess.run([str(exe)], input=feed, capture_output=True, text=True, check=True).stdout.split("\n")
        uc = np.array([[float(v) for v in line.split()[:2]] for line in out if line])
        np.testing.assert_array_equal(uc, np.array(us))  # the same floating-point steps (A, B, K diagonal)
        steps += len(us)
    assert steps > 100
    nan = subprocess.run([str(exe)], input="-4 4\nnan 1\n", capture_output=True, text=True, check=True).stdout
    assert nan.splitlines()[0] == nan.splitlines()[1]  # a non-finite measurement leaves the state and u as they were


C_MAIN = r"""
#include <stdio.h>
#include "policy.h"
int main(void) {
    stochsynth_state s; double x[SS_N], u[SS_M] = {0}; int first = 1;
    for (;;) {
        for (int i = 0; i < SS_N; ++i) if (scanf("%lf", &x[i]) != 1) return 0;
        if (first) { stochsynth_reset(&s, x, u); first = 0; } else stochsynth_step(&s, x, u);
        for (int i = 0; i < SS_M; ++i) printf("%.17g ", u[i]);
        printf("\n");
    }
}
"""


def test_cli_save_simulate_verify_table(tmp_path):
    from stochsynth.cli.main import main

    case = tmp_path / "small.toml"
    text = Path(load_case("car_park").path).read_text(encoding="utf-8").replace("cells = [283, 283]", "cells = [41, 41]")
    case.write_text(text.replace("runs = 1000", "runs = 200"), encoding="utf-8")
    ctrl = tmp_path / "small.ctrl"
    assert main(["run", str(case), "--quiet", "--save-controller", str(ctrl)]) == 0
    assert main(["verify", str(ctrl)]) == 0
    assert main(["simulate", str(ctrl), "--x0", "-4", "4", "--runs", "300", "--horizon", "400"]) == 0
    assert main(["table", str(ctrl), "--csv", str(tmp_path / "t.csv")]) == 0 and (tmp_path / "t.csv").is_file()
    assert main(["table", str(ctrl)]) == 2  # one-line error: what to write is missing
    assert main(["verify", str(tmp_path / "nope.ctrl")]) == 2


def test_save_refuses_what_it_cannot_hold(tmp_path):
    with pytest.raises(InvalidValueError, match="SynthesisResult or a PointStart"):
        save_controller("not a result", tmp_path / "x.ctrl")


def test_tampered_files_do_not_verify_or_do_not_load(tmp_path, point, hetero, unbounded):
    # NaN or raised values: refused at loading
    path = unbounded.save(tmp_path / "u.ctrl")
    file, arrays = read_controller_file(path)
    for name, change in (("nan", np.nan), ("raised", 1.5)):
        bad = {k: v.copy() for k, v in arrays.items()}
        bad["values/grid/data"].reshape(-1)[0] = change
        with pytest.raises(ControllerFileError, match="outside \\[0, 1\\]"):
            load_controller(resealed(tmp_path / f"{name}.ctrl", file.header, bad))
    # a reach relation smaller than its kernel's deviation: the controller says so, verify fails
    bad = {k: v.copy() for k, v in arrays.items()}
    bad["relation/deviation"] = 0.5 * bad["relation/deviation"]
    small = resealed(tmp_path / "small.ctrl", file.header, bad)
    assert not load_controller(small).certification.certified
    assert not verify_controller(small).passed
    # a point start whose first input was changed (index and input together): verify fails
    path = point.save(tmp_path / "p.ctrl")
    file, arrays = read_controller_file(path)
    header = json.loads(json.dumps(file.header))
    points = point.sub_result.problem.grid.abstraction.inputs.points
    other = next(k for k in range(points.shape[0]) if k != point.u_index)
    header["point_start"]["u_index"] = other
    bad = {**arrays, "point_start/u": np.array(points[other])}
    report = verify_controller(resealed(tmp_path / "p2.ctrl", header, bad))
    assert not report.passed and "first input" in " ".join(report.reasons)
    # a roadmap whose edge letters were forged: verify fails
    path = hetero.save(tmp_path / "h.ctrl")
    file, arrays = read_controller_file(path)
    bad = {k: v.copy() for k, v in arrays.items()}
    bad["roadmap/edges/letters"] = (bad["roadmap/edges/letters"] + 1) % 16
    report = verify_controller(resealed(tmp_path / "h2.ctrl", file.header, bad))
    assert not report.passed and "letters" in " ".join(report.reasons)
    bad = {k: v.copy() for k, v in arrays.items()}
    bad["roadmap/edges/inputs"] = -bad["roadmap/edges/inputs"]
    assert not verify_controller(resealed(tmp_path / "h3.ctrl", file.header, bad)).passed


def test_a_stored_lmi_certificate_is_checked_not_trusted(tmp_path, paper_lmi):
    from stochsynth.similarity import check_similarity

    sim = paper_lmi.problem.grid.similarity
    assert check_similarity(paper_lmi.problem.system, sim) == ()
    path = paper_lmi.save(tmp_path / "l.ctrl")
    assert verify_controller(path).passed
    file, arrays = read_controller_file(path)
    bad = {k: v.copy() for k, v in arrays.items()}
    bad["relation/delta_matrix"] = 0.5 * bad["relation/delta_matrix"]
    bad["layers/delta"] = 0.5 * bad["layers/delta"]
    report = verify_controller(resealed(tmp_path / "l2.ctrl", file.header, bad))
    assert not report.passed and "delta" in " ".join(report.reasons)


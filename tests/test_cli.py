"""The ``stochsynth`` command, the run report and its JSON layout."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from stochsynth.cli.casefile import load_case, shipped_case_path
from stochsynth.spec import scltl_to_dfa
from stochsynth.cli.main import EXIT_USER_ERROR, main
from stochsynth.cli.pipeline import (
    RunReport,
    SimulationSummary,
    Timings,
    ValueStats,
    format_summary,
    report_to_json,
    run_case,
    save_values,
    value_statistics,
)

STOCHSYNTH = Path(sys.executable).with_name("stochsynth")
SHIPPED = [
    "car_park",
    "package_delivery",
    "package_delivery_grid_only",
    "package_delivery_heterogeneous",
    "package_delivery_waypoints_only",
]
REQUIRED_JSON_KEYS = {
    "case",
    "eps",
    "delta",
    "eps_w",
    "iterations",
    "converged",
    "probability_x0",
    "value_stats",
    "timings_s",
    "peak_memory_mb",
    "simulation",
}


def assert_one_line_error(stderr: str, *fragments: str) -> None:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("stochsynth: error: "), stderr
    assert "Traceback" not in stderr
    for fragment in fragments:
        assert fragment in lines[0], stderr


def test_cases_lists_every_shipped_case(capsys):
    assert main(["cases"]) == 0
    out = capsys.readouterr().out
    for name in SHIPPED:
        assert name in out
    assert "(default)" in out.splitlines()[0]  # car_park sorts first


def test_installed_command_lists_cases():
    result = subprocess.run(
        [str(STOCHSYNTH), "cases"], capture_output=True, text=True, timeout=60, check=False
    )
    assert result.returncode == 0, result.stderr
    assert all(name in result.stdout for name in SHIPPED)


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["cases", "--help"], ["export", "--help"]])
def test_help_everywhere(argv, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 0
    assert "usage: stochsynth" in capsys.readouterr().out


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.startswith("stochsynth 0.")


def test_usage_errors_exit_2(capsys):
    for argv in ([], ["frobnicate"], ["export", "car_park"]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
    capsys.readouterr()


def test_bad_case_path_gives_one_line_error(capsys):
    assert main(["run", "no/such/case.toml"]) == EXIT_USER_ERROR
    assert_one_line_error(capsys.readouterr().err, "no/such/case.toml", "no such case file")


def test_bad_case_path_from_the_installed_command():
    result = subprocess.run(
        [str(STOCHSYNTH), "run", "no/such/case.toml"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == EXIT_USER_ERROR
    assert_one_line_error(result.stderr, "no/such/case.toml")


def test_invalid_case_file_gives_file_and_key(tmp_path, capsys):
    text = shipped_case_path("car_park").read_text(encoding="utf-8")
    path = tmp_path / "typo.toml"
    path.write_text(text.replace("B = [[0.5, 0.0], [0.0, 0.5]]", "B = [[0.5, 0.0]]"), encoding="utf-8")
    assert main(["run", str(path)]) == EXIT_USER_ERROR
    assert_one_line_error(capsys.readouterr().err, str(path), "[system] B", "(2, *)")


def test_toml_syntax_error_and_bad_formula_are_one_line(tmp_path, capsys):
    text = shipped_case_path("car_park").read_text(encoding="utf-8")
    broken = tmp_path / "broken.toml"
    broken.write_text(text.replace("[spec]", "[spec"), encoding="utf-8")
    assert main(["run", str(broken)]) == EXIT_USER_ERROR
    assert_one_line_error(capsys.readouterr().err, "invalid TOML", "line")
    bad_formula = tmp_path / "formula.toml"
    bad_formula.write_text(text.replace('"!p2 U p1"', '"!p2 U (p1"'), encoding="utf-8")
    assert main(["run", str(bad_formula)]) == EXIT_USER_ERROR
    assert_one_line_error(capsys.readouterr().err, "[spec] formula")


SMALL_CAR_PARK = """
name = "small-car-park"
x0 = [4.0, -1.6]
[system]
A = [[0.9, 0.0], [0.0, 0.9]]
B = [[0.5, 0.0], [0.0, 0.5]]
Bw = [[0.7071068, 0.0], [0.0, 0.7071068]]
states = { lower = [-5, -5], upper = [5, 5] }
inputs = { lower = [-1, -1], upper = [1, 1] }
[regions]
p1 = { lower = [3, -1], upper = [5, 0] }
p2 = { lower = [3, 0], upper = [5, 1] }
[spec]
formula = "!p2 U p1"
[grid]
cells = [61, 61]
inputs = [3, 3]
kernel = "exact"
eps = [0.6, 0.3]
switching = "surrogate"
surrogate_cells = [15, 15]
[simulate]
runs = 400
horizon = 100
seed = 1
"""


@pytest.fixture
def small_case(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(SMALL_CAR_PARK, encoding="utf-8")
    return path


def test_run_writes_json_with_all_keys(small_case, tmp_path, capsys):
    target = tmp_path / "report.json"
    assert main(["run", str(small_case), "--quiet", "--json", str(target)]) == 0
    assert capsys.readouterr().out == ""
    data = json.loads(target.read_text(encoding="utf-8"))
    assert REQUIRED_JSON_KEYS <= set(data)
    assert {"abstraction", "quantification", "synthesis", "total"} <= set(data["timings_s"])
    assert data["case"] == "small-car-park" and data["eps"] == [0.6, 0.3]
    assert data["timings_s"]["total"] >= 0 and data["peak_memory_mb"] > 0
    assert data["converged"] is True and data["iterations"] > 0
    assert 0.0 < data["probability_x0"] < 1.0
    sim = data["simulation"]
    assert sim["runs"] == 400 and sim["ci_low"] <= sim["rate"] <= sim["ci_high"]
    # The certified bound is a lower bound: not above the empirical interval.
    assert data["probability_x0"] <= sim["ci_high"]
    assert len(data["delta"]) == 2 and data["delta"][1][0] == 0.0  # switching to the coarser layer is free


def test_run_out_dir_plots_and_save_values(small_case, tmp_path, capsys):
    out = tmp_path / "demo"
    values = tmp_path / "v.npz"
    assert main(["run", str(small_case), "--out", str(out), "--save-values", str(values)]) == 0
    captured = capsys.readouterr()
    assert "stochsynth run: small-car-park" in captured.out
    assert (out / "summary.txt").is_file() and (out / "report.json").is_file()
    for name in ("values.png", "switching.png", "trajectories.png"):
        assert (out / name).stat().st_size > 10_000
    data = np.load(values)
    assert data["values"].shape == (2, 3, 61, 61)
    assert data["certified_values"].shape == (2, 3, 61, 61)
    assert np.all(data["certified_values"] <= data["values"] + 1e-12)
    assert data["axis0"].shape == (61,) and np.isclose(data["axis0"][0], -5 + 5 / 61)
    case = load_case(small_case)
    dfa = scltl_to_dfa(case.formula, atoms=case.regions.atoms)
    assert list(data["dfa_states"]) == list(dfa.states)
    accepting = [dfa.index(q) for q in dfa.accepting]
    assert np.all(data["values"][:, accepting] == 1.0)


def test_run_heterogeneous_case_reports_each_layer():
    report = run_case(load_case("package_delivery_heterogeneous"), quiet=True)
    assert report.delta_source == "computed"
    assert report.delta[0][0] == pytest.approx(0.0355, abs=5e-4)  # notes sec. 4; the paper has 0.1217
    assert report.eps_w == pytest.approx(2.6825, abs=1e-4) and report.eps_w_source == "computed"
    assert report.waypoints > 0 and report.edges >= 0
    assert report.converged
    # The heterogeneous refined controller runs: a simulation is reported and the certified
    # bound at x0 is consistent with it.
    assert report.simulation is not None and report.simulation.runs > 0
    assert report.probability_x0 is not None
    assert report.probability_x0 <= report.simulation.ci_high
    assert "simulation" in format_summary(report)


def test_export_writes_storm_model(tmp_path):
    case = tmp_path / "tiny.toml"
    case.write_text(SMALL_CAR_PARK.replace("[61, 61]", "[6, 6]"), encoding="utf-8")
    assert main(["export", str(case), "--storm", str(tmp_path / "m")]) == 0
    tra = (tmp_path / "m" / "model.tra").read_text().splitlines()
    assert tra[0].strip() == "mdp"
    assert (tmp_path / "m" / "model.lab").is_file() and (tmp_path / "m" / "model.sta").is_file()


@pytest.mark.slow
def test_default_case_is_the_car_park(tmp_path, capsys):
    """What ``make demo`` runs: the embedded car park (sec. 7.1)."""
    target = tmp_path / "r.json"
    assert main(["run", "--quiet", "--json", str(target)]) == 0
    data = json.loads(target.read_text(encoding="utf-8"))
    assert data["case"] == "car-park"
    assert data["delta"][0][1] == pytest.approx(0.168, abs=1e-3)
    assert data["probability_x0"] <= data["simulation"]["ci_high"]


def test_export_needs_a_grid_and_fails_cleanly(tmp_path, capsys):
    assert main(["export", "package_delivery_waypoints_only", "--prism", str(tmp_path)]) == EXIT_USER_ERROR
    assert_one_line_error(capsys.readouterr().err, "[grid]")


# ---------------------------------------------------------------------------------------------
# Report helpers on a fully populated report (as the wired pipeline will produce)
# ---------------------------------------------------------------------------------------------


def full_report(values=None) -> RunReport:
    return RunReport(
        case="car-park",
        case_path="car_park.toml",
        formula="!p2 U p1",
        layers=("grid 283x283, eps=0.5", "grid 283x283, eps=0.2"),
        guaranteed=True,
        dfa_states=3,
        eps=(0.5, 0.2),
        delta=((0.0, 0.168), (0.0, 0.0169)),
        delta_source="computed",
        eps_w=None,
        eps_w_source=None,
        waypoints=None,
        edges=None,
        iterations=120,
        converged=True,
        x0=(-4.0, 4.0),
        probability_x0=0.81,
        value_stats=ValueStats(max=0.99, mean=0.5, min_nonzero=0.001),
        timings_s=Timings(dfa=0.01, abstraction=1.0, quantification=0.5, synthesis=10.0, simulation=0.5, total=12.0),
        peak_memory_mb=240.0,
        simulation=SimulationSummary.from_counts(900, 1000),
        values=values,
    )


def test_report_to_json_is_serialisable_with_the_layout():
    data = json.loads(json.dumps(report_to_json(full_report())))
    assert REQUIRED_JSON_KEYS <= set(data)
    assert data["delta"] == [[0.0, 0.168], [0.0, 0.0169]]
    assert data["value_stats"] == {"max": 0.99, "mean": 0.5, "min_nonzero": 0.001}
    assert {"runs", "rate", "ci_low", "ci_high"} <= set(data["simulation"])
    assert data["simulation"]["runs"] == 1000 and data["simulation"]["rate"] == 0.9


def test_format_summary_of_a_full_report():
    summary = format_summary(full_report())
    for fragment in ("0.81", "120", "yes", "0.168", "240.0 MB", "0.9000 over 1000 runs", "10.000 s"):
        assert fragment in summary
    assert "not computed" not in summary


def test_summary_flags_missing_guarantee():
    report = full_report()
    object.__setattr__(report, "guaranteed", False)
    assert "NONE" in format_summary(report)


def test_save_values_writes_npz(tmp_path):
    values = np.zeros((2, 3, 4))
    path = save_values(full_report(values), tmp_path / "v.npz")
    assert np.array_equal(np.load(path)["values"], values)
    assert save_values(full_report(None), tmp_path / "w.npz") is None


def test_value_statistics_takes_best_layer_at_initial_state():
    values = np.zeros((2, 3, 4))
    values[0, 1] = [0.0, 0.2, 0.5, 0.1]
    values[1, 1] = [0.0, 0.3, 0.4, 0.0]
    values[:, 0] = 1.0  # another DFA state: ignored
    stats = value_statistics(values, initial_index=1)
    assert stats.max == 0.5 and stats.min_nonzero == 0.1
    assert stats.mean == pytest.approx((0.3 + 0.5 + 0.1) / 4)
    assert value_statistics(np.zeros((1, 1, 3)), initial_index=0).min_nonzero is None


def test_clopper_pearson_interval():
    sim = SimulationSummary.from_counts(90, 100)
    assert sim.ci_low < 0.9 < sim.ci_high and 0.8 < sim.ci_low and sim.ci_high < 0.96
    assert SimulationSummary.from_counts(0, 10).ci_low == 0.0
    assert SimulationSummary.from_counts(10, 10).ci_high == 1.0

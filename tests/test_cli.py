"""The ``stochsynth`` command, the run report and its JSON layout."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from stochsynth.cli.main import EXIT_USER_ERROR, main
from stochsynth.spec import scltl_to_dfa
from stochsynth.workflow import load_case, shipped_case_path
from support import car_park_toml, upper_confidence

STOCHSYNTH = Path(sys.executable).with_name("stochsynth")
SHIPPED = [
    "car_park",
    "package_delivery",
    "package_delivery_grid_only",
    "package_delivery_heterogeneous",
    "package_delivery_heterogeneous_paper",
    "car_park_paper",
    "package_delivery_paper",
    "package_delivery_waypoints_only",
]
#: The JSON document's layout (schema version 2): the first answers at the top, then one object per part.
REQUIRED_JSON_KEYS = {
    "schema_version": None,
    "certified": None,
    "not_certified_because": None,
    "probability_x0": None,
    "case": {"name", "path", "formula", "horizon", "kind", "layers", "dfa_states", "dfa_states_per_step"},
    "bound": {"x0", "start", "value_stats", "sub_problem", "optimum"},
    "grid": {"relation", "relation_used", "relation_reason", "label_margins", "invariant_label_margins",
             "gain_choice", "input_share_left", "eps", "eps_source", "precision_choice", "delta", "delta_source",
             "delta_computed", "deviation", "deviation_source", "K"},
    "waypoints": None,  # null: the case has no waypoint layer
    "solver": {"iterations", "evaluation_sweeps", "evaluation_method", "converged"},
    "simulation": {"runs", "successes", "rate", "ci_low", "ci_high", "confidence", "horizon", "in_relation"},
    "cost": {"timings_s", "peak_memory_mb"},
    "plots": None,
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
    default = [line for line in out.splitlines() if "(default)" in line]
    assert len(default) == 1 and default[0].split()[0] == "car_park"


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
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes(text.replace("car-park", "caf\u00e9").encode("latin-1"))
    assert main(["run", str(latin1)]) == EXIT_USER_ERROR
    assert_one_line_error(capsys.readouterr().err, str(latin1), "not a UTF-8 text file")
    bad_formula = tmp_path / "formula.toml"
    bad_formula.write_text(text.replace('"!p2 U p1"', '"!p2 U (p1"'), encoding="utf-8")
    assert main(["run", str(bad_formula)]) == EXIT_USER_ERROR
    assert_one_line_error(capsys.readouterr().err, "[spec] formula")


SMALL_CAR_PARK = car_park_toml(
    name="small-car-park", x0=(4.0, -1.6),
    grid="""cells = [61, 61]
inputs = [3, 3]
kernel = "exact"
eps = [0.6, 0.3]
switching = "surrogate"
surrogate_cells = [15, 15]""",
    simulate="runs = 400\nhorizon = 100\nseed = 1",
)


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
    assert set(data) == set(REQUIRED_JSON_KEYS) and data["schema_version"] == 2
    assert {part: set(data[part]) for part, keys in REQUIRED_JSON_KEYS.items() if keys} == {
        part: keys for part, keys in REQUIRED_JSON_KEYS.items() if keys}
    assert data["waypoints"] is None
    assert {"abstraction", "quantification", "synthesis", "total"} <= set(data["cost"]["timings_s"])
    assert data["case"]["name"] == "small-car-park" and data["grid"]["eps"] == [0.6, 0.3]
    assert data["case"]["horizon"] is None and data["certified"] is True and data["not_certified_because"] == []
    assert data["solver"]["converged"] is True and data["solver"]["iterations"] > 0
    assert 0.05 < data["probability_x0"] < 1.0
    sim = data["simulation"]
    assert sim["runs"] == 400 and sim["horizon"] == 100
    # The interval is scipy's exact (Clopper-Pearson) one at 99%.
    assert sim["ci_high"] == pytest.approx(upper_confidence(sim["successes"], sim["runs"], 0.99))
    # The certified bound is a lower bound: not above the closed loop's interval.
    assert data["probability_x0"] <= sim["ci_high"]


def test_run_out_dir_plots_and_save_values(small_case, tmp_path, capsys):
    out = tmp_path / "demo"
    values = tmp_path / "v.npz"
    assert main(["run", str(small_case), "--out", str(out), "--save-values", str(values)]) == 0
    captured = capsys.readouterr()
    assert "stochsynth run: small-car-park" in captured.out
    assert "certified lower bound" in captured.out and "horizon" in captured.out
    assert (out / "summary.txt").is_file() and (out / "report.json").is_file()
    for name in ("values.png", "switching.png", "trajectories.png"):
        assert (out / name).stat().st_size > 10_000
        assert name in captured.err  # the log names every file written
    data = np.load(values)
    assert data["values"].shape == (2, 3, 61, 61)
    assert data["fixed_point_values"].shape == (2, 3, 61, 61)
    # the certified values are the stored policy's evaluation: never above the fixed point
    assert np.all(data["values"] <= data["fixed_point_values"] + 1e-6)
    assert data["axis0"].shape == (61,) and np.isclose(data["axis0"][0], -5 + 5 / 61)
    case = load_case(small_case)
    dfa = scltl_to_dfa(case.formula, atoms=case.regions.atoms)
    assert list(data["dfa_states"]) == list(dfa.states)
    accepting = [dfa.index(q) for q in dfa.accepting]
    assert np.all(data["values"][:, accepting] == 1.0)


def test_run_heterogeneous_case_reports_each_layer():
    # The shipped start x0 = [-15, -15] lies outside the gridded box: only the waypoints reach it.
    from stochsynth.workflow import format_summary, run_case

    report = run_case(load_case("package_delivery_heterogeneous_paper"), quiet=True)
    assert report.case.kind == "heterogeneous" and report.certified
    grid, wp = report.grid, report.waypoints
    assert grid is not None and wp is not None and grid.delta_source == "computed"
    assert grid.delta[0][0] == pytest.approx(0.0355, abs=5e-4)  # notes sec. 4; the paper has 0.1217
    # covariance tube: smaller than App. B's 2.6825 for the same K and Delta_w (paper sec. 7.3)
    assert wp.eps_w == wp.eps_w_computed < 2.6825 and wp.eps_w_source == "computed"
    assert wp.n_waypoints > 0 and wp.n_edges > 0 and wp.coverage > 0.8
    assert report.solver.converged
    assert report.probability_x0 > 0.5
    sim = report.simulation
    assert report.probability_x0 <= upper_confidence(sim.successes, sim.runs)
    assert "coverage" in format_summary(report)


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
    assert data["case"]["name"] == "car-park" and data["certified"]
    assert data["grid"]["relation"] == "auto" and data["grid"]["relation_used"] == "reach"  # the tight certificate by default
    assert data["probability_x0"] >= 0.80  # the paper's relation certifies 0.225 here (car_park_paper)
    sim = data["simulation"]
    assert data["probability_x0"] <= upper_confidence(sim["successes"], sim["runs"])


def test_export_needs_a_grid_and_fails_cleanly(tmp_path, capsys):
    assert main(["export", "package_delivery_waypoints_only", "--prism", str(tmp_path)]) == EXIT_USER_ERROR
    assert_one_line_error(capsys.readouterr().err, "[grid]")


TINY_THREADED = car_park_toml(
    name="tiny-threads", x0=(4.0, -1.6), grid='cells = [6, 6]\ninputs = [3, 3]\nkernel = "exact"\neps = [1.5]',
) + "[synthesis]\nthreads = 2\n"


@pytest.fixture
def recorded_threads(monkeypatch):
    """The thread counts the workflow asks ``blas_threads`` for (the real limit still applies)."""
    import stochsynth.workflow._run as run_module

    seen = []
    real = run_module.blas_threads

    def recording(n=None):
        seen.append(n)
        return real(n)

    monkeypatch.setattr(run_module, "blas_threads", recording)
    return seen


def test_threads_on_the_command_line_override_the_case_file(tmp_path, recorded_threads, capsys):
    from stochsynth._threads import DEFAULT_THREADS, get_threads

    case = tmp_path / "threads.toml"
    case.write_text(TINY_THREADED, encoding="utf-8")
    assert main(["run", str(case), "--quiet", "--threads", "1"]) == 0
    assert recorded_threads == [1]
    assert get_threads() == DEFAULT_THREADS  # the process-wide choice is left alone
    recorded_threads.clear()
    assert main(["run", str(case), "--quiet"]) == 0
    assert recorded_threads == [2]


def test_threads_on_the_command_line_must_be_positive(tmp_path, capsys):
    case = tmp_path / "threads.toml"
    case.write_text(TINY_THREADED, encoding="utf-8")
    assert main(["run", str(case), "--quiet", "--threads", "0"]) == EXIT_USER_ERROR
    assert_one_line_error(capsys.readouterr().err, "threads", "got 0")


def test_export_uses_the_threads_of_the_case_file(tmp_path, recorded_threads):
    case = tmp_path / "threads.toml"
    case.write_text(TINY_THREADED, encoding="utf-8")
    assert main(["export", str(case), "--prism", str(tmp_path / "m")]) == 0
    assert recorded_threads == [2]

"""Running cases through the workflow: interface gain, affine term, bounded operators, n-D grids."""

import numpy as np
import pytest

from stochsynth.errors import CaseFileError
from stochsynth.workflow import format_summary, load_case, report_to_json, run_case, shipped_case_path
from support import car_park_toml, upper_confidence

SMALL_CAR_PARK = car_park_toml(
    name="small-car-park-K", x0=(-2.0, 2.0),
    grid="cells = [81, 81]\ninputs = [3, 3]\neps = [0.5, 0.2]\nK = GAIN",
    simulate="runs = 2000\nhorizon = 300\nseed = 3",
)


def case_with(tmp_path, gain: str, name="k.toml"):
    path = tmp_path / name
    path.write_text(SMALL_CAR_PARK.replace("GAIN", gain), encoding="utf-8")
    return load_case(path)


@pytest.mark.parametrize("gain", ["[[-0.4, 0.0], [0.0, -0.4]]", '"auto"'])
def test_interface_gain_from_the_case_file_is_certified_and_below_the_closed_loop(tmp_path, gain):
    report = run_case(case_with(tmp_path, gain), quiet=True)
    assert report.certified and report.grid.K is not None
    K = np.asarray(report.grid.K)
    if gain != '"auto"':
        assert np.allclose(K, -0.4 * np.eye(2))
    layers = report.result.problem.grid
    U = report.result.problem.system.inputs
    # the abstract inputs leave room for K (x - xhat): the input grid lies inside U shrunk by the reach
    pts = layers.abstraction.inputs.points
    assert np.all(pts >= U.lower) and np.all(pts <= U.upper)
    if np.any(K):
        assert np.all(pts.max(axis=0) < U.upper) and np.all(pts.min(axis=0) > U.lower)
    sim = report.simulation
    assert report.probability_x0 <= upper_confidence(sim.successes, sim.runs)
    assert report.simulation_result.diagnostics["inputs_outside_U"] == 0


def waypoints_only_with(tmp_path, *lines: str, name="w.toml"):
    """The shipped waypoint-only case with ``lines`` added to its ``[waypoints]`` section."""
    text = shipped_case_path("package_delivery_waypoints_only").read_text(encoding="utf-8")
    path = tmp_path / name
    path.write_text(text.replace("[waypoints]", "\n".join(["[waypoints]", *lines]), 1), encoding="utf-8")
    return load_case(path)


@pytest.mark.parametrize(("tube", "label", "other"), [("appendix_b", "App. B gives", "covariance"),
                                                      ("covariance", "the covariance tube gives", "App. B")])
def test_an_eps_w_override_is_shown_beside_the_radius_of_the_tube_used(tmp_path, tube, label, other):
    report = run_case(waypoints_only_with(tmp_path, f'tube = "{tube}"', "eps_w = 2.5"), quiet=True)
    assert report.waypoints.tube == tube and report_to_json(report)["waypoints"]["tube"] == tube
    row = next(line for line in format_summary(report).splitlines() if line.strip().startswith("eps_w"))
    assert f"2.5 (case file); {label} {report.waypoints.eps_w_computed:.6g}" in row and other not in row


def test_a_waypoint_tube_that_cannot_be_computed_is_reported_once(tmp_path):
    # K = 0.5 I: ||A + B K|| = 0.9 + 0.25 > 1, no App. B tube; the eps_w override still builds the roadmap
    case = waypoints_only_with(tmp_path, "eps_w = 2.0")
    text = case.path.read_text(encoding="utf-8").replace("K = [[-1.4, 0.0], [0.0, -1.4]]", "K = [[0.5, 0.0], [0.0, 0.5]]")
    case.path.write_text(text, encoding="utf-8")
    report = run_case(load_case(case.path), quiet=True)
    why = "the waypoint tube could not be verified: "
    assert not report.certified and [r.startswith(why) for r in report.not_certified_because] == [True]
    assert "||A + B K||_Dw = 1.15 >= 1" in report.not_certified_because[0] and report.waypoints.eps_w_computed is None
    assert format_summary(report).count(why) == 1


def test_a_gain_that_leaves_no_input_margin_is_a_one_line_error(tmp_path):
    with pytest.raises(CaseFileError, match=r"\[grid\] K: .*no input margin"):
        run_case(case_with(tmp_path, "[[-10.0, 0.0], [0.0, -10.0]]"), quiet=True)


def test_affine_term_runs_end_to_end_and_the_bound_holds(tmp_path):
    """x+ = 0.9 x + 0.5 u + c: the goal is pushed by the offset; bound vs closed loop."""
    base = SMALL_CAR_PARK.replace("K = GAIN\n", "").replace("x0 = [-2.0, 2.0]", "x0 = [2.2, -0.6]")
    text = base.replace(
        "inputs = { lower = [-1, -1], upper = [1, 1] }", "inputs = { lower = [-1, -1], upper = [1, 1] }\noffset = [0.3, -0.1]")
    path = tmp_path / "c.toml"
    path.write_text(text, encoding="utf-8")
    report = run_case(load_case(path), quiet=True)
    assert report.certified and report.probability_x0 > 0.05
    sim = report.simulation
    assert report.probability_x0 <= upper_confidence(sim.successes, sim.runs)
    plain = tmp_path / "p.toml"
    plain.write_text(base, encoding="utf-8")
    # the offset pushes right, towards p1 and p2: the bound changes (it is used)
    assert run_case(load_case(plain), quiet=True).probability_x0 != pytest.approx(report.probability_x0, abs=1e-3)


def test_bounded_safety_for_n_steps_against_the_closed_loop(tmp_path):
    """G<=6 stay (safe for 6 steps, 7 positions) with a horizon of 6 steps."""
    text = SMALL_CAR_PARK.replace("K = GAIN\n", "").replace('formula = "!p2 U p1"', 'formula = "G<=6 stay"\nhorizon = 6')
    text = text.replace('p1 = { lower = [3, -1], upper = [5, 0] }\np2 = { lower = [3, 0], upper = [5, 1] }',
                        'stay = { lower = [-3, -3], upper = [3, 3] }').replace("x0 = [-2.0, 2.0]", "x0 = [0.5, -0.5]")
    path = tmp_path / "g.toml"
    path.write_text(text, encoding="utf-8")
    report = run_case(load_case(path), quiet=True)
    assert report.case.horizon == 6 and report.certified and report.probability_x0 > 0.3
    sim = report.simulation
    assert sim.horizon == 6
    assert report.probability_x0 <= upper_confidence(sim.successes, sim.runs)


CHAIN = """
name = "chain2-small"
x0 = [0.0, 0.0]
[system]
A = [[1.0, 0.1], [0.0, 1.0]]
B = [[0.005], [0.1]]
noise_cov = [[0.01, 0.0], [0.0, 0.01]]
C = [[2.0, 1.0], [0.0, 1.0]]
states = { lower = [-10.0, -10.0], upper = [10.0, 10.0] }
inputs = { lower = [-1.0], upper = [1.0] }
[regions]
safe = { H = [[0.5, -0.5], [0.0, 1.0], [-0.5, 0.5], [0.0, -1.0]], h = [10.0, 10.0, 10.0, 10.0] }
[spec]
formula = "G<=3 safe"
horizon = 3
[grid]
cells = [81, 81]
inputs = [3]
eps = [1.0]
K = "auto"
OPTIMIZE
[simulate]
runs = 500
seed = 0
"""


def test_optimised_weighting_from_the_case_file_lowers_delta_and_stays_certified(tmp_path):
    plain, opt = tmp_path / "plain.toml", tmp_path / "opt.toml"
    plain.write_text(CHAIN.replace("OPTIMIZE", ""), encoding="utf-8")
    opt.write_text(CHAIN.replace("OPTIMIZE", "optimize_D = true"), encoding="utf-8")
    a, b = run_case(load_case(plain), quiet=True), run_case(load_case(opt), quiet=True)
    assert a.certified and b.certified
    assert b.grid.delta[0][0] <= a.grid.delta[0][0] + 1e-12
    for r in (a, b):
        sim = r.simulation
        assert r.probability_x0 <= upper_confidence(sim.successes, sim.runs)


def test_zero_precision_runs_with_any_output_map_and_is_not_certified(tmp_path):
    text = CHAIN.replace("OPTIMIZE", "").replace('K = "auto"\n', "").replace("eps = [1.0]", "eps = [0.0]\ndelta = [[0.0]]")
    path = tmp_path / "zero.toml"
    path.write_text(text, encoding="utf-8")
    r = run_case(load_case(path), quiet=True)
    assert not r.certified and any("eps = 0" in why for why in r.not_certified_because)


def test_a_case_with_K_builds_its_abstraction_once(tmp_path, monkeypatch):
    """The deviation comes from the kernel family, so the one abstraction uses the quantified inputs."""
    from stochsynth.workflow import _run

    built = []
    real = _run.build_abstraction

    def counting(*args, **kwargs):
        built.append(args[2])
        return real(*args, **kwargs)

    monkeypatch.setattr(_run, "build_abstraction", counting)  # the name the run's stages call
    path = tmp_path / "chain.toml"
    path.write_text(CHAIN.replace("OPTIMIZE", ""), encoding="utf-8")
    report = run_case(load_case(path), quiet=True)
    assert report.certified and len(built) == 1
    U = report.result.problem.system.inputs
    # the one build is on the abstract inputs that leave room for K (x - xhat)
    assert built[0].points.max() < U.upper[0] and built[0].points.min() > U.lower[0]
    assert report.result.problem.grid.abstraction.inputs is built[0]

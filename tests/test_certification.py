"""Certified means checked (trust issue): overrides, D and the horizon, against the closed loop.

Every bound reported as certified must be at most the upper end of the closed loop's 99%
Clopper-Pearson interval; a bound resting on a number the tool did not compute or verify is
reported with ``certified = False`` and the reason.
"""

import numpy as np
import pytest

from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.controller import RefinedController
from stochsynth.errors import InvalidValueError
from stochsynth.model import LinearStochasticSystem, RegionSet
from stochsynth.roadmap import UniformSampler, WaypointTube
from stochsynth.similarity import quantify
from stochsynth.simulation import simulate
from stochsynth.spec import scltl_to_dfa
from stochsynth.synthesis import GridLayers, SynthesisProblem, synthesize
from stochsynth.workflow import load_case, run_case, shipped_case_path
from support import assert_bound_below_interval, upper_confidence


def car_park_81(tmp_path, extra_grid: str = "", extra_waypoints: str = "", name: str = "c81"):
    text = shipped_case_path("car_park_paper").read_text(encoding="utf-8")
    text = text.replace("cells = [283, 283]", "cells = [81, 81]").replace('switching = "surrogate"', 'switching = "optimal"')
    text = text.replace("surrogate_cells = [55, 55]\n", "surrogate_cells = [55, 55]\n" + extra_grid + "\n")
    text = text.replace("runs = 1000", "runs = 2000")
    path = tmp_path / f"{name}.toml"
    path.write_text(text + extra_waypoints, encoding="utf-8")
    return load_case(path)


@pytest.fixture(scope="module")
def computed(tmp_path_factory):
    return run_case(car_park_81(tmp_path_factory.mktemp("c")), quiet=True)


def test_computed_delta_is_certified_and_below_the_closed_loop(computed):
    r = computed
    assert r.certified and r.not_certified_because == ()
    assert r.grid.delta_source == "computed" and r.grid.deviation_source == "computed"
    assert r.probability_x0 <= upper_confidence(r.simulation.successes, r.simulation.runs)


@pytest.mark.parametrize("override, reason", [
    ("delta = [[0.0, 0.0], [0.0, 0.0]]", "below the Lemma A.1 value"),
    ("deviation = [0.001, 0.001]", "below the kernel's own"),
    ("deviation = [0.0353, 0.0353]", "below the kernel's own"),  # the old comment's value: 10/283 = 0.0353357
])
def test_unverified_overrides_are_not_certified(tmp_path, computed, override, reason):
    r = run_case(car_park_81(tmp_path, override), quiet=True)
    assert not r.certified and any(reason in why for why in r.not_certified_because)
    # The run still goes (users compare with papers); the optimistic number is higher than the
    # certified one and the summary does not call it certified.
    assert r.probability_x0 >= computed.probability_x0
    from stochsynth.workflow import format_summary, report_to_json

    text = format_summary(r)
    assert "NOT certified" in text and "certified lower bound" not in text
    data = report_to_json(r)
    assert data["certified"] is False and data["not_certified_because"]


def test_deviation_override_where_the_kernels_own_admits_no_delta_runs_not_certified(tmp_path):
    """40 x 40 cells (deviation 0.25): eps = 0.3 is infeasible for the kernel's own deviation,
    so the override's delta cannot be verified; the run goes on and says why."""
    text = shipped_case_path("car_park_paper").read_text(encoding="utf-8")
    text = (text.replace("cells = [283, 283]", "cells = [40, 40]").replace("eps = [0.5, 0.2]", "eps = [0.5, 0.3]")
            .replace('switching = "surrogate"', 'switching = "optimal"')
            .replace("surrogate_cells = [55, 55]\n", "deviation = [0.0353, 0.0353]\n"))
    path = tmp_path / "dev.toml"
    path.write_text(text, encoding="utf-8")
    r = run_case(load_case(path), quiet=True)
    assert not r.certified and r.probability_x0 is not None
    assert any("deviation override could not be verified" in why and "eps = 0.3 is infeasible" in why
               for why in r.not_certified_because)


def test_conservative_overrides_stay_certified(tmp_path, computed):
    dev = 10.0 / 81 * 1.001
    r = run_case(car_park_81(tmp_path, f"delta = [[0.1, 0.3], [0.1, 0.1]]\ndeviation = [{dev}, {dev}]"), quiet=True)
    assert r.certified, r.not_certified_because
    assert r.probability_x0 <= computed.probability_x0 + 1e-12


def test_shipped_comment_offers_a_sound_deviation():
    text = shipped_case_path("car_park_paper").read_text(encoding="utf-8")
    line = next(ln for ln in text.splitlines() if ln.lstrip("# ").startswith("deviation"))
    value = float(line.split("[")[1].split(",")[0])
    assert value >= 10.0 / 283  # the tensor kernel's full cell width


def test_eps_w_override_below_appendix_b_is_not_certified(tmp_path):
    text = shipped_case_path("package_delivery_waypoints_only").read_text(encoding="utf-8")
    low = tmp_path / "low.toml"
    low.write_text(text.replace("# eps_w = 2.6825", "eps_w = 2.0").replace("\neps_w = 2.6825", "\neps_w = 2.0")
                   if "eps_w" in text else text.replace("[waypoints]", "[waypoints]\neps_w = 2.0"), encoding="utf-8")
    r = run_case(load_case(low), quiet=True)
    assert not r.certified and any("App. B" in why for why in r.not_certified_because)
    assert r.waypoints.eps_w == 2.0 and r.waypoints.eps_w_computed == pytest.approx(2.6825, abs=1e-4)


# ---------------------------------------------------------------------------------------------
# D cannot be forgotten (hole 3): C = diag(1, 2)
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scaled_output():
    system = LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), np.sqrt(0.5) * np.eye(2), C=np.diag([1.0, 2.0]),
                                    states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
    regions = RegionSet({"p1": {"lower": [3, -2], "upper": [5, 0]}, "p2": {"lower": [3, 0], "upper": [5, 2]}})
    dfa = scltl_to_dfa("!p2 U p1", atoms=regions.atoms)
    ab = build_abstraction(system, Grid(system.states, (101, 101)), InputGrid.from_box(system.inputs, (3, 3)))
    sim = quantify(system, ab.deviation, [0.6, 0.3])
    return system, regions, dfa, ab, sim


def test_identity_D_is_refused_when_C_is_not_dominated(scaled_output):
    system, regions, dfa, ab, sim = scaled_output
    with pytest.raises(InvalidValueError, match=r"C\^T C <= D"):
        GridLayers(ab, eps=[0.6, 0.3], delta=sim.delta, D=np.eye(2))
    with pytest.raises(InvalidValueError, match="D is required"):
        GridLayers(ab, eps=[0.6, 0.3], delta=sim.delta)
    # with the similarity result passed whole, D is its own (and C^T C <= D holds)
    layers = GridLayers(ab, sim)
    assert np.allclose(layers.D, sim.D) and np.linalg.eigvalsh(layers.D - system.C.T @ system.C).min() >= -1e-9


def test_certified_D_bound_is_below_the_closed_loop(scaled_output):
    system, regions, dfa, ab, sim = scaled_output
    result = synthesize(SynthesisProblem(system, dfa, regions, grid=GridLayers(ab, sim)), progress=False)
    assert result.certified
    centres = ab.grid.centers()
    v = np.where(regions.label(centres @ system.C.T) == 0, result.values.grid.max(axis=0)[dfa.initial_index], -1)
    x0 = centres[int(np.argmax(np.where(v < 0.6, v, -1)))]  # a start with a bound that is not close to 1
    bound = result.probability(x0)
    out = simulate(system, RefinedController(result), x0, runs=3000, horizon=300, rng=np.random.default_rng(0))
    assert out.undecided <= 0.002 * out.runs
    assert_bound_below_interval(out, bound)
    assert bound > 0.05


def test_not_evaluated_policy_is_not_certified(scaled_output):
    system, regions, dfa, ab, sim = scaled_output
    problem = SynthesisProblem(system, dfa, regions, grid=GridLayers(ab, sim))
    r = synthesize(problem, evaluate_policy=False, progress=False)
    assert not r.certified and "not evaluated" in r.certification.reasons[0]
    assert r.values is r.fixed_point_values or np.array_equal(r.values.grid, r.fixed_point_values.grid)


# ---------------------------------------------------------------------------------------------
# A result computed for another system or other regions is not accepted as certified
# ---------------------------------------------------------------------------------------------


def _line_problem(B=0.5, goal=(10.0, 15.0)):
    from stochsynth.model import BoxRegion
    from stochsynth.roadmap import build_roadmap

    system = LinearStochasticSystem([[0.9]], [[B]], [[0.2]], states=([0.0], [20.0]), inputs=([-12.0], [12.0]))
    regions = RegionSet([BoxRegion("p", [goal[0]], [goal[1]])])
    dfa = scltl_to_dfa("F p", atoms=regions.atoms)
    roadmap = build_roadmap(system, regions, dfa, tube=WaypointTube(K=[[-1.4]], steps=1, delta_w=0.01),
                            rng=np.random.default_rng(0), sampler=UniformSampler(samples=0, extra_waypoints=[[3.0], [12.5]]))
    return system, regions, dfa, roadmap


def test_a_roadmap_of_other_regions_or_another_system_is_refused():
    import dataclasses

    system, regions, dfa, roadmap = _line_problem(goal=(6.0, 15.0))
    _, other_regions, _, _ = _line_problem(goal=(10.0, 15.0))
    with pytest.raises(InvalidValueError, match="other regions"):
        SynthesisProblem(system, dfa, other_regions, roadmap=roadmap)
    other_system = LinearStochasticSystem([[0.9]], [[1.0]], [[0.2]], states=([0.0], [20.0]), inputs=([-12.0], [12.0]))
    with pytest.raises(InvalidValueError, match="different system"):
        SynthesisProblem(other_system, dfa, regions, roadmap=roadmap)
    anonymous = dataclasses.replace(roadmap, system=None, regions=None)
    problem = SynthesisProblem(system, dfa, regions, roadmap=anonymous)
    assert not problem.certification.certified
    assert "does not record the system" in problem.certification.reasons[0]
    assert SynthesisProblem(system, dfa, regions, roadmap=roadmap).certification.certified


def test_a_similarity_result_of_another_system_or_inputs_outside_its_box_is_not_certified(scaled_output):
    import dataclasses

    system, regions, dfa, ab, sim = scaled_output
    other = LinearStochasticSystem(0.5 * np.eye(2), 0.5 * np.eye(2), np.sqrt(0.5) * np.eye(2), C=np.diag([1.0, 2.0]),
                                   states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
    foreign = quantify(other, ab.deviation, [0.6, 0.3])
    with pytest.raises(InvalidValueError, match="different system"):
        GridLayers(ab, foreign)
    anonymous = dataclasses.replace(sim, system=None)
    assert not GridLayers(ab, anonymous).certification.certified
    # with an interface gain, the abstract inputs must stay inside the box left to uhat
    with_K = quantify(system, ab.deviation, [0.6, 0.3], K=-0.8 * np.eye(2))
    wide = build_abstraction(system, ab.grid, InputGrid.from_box(system.inputs, (11, 11)))  # up to +-0.91
    assert np.any(np.abs(wide.inputs.points) > with_K.abstract_inputs.upper)
    layers = GridLayers(wide, with_K)
    assert any("leave the box" in r for r in layers.certification.reasons)
    inside = build_abstraction(system, ab.grid, InputGrid.from_box(with_K.abstract_inputs, (3, 3)))
    assert GridLayers(inside, with_K).certification.certified


def test_a_given_radius_below_appendix_b_keeps_its_trusted_slack_uncertified():
    """eps_w = 0.5 < App. B's 0.644 (K = -1.4, Delta_w = 0.01): the roadmap is built with the
    1e-12 relative endpoint tolerance of a trusted radius, and is reported as not certified."""
    from stochsynth.model import BoxRegion
    from stochsynth.roadmap import build_roadmap

    system = LinearStochasticSystem([[0.9]], [[0.5]], [[0.2]], states=([0.0], [20.0]), inputs=([-12.0], [12.0]))
    regions = RegionSet([BoxRegion("p", [10.0], [15.0])])
    dfa = scltl_to_dfa("F p", atoms=regions.atoms)
    roadmap = build_roadmap(system, regions, dfa, tube=WaypointTube(K=[[-1.4]], steps=1, delta_w=0.01, eps_w=0.5),
                            rng=np.random.default_rng(0),
                            sampler=UniformSampler(samples=0, extra_waypoints=[[3.0], [12.5]]))
    assert 0 < roadmap.endpoint_slack <= 1e-12 * 0.5
    cert = SynthesisProblem(system, dfa, regions, roadmap=roadmap).certification
    assert not cert.certified and any("App. B" in why for why in cert.reasons)

"""The tube of a roadmap as an option object (``stochsynth.roadmap.WaypointTube``).

Its checks when it is made, and that ``build_roadmap(tube=WaypointTube(...))`` gives the roadmaps
the keywords ``K``, ``steps``, ``delta_w``, ``eps_w``, ``Dw``, ``tube`` and ``input_reserve`` gave
before they moved into it: the numbers below were recorded with those keywords (commit 7735e36).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import stochsynth as ss
from stochsynth.errors import InvalidValueError
from stochsynth.roadmap import GoalSampler, UniformSampler, WaypointTube, build_roadmap
from stochsynth.similarity import WaypointPrecision, waypoint_bound
from stochsynth.spec import scltl_to_dfa
from stochsynth.workflow import load_case

K14 = -1.4 * np.eye(2)


@pytest.fixture(scope="module")
def delivery():
    case = load_case("package_delivery_heterogeneous_paper")
    return case, scltl_to_dfa(case.formula, atoms=case.regions.atoms)


# ---------------------------------------------------------------------------------------------
# checked when it is made
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "field, change, message",
    [
        ("delta_w", dict(delta_w=1.0), "delta_w must lie in [0, 1), got 1.0"),
        ("delta_w", dict(delta_w=-0.1), "delta_w must lie in [0, 1), got -0.1"),
        ("steps", dict(steps=0), "steps must be an integer >= 1, got 0"),
        ("steps", dict(steps=2.5), "steps must be an integer >= 1, got 2.5"),
        ("K", dict(K="lqr"), "K must be an (m, n) matrix or 'auto', got 'lqr'"),
        ("Dw", dict(Dw="lyapunov"), "Dw must be an (n, n) matrix, None or 'stationary', got 'lyapunov'"),
        ("tube", dict(tube="exact"), "tube must be one of ('appendix_b', 'covariance'), got 'exact'"),
        ("input_reserve", dict(K="auto", input_reserve=1.5), "input_reserve must lie in (0, 1), got 1.5"),
        ("input_reserve", dict(input_reserve=0.0), "input_reserve must lie in (0, 1), got 0.0"),
        ("eps_w", dict(eps_w=-1.0), "eps_w must be finite and > 0, got -1.0"),
        ("eps_w", dict(eps_w=float("nan")), "eps_w must be finite and > 0, got nan"),
    ],
)
def test_bad_options_are_refused_when_the_tube_is_made(field, change, message):
    """One line naming the field; the messages are those build_roadmap gave for the keywords."""
    with pytest.raises(InvalidValueError) as info:
        WaypointTube(**{"K": K14, "steps": 3, "delta_w": 1e-4, **change})
    text = str(info.value)
    assert text == message and "\n" not in text and text.startswith(field + " ")


def test_a_precision_must_fit_the_exit_budget_and_the_steps(delivery):
    case, _ = delivery
    prec = waypoint_bound(case.system, K14, 1e-4, tube="covariance", steps=3)
    with pytest.raises(InvalidValueError, match=r"^eps_w was computed for delta_w = 0.0001, but delta_w = 0.001 was given$"):
        WaypointTube(K=K14, steps=3, delta_w=1e-3, eps_w=prec)
    with pytest.raises(InvalidValueError, match=r"^steps must be 3 \(the tube radii were computed for n_s = 3\), got 4$"):
        WaypointTube(K=K14, steps=4, delta_w=1e-4, eps_w=prec)
    assert WaypointTube(K=K14, steps=3, delta_w=1e-4, eps_w=prec).eps_w is prec


def test_the_options_are_normalised_and_keyword_only():
    tube = WaypointTube(K="auto", steps=np.int64(3), delta_w=np.float32(0.25), eps_w=np.float64(2.5))
    assert type(tube.steps) is int and tube.steps == 3
    assert type(tube.delta_w) is float and tube.delta_w == 0.25
    assert type(tube.eps_w) is float and tube.eps_w == 2.5
    assert (tube.Dw, tube.tube, tube.input_reserve) == (None, "appendix_b", 0.3)
    with pytest.raises(TypeError):
        WaypointTube(K14, 3, 1e-4)
    with pytest.raises(dataclasses.FrozenInstanceError):
        tube.steps = 4
    assert ss.WaypointTube is WaypointTube


# ---------------------------------------------------------------------------------------------
# the same roadmaps as the keywords gave
# ---------------------------------------------------------------------------------------------

#: (tube options, sampler, seed, with the DFA) -> recorded (waypoints, edges, sum of the points,
#: sum of the edge inputs, eps_w, tube radii, endpoint slack, K).
RECORDED = {
    "appendix_b, given radius": (
        dict(K=K14, steps=3, delta_w=1e-4, eps_w=2.6825), UniformSampler(samples=48, max_rounds=3), 7, True,
        (73, 140, -1245.2828371859935, -3.0471247440625397, 2.6825, (2.6825,) * 4, 3.3939735852035014e-05, -1.4)),
    "covariance, precision given": (
        "precision", UniformSampler(samples=30, max_rounds=1), 1, True,
        (19, 32, -265.9213294684581, -40.26283389639492, 2.190816235536642,
         (2.190816235536642, 2.409371288596727, 2.2041692565066753, 2.190816235536642), 2.2347824391033554e-09, -1.4)),
    "covariance, radius given": (
        dict(K=K14, steps=3, delta_w=1e-4, eps_w=2.5, tube="covariance"), UniformSampler(samples=30, max_rounds=1), 1,
        True, (18, 25, -260.92565121545306, -37.11699204229608, 2.5,
               (2.5, 2.4639201478192514, 2.208738288048563, 2.5), 0.30868014563165025, -1.4)),
    "auto gain, stationary shape": (
        dict(K="auto", steps=3, delta_w=1e-4, Dw="stationary", tube="covariance"),
        UniformSampler(samples=20, max_rounds=1), 0, False,
        (9, 6, -132.92415552057514, -15.879471537349009, 2.1659252611473385,
         (2.1659252611473385, 2.2881179107742806, 2.1688085515247324, 2.1659252611473385), 2.2981425042978287e-09,
         -1.5296315260637892)),
    "tilted shape, radius below App. B": (
        dict(K=K14, steps=3, delta_w=1e-3, eps_w=0.3, Dw=np.array([[1.0, 0.3], [0.3, 0.6]])),
        UniformSampler(samples=40, max_rounds=1, extra_waypoints=[[-3.5, -3.5], [4.0, -1.25]]), 1, True,
        (39, 361, -500.137024218295, -306.2417805962539, 0.3, (0.3,) * 4, 3e-13, -1.4)),
    "goal sampler, covariance": (
        dict(K=K14, steps=3, delta_w=1e-4, tube="covariance"), "goal", 0, True,
        (151, 1265, -2496.395069169226, -661.3349504197207, 2.190816235536642,
         (2.190816235536642, 2.409371288596727, 2.2041692565066753, 2.190816235536642), 2.2347824391033554e-09, -1.4)),
}


def _check(roadmap, recorded):
    W, E, points, inputs, eps_w, radii, slack, k = recorded
    assert (roadmap.n_waypoints, len(roadmap.edges)) == (W, E)
    assert float(roadmap.points.sum()) == pytest.approx(points, rel=1e-12)
    assert float(roadmap.edges.inputs.sum()) == pytest.approx(inputs, rel=1e-9)
    assert roadmap.eps_w == eps_w and tuple(roadmap.tube_radii.tolist()) == radii
    assert roadmap.endpoint_slack == slack
    np.testing.assert_array_equal(roadmap.K, k * np.eye(2))


@pytest.mark.parametrize("name", list(RECORDED))
def test_the_tube_gives_the_roadmap_the_keywords_gave(delivery, name):
    case, dfa = delivery
    options, sampler, seed, with_dfa, recorded = RECORDED[name]
    if options == "precision":
        options = dict(K=K14, steps=3, delta_w=1e-4,
                       eps_w=waypoint_bound(case.system, K14, 1e-4, tube="covariance", steps=3))
    if sampler == "goal":
        sampler = GoalSampler(samples=48, entry_box=case.grid.region, max_rounds=10)
    tube = WaypointTube(**options)
    roadmap = build_roadmap(case.system, case.regions, dfa if with_dfa else None, tube=tube,
                            rng=np.random.default_rng(seed), sampler=sampler)
    _check(roadmap, recorded)
    construction = tube.eps_w.tube if isinstance(tube.eps_w, WaypointPrecision) else tube.tube
    assert roadmap.steps == 3 and roadmap.delta_w == tube.delta_w and roadmap.tube == construction


# ---------------------------------------------------------------------------------------------
# case files
# ---------------------------------------------------------------------------------------------


def test_a_case_file_gives_its_tube_and_the_recorded_roadmap(delivery):
    case = load_case("package_delivery_heterogeneous")
    wp = dataclasses.replace(case.waypoints, K="auto", Dw="stationary", options=(("input_reserve", 0.4),))
    tube = wp.roadmap_tube()
    assert (tube.K, tube.steps, tube.delta_w, tube.eps_w, tube.Dw, tube.tube, tube.input_reserve) == (
        "auto", 3, 1e-4, None, "stationary", "covariance", 0.4)
    dfa = scltl_to_dfa(case.formula, atoms=case.regions.atoms)
    roadmap = build_roadmap(case.system, case.regions, dfa, tube=tube, rng=np.random.default_rng(wp.seed),
                            sampler=wp.roadmap_sampler(entry_box=case.grid.region))
    _check(roadmap, (127, 1110, -2127.1008128549556, -843.0607556798037, 2.3182019042464264,
                     (2.3182019042464264, 2.769159677319539, 2.4203035669668713, 2.3182019042464264),
                     2.326923537854242e-09, -1.0832384062946252))

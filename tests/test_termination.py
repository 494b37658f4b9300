"""The stopping rule of ``synthesize`` and ``evaluate_policy`` as one object (issue 24).

``Tolerance`` checks its fields when it is made; ``synthesize(termination=...)`` refuses a
``FixedHorizon`` (the horizon is the problem's); and the object gives the numbers the old
keywords ``tolerance=`` / ``max_iterations=`` (``max_sweeps=`` of ``evaluate_policy``) gave,
recorded with them before the change (the same calls on the same problems).
"""

import inspect

import numpy as np
import pytest

import stochsynth as ss
from stochsynth import InvalidValueError, Tolerance
from stochsynth._options import DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.synthesis import FixedHorizon, GridLayers, SynthesisProblem, evaluate_policy, synthesize
from stochsynth.workflow import parse_case, run_case

A1, B1, K1, SIGMA, H, U, LOW, CELLS = 0.9, 1.0, -0.6, 0.25, 0.08, 0.3, -2.0, 50
SYS1 = ss.LinearStochasticSystem(A=[[A1]], B=[[B1]], Bw=[[SIGMA]], states=([LOW], [LOW + CELLS * H]), inputs=([-U], [U]))
REGIONS = ss.RegionSet({"goal": {"lower": [0.93], "upper": [1.61]}, "safe": {"lower": [-1.57], "upper": [1.61]}})
#: The discount the recordings were made with (the default of a reach relation then; it is 0.99999
#: since): given explicitly, so the recorded numbers still apply.
RECORDED_DISCOUNT = 0.9999
#: Recorded floats are met from below within this (the sums of 150 values): every sweep now lowers
#: its values by the rounding slack (docs/theory/synthesis.md section 2), which the recording
#: predates; sweep counts exactly.
BELOW = 1e-9


def _met_from_below(value: float, recorded: float) -> bool:
    return recorded - BELOW <= value <= recorded * (1 + 1e-15)


def _problem(horizon=None):
    """``safe U goal`` on 50 cells, a reach relation (of ``horizon`` steps), the invariant set's inputs."""
    invariant = ss.reach_relation(SYS1, [H / 2], [H / 2], steps=None, K=[[K1]])
    ab = build_abstraction(SYS1, Grid(SYS1.states, (CELLS,)), InputGrid.from_box(invariant.abstract_inputs, [5]),
                           kernel="exact")
    rel = invariant if horizon is None else ss.reach_relation(SYS1, [H / 2], [H / 2], steps=horizon, K=[[K1]])
    dfa = ss.scltl_to_dfa("safe U goal", atoms=REGIONS.atoms)
    return SynthesisProblem(SYS1, dfa, REGIONS, grid=GridLayers(ab, rel), horizon=horizon)


def _one_line_error(call, field):
    with pytest.raises(InvalidValueError) as info:
        call()
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{field} must be"), message
    return message


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"tolerance": -1.0}, "tolerance"),
    ({"tolerance": float("nan")}, "tolerance"),
    ({"max_sweeps": 0}, "max_sweeps"),
    ({"max_sweeps": 2.0}, "max_sweeps"),
    ({"max_sweeps": True}, "max_sweeps"),
    ({"max_sweeps": np.bool_(True)}, "max_sweeps"),
    ({"max_sweeps": np.float64(100.0)}, "max_sweeps"),
    ({"max_sweeps": "100"}, "max_sweeps"),
    ({"tolerance": True}, "tolerance"),
    ({"tolerance": np.bool_(False)}, "tolerance"),
    ({"tolerance": "1e-6"}, "tolerance"),
    ({"tolerance": None}, "tolerance"),
    ({"tolerance": np.array([1e-6])}, "tolerance"),
])
def test_tolerance_checks_its_fields_with_one_line_naming_the_field(kwargs, field):
    message = _one_line_error(lambda: Tolerance(**kwargs), field)
    assert repr(next(iter(kwargs.values()))) in message


@pytest.mark.parametrize(("tolerance", "max_sweeps"), [
    (np.float64(1e-6), np.int64(100)),
    (np.float32(0.5), np.uint16(100)),
    (np.int32(0), np.int8(100)),
])
def test_tolerance_takes_numpy_scalars_and_holds_python_numbers(tolerance, max_sweeps):
    rule = Tolerance(tolerance, max_sweeps)
    assert type(rule.tolerance) is float and type(rule.max_sweeps) is int
    assert rule == Tolerance(float(tolerance), 100)


def test_fixed_horizon_takes_a_numpy_integer_and_refuses_anything_else():
    steps = FixedHorizon(np.int64(5)).steps
    assert type(steps) is int and steps == 5
    for bad in (-1, 2.0, True, np.bool_(True), "5"):
        _one_line_error(lambda bad=bad: FixedHorizon(bad), "steps")


def test_the_default_stopping_rule_is_the_options_one_and_reachable_from_the_top_level():
    assert Tolerance() == Tolerance(DEFAULT_TOLERANCE, DEFAULT_MAX_ITERATIONS)
    assert inspect.signature(synthesize).parameters["termination"].default == Tolerance()
    assert ss.Tolerance is Tolerance and "Tolerance" in ss.__all__
    assert not {"tolerance", "max_iterations"} & set(inspect.signature(synthesize).parameters)


@pytest.mark.parametrize("termination", [FixedHorizon(3), 1e-6, None])
def test_synthesize_refuses_a_fixed_horizon_or_anything_but_a_tolerance(termination):
    message = _one_line_error(lambda: synthesize(_problem(), termination=termination), "termination")
    assert "SynthesisProblem(horizon=...)" in message and repr(termination) in message


def test_a_tolerance_gives_what_the_old_keywords_gave():
    """``tolerance=1e-10, max_iterations=20000`` and ``max_iterations=3``, with ``evaluation="sweeps"``
    (from 0: the accelerated evaluation's start changed after the recording)."""
    tight = synthesize(_problem(), termination=Tolerance(1e-10, 20000), evaluation="sweeps", progress=False,
                       discount=RECORDED_DISCOUNT)
    assert tight.stats.termination == Tolerance(1e-10, 20000)
    assert (tight.stats.sweeps, tight.stats.evaluation_sweeps) == (260, 317)
    assert tight.stats.converged and tight.stats.evaluation_converged and tight.certified
    assert tight.stats.final_change == pytest.approx(9.11755115851065e-11, abs=BELOW)
    assert _met_from_below(float(np.sum(tight.values.grid)), 96.01754205543298)
    assert _met_from_below(float(np.sum(tight.fixed_point_values.grid)), 95.94283352384704)
    assert _met_from_below(float(tight.values.grid[0, 0, 25]), 0.9983195664737785)

    short = synthesize(_problem(), termination=Tolerance(max_sweeps=3), evaluation="sweeps", progress=False,
                       discount=RECORDED_DISCOUNT)
    assert (short.stats.sweeps, short.stats.evaluation_sweeps) == (3, 3) and not short.stats.converged
    assert short.stats.final_change == pytest.approx(0.18778818377685708, abs=BELOW)
    assert _met_from_below(float(np.sum(short.values.grid)), 66.80389569114087)
    assert _met_from_below(float(np.sum(short.fixed_point_values.grid)), 66.83461973481063)


def test_the_summary_names_the_stopping_rule_in_the_words_of_its_object():
    """``Tolerance(1e-6, 3)``: neither the sweeps nor the evaluation from 0 converge in 3 sweeps, and the
    summary says so with the fields of ``termination=Tolerance(tolerance, max_sweeps)``."""
    short = synthesize(_problem(), termination=Tolerance(1e-6, 3), evaluation="sweeps", progress=False)
    assert not short.stats.converged and short.stats.evaluation_converged is False
    text = short.summary()
    assert "converged = False (tolerance 1.0e-06, max_sweeps 3, last change" in text
    assert "stored policy evaluated in 3 sweeps (stopped at max_sweeps 3: a bound within that many steps)" in text
    assert "max_iterations" not in text
    bounded = synthesize(_problem(horizon=5), progress=False).summary()
    assert "sweeps = 5, converged = True (horizon 5, last change" in bounded and "max_sweeps" not in bounded


def test_a_bounded_problem_makes_its_horizon_whatever_the_tolerance():
    """``tolerance=1e-3, max_iterations=2`` on a 5-step problem: 5 sweeps, as with the defaults."""
    result = synthesize(_problem(horizon=5), termination=Tolerance(1e-3, 2), progress=False)
    assert result.stats.termination == FixedHorizon(5) and result.stats.sweeps == 5
    assert _met_from_below(float(np.sum(result.values.grid)), 72.43971010975825)
    assert _met_from_below(float(result.values.grid[0, 0, 25]), 0.4892781755706018)
    default = synthesize(_problem(horizon=5), progress=False)
    assert np.array_equal(default.values.grid, result.values.grid)


def test_evaluate_policy_takes_its_synthesis_termination():
    """``tolerance=1e-10, max_sweeps=20000`` on the policy of ``tolerance=1e-9, max_iterations=5000``."""
    problem = _problem()
    result = synthesize(problem, termination=Tolerance(1e-9, 5000), progress=False, discount=RECORDED_DISCOUNT)
    values, sweeps, converged = evaluate_policy(problem, result.policy, termination=Tolerance(1e-10, 20000),
                                                evaluation="sweeps")
    assert (sweeps, converged) == (317, True)
    assert _met_from_below(float(np.sum(values.grid)), 96.01754205543298)
    _one_line_error(lambda: evaluate_policy(problem, result.policy, termination=FixedHorizon(3)), "termination")
    bounded = _problem(horizon=5)
    policy = synthesize(bounded, progress=False).policy
    # with a horizon the termination is not read: the synthesis's FixedHorizon or any Tolerance
    for termination in (FixedHorizon(5), Tolerance(1e-3, 2)):
        values, sweeps, converged = evaluate_policy(bounded, policy, termination=termination)
        assert (sweeps, converged) == (5, True)
        assert _met_from_below(float(np.sum(values.grid)), 72.43971010975825)


def test_the_case_file_keeps_its_keys_and_gives_their_tolerance():
    """``[synthesis] tolerance = 1e-5, max_iterations = 7`` (``evaluation = "sweeps"``): the old workflow's numbers."""
    case = parse_case({
        "name": "w", "x0": [0.1],
        "system": {"A": [[A1]], "B": [[B1]], "Bw": [[SIGMA]], "states": {"lower": [LOW], "upper": [LOW + CELLS * H]},
                   "inputs": {"lower": [-U], "upper": [U]}},
        "regions": {"goal": {"lower": [0.93], "upper": [1.61]}, "safe": {"lower": [-1.57], "upper": [1.61]}},
        "spec": {"formula": "safe U goal"},
        "grid": {"cells": [CELLS], "inputs": [5], "kernel": "exact"},
        "synthesis": {"tolerance": 1e-5, "max_iterations": 7, "evaluation": "sweeps",
                      "discount": RECORDED_DISCOUNT}}, source="w")
    assert case.synthesis.termination == Tolerance(1e-5, 7)
    result = run_case(case, quiet=True).result
    assert result.stats.termination == Tolerance(1e-5, 7)
    assert (result.stats.sweeps, result.stats.evaluation_sweeps) == (7, 7)
    assert result.stats.final_change == pytest.approx(0.12737574335492835, abs=BELOW)
    assert _met_from_below(float(np.sum(result.values.grid)), 79.32296246141601)
    assert _met_from_below(float(np.sum(result.fixed_point_values.grid)), 79.31371485089099)

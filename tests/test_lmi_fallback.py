"""``relation = "auto"`` and the paper's relation: instead of a refused delta = 0 relation, beside a weak one.

The refused regime: an unstable ``A`` whose input moves the state by less than a snap error per
step (``|B| max|u| < |A| deviation``), so that no gain holds the tracking error in an invariant
set within U; with a horizon the same system has a delta = 0 relation, whose per-step error boxes
grow past the regions (weak).  ``docs/theory/reach_relation.md``, section 9.
"""

import numpy as np
import pytest
from scipy.stats import binomtest

from stochsynth.abstraction import Grid
from stochsynth.abstraction.kernels import kernel_deviation
from stochsynth.errors import CaseFileError, InfeasiblePrecisionError, InvalidValueError
from stochsynth.model import LinearStochasticSystem
from stochsynth.similarity import lmi_precisions, quantify
from stochsynth.workflow import format_summary, parse_case, report_to_json, run_case

REFUSED = "delta = 0 refused: no interface gain gives a usable reach relation"
WEAK = "delta = 0's label margins take 1.54 times the narrowest region's width"


def refused_data(*, relation=None, eps=None, start=None, simulate=True, x0=1.0, horizon=None) -> dict:
    """``x+ = 1.1 x + 0.1 u + 0.6 w`` on [-5, 5], U = [-1, 1], 50 exact cells (deviation 0.1: deadbeat's
    reach 1.1 exceeds U); ``!bad U goal`` with goal [3, 4], bad [4, 5]."""
    grid = {"cells": [50], "inputs": [5], "kernel": "exact"}
    if relation is not None:
        grid["relation"] = relation
    if eps is not None:
        grid.update(eps=eps, K="auto")
    if start is not None:
        grid["start"] = start
    data = {"name": "refused", "x0": [x0],
            "system": {"A": [[1.1]], "B": [[0.1]], "Bw": [[0.6]], "states": {"lower": [-5.0], "upper": [5.0]},
                       "inputs": {"lower": [-1.0], "upper": [1.0]}},
            "regions": {"goal": {"lower": [3.0], "upper": [4.0]}, "bad": {"lower": [4.0], "upper": [5.0]}},
            "spec": {"formula": "!bad U goal"}, "grid": grid,
            "synthesis": {"tolerance": 1e-7, "max_iterations": 3000}}
    if horizon is not None:
        data["spec"]["horizon"] = horizon
    if simulate:
        data["simulate"] = {"runs": 2000, "horizon": 300 if horizon is None else horizon, "seed": 1}
    return data


def refused_case(**options):
    return parse_case(refused_data(**options), source="refused")


def _ladder():
    """The precisions the fallback tries (its own function, on the case's system and kernel deviation)."""
    case = refused_case()
    choice = lmi_precisions(case.system, kernel_deviation(Grid(case.system.states, (50,)), "exact"), K="auto")
    return [list(choice.precisions)] + [[float(s.precisions[0])] for s in choice.singles]


@pytest.mark.parametrize(("options", "reason", "lowest"), [({}, REFUSED, 0.2), ({"x0": 2.5, "horizon": 5}, WEAK, 0.45)],
                         ids=["refused", "weak"])
def test_auto_certifies_at_least_every_relation_it_chose_from_and_at_most_the_closed_loop(options, reason, lowest):
    report = run_case(refused_case(**options), quiet=True)
    g = report.grid
    assert report.certified and g.relation == "auto" and g.relation_used == "lmi"
    assert g.relation_reason.startswith(reason)
    assert g.eps_source == "computed" and g.delta_source == "computed" and "eps_0" in g.precision_choice
    bound = report.probability_x0
    assert bound > lowest  # a bound worth having (the closed loop: about 80% and 90%)
    ladder = _ladder()
    assert len(ladder) == 6 and len(ladder[0]) == 5
    independent = {}
    for eps in ladder:  # each set of precisions it chose from, as its own relation = "lmi" case
        lmi = run_case(refused_case(eps=eps, simulate=False, **options), quiet=True)
        assert lmi.certified
        independent[tuple(eps)] = lmi
        assert bound >= lmi.probability_x0 - 1e-12, eps
    kept = independent[tuple(g.eps)]  # the one kept is the case naming its precisions, number for number
    assert bound == kept.probability_x0 and g.delta == kept.grid.delta and g.K == kept.grid.K
    if reason == WEAK:  # and the delta = 0 relation it was computed beside, as its own case
        reach = run_case(refused_case(relation="reach", simulate=False, **options), quiet=True)
        assert reach.certified and reach.grid.relation_used == "reach" and bound > reach.probability_x0 + 0.1
        assert f"delta = 0 {reach.probability_x0:.4g}" in g.precision_choice
    sim = report.simulation
    assert bound <= binomtest(sim.successes, sim.runs).proportion_ci(0.999, method="exact").high
    assert report.simulation_result.diagnostics["inputs_outside_U"] == 0


def test_a_delta_0_relation_that_is_not_weak_is_computed_alone():
    data = refused_data(simulate=False)
    data["system"]["A"] = [[0.9]]  # stable: deadbeat's reach 0.9 fits U, margins 0.1 of the goal's width 1
    report = run_case(parse_case(data), quiet=True)
    g = report.grid
    assert g.relation_used == "reach" and g.relation_reason is None and g.precision_choice is None


def test_beside_a_weak_delta_0_relation_that_certifies_more_it_is_kept():
    """Section 9's plane with a horizon of 10: delta = 0's margins 0.60 at step 10 (1.2 of the goal's width)."""
    data = {"name": "plane", "x0": [2.5, -0.5],
            "system": {"A": [[1.02, 0.0], [0.0, 1.02]], "B": [[0.045, 0.0], [0.0, 0.045]],
                       "Bw": [[0.3, 0.0], [0.0, 0.3]], "states": {"lower": [-5.0, -5.0], "upper": [5.0, 5.0]},
                       "inputs": {"lower": [-1.0, -1.0], "upper": [1.0, 1.0]}},
            "regions": {"p1": {"lower": [3.0, -1.0], "upper": [5.0, 0.0]}, "p2": {"lower": [3.0, 0.0], "upper": [5.0, 1.0]}},
            "spec": {"formula": "!p2 U p1", "horizon": 10},
            "grid": {"cells": [101, 101], "inputs": [3, 3], "kernel": "exact"}}
    report = run_case(parse_case(data), quiet=True)
    g = report.grid
    assert g.relation_used == "reach" and g.relation_reason.startswith("delta = 0's label margins take 1.2 times")
    reach = run_case(parse_case({**data, "grid": {**data["grid"], "relation": "reach"}}), quiet=True)
    assert report.probability_x0 == reach.probability_x0 > 0.15
    tried = g.precision_choice.split("the bound at x0 with each (the largest certified one kept): ")[1].split(", [")
    bounds = [float(item.rsplit(" ", 1)[1]) for item in tried]
    assert len(bounds) == 7 and tried[0].startswith("delta = 0 ") and max(bounds) == bounds[0] > bounds[1]
    summary = format_summary(report)
    assert "auto: delta = 0 (reach relation) (delta = 0's label margins" in summary
    row = next(line for line in summary.splitlines() if line.strip().startswith("paper's relation"))
    assert "computed beside it: the ladder eps = [" in row


def test_the_report_says_what_happened():
    report = run_case(refused_case(simulate=False), quiet=True)
    summary = format_summary(report)
    row = next(line for line in summary.splitlines() if line.strip().startswith("relation"))
    assert f"auto: the paper's (eps, delta) relation ({REFUSED}" in row
    eps_row = next(line for line in summary.splitlines() if line.strip().startswith("eps "))
    assert "(computed: the ladder eps = [" in eps_row and "the bound at x0 with each" in eps_row
    data = report_to_json(report)["grid"]
    assert data["relation_used"] == "lmi" and data["relation_reason"].startswith(REFUSED)
    assert data["eps"] == list(report.grid.eps) and data["eps_source"] == "computed"


def test_without_x0_the_layers_are_quantified_together():
    data = {k: v for k, v in refused_data(simulate=False).items() if k != "x0"}
    report = run_case(parse_case(data), quiet=True)
    assert report.grid.relation_used == "lmi" and report.certified and len(report.grid.eps) == 5
    assert report.probability_x0 is None and "the bound at x0" not in report.grid.precision_choice


def test_an_explicit_reach_relation_and_a_point_start_still_refuse_in_one_line():
    with pytest.raises(CaseFileError, match=r"relation = 'reach', K: no interface gain") as info:
        run_case(refused_case(relation="reach"), quiet=True)
    assert "\n" not in str(info.value)
    with pytest.raises(CaseFileError, match=r"relation = 'auto': the delta = 0 relation is refused \(no interface "
                                            r"gain.*start = 'point' needs it") as info:
        run_case(refused_case(start="point"), quiet=True)
    assert "\n" not in str(info.value)


def uncontrollable_data(*, a=1.1, cells=(20, 20), x0=(0.0, 0.0), horizon=None, relation=None) -> dict:
    """``x+ = (a x_1, 0.5 x_2 + u + 0.6 w)`` on [-5, 5]^2, U = [-1, 1], exact cells; ``!bad U goal`` with
    goal [3, 4] x [-1, 1], bad [4, 5] x [-1, 1].  For ``a > 1`` axis 1 is unstable with no input and
    no noise: no gain makes ``A + B K`` Schur stable (its eigenvalue ``a`` stays), so Lemma A.1
    certifies no precision, and without a horizon no invariant delta = 0 relation exists either."""
    data = refused_data(simulate=False)
    data.update(x0=list(x0), regions={"goal": {"lower": [3.0, -1.0], "upper": [4.0, 1.0]},
                                      "bad": {"lower": [4.0, -1.0], "upper": [5.0, 1.0]}})
    data["grid"] = {"cells": list(cells), "inputs": [3], "kernel": "exact"}
    if relation is not None:
        data["grid"]["relation"] = relation
    data["system"] = {"A": [[a, 0.0], [0.0, 0.5]], "B": [[0.0], [1.0]], "Bw": [[0.0], [0.6]],
                      "states": {"lower": [-5.0, -5.0], "upper": [5.0, 5.0]}, "inputs": {"lower": [-1.0], "upper": [1.0]}}
    if horizon is not None:
        data["spec"]["horizon"] = horizon
    return data


def test_both_relations_impossible_is_one_line_naming_both_reasons():
    with pytest.raises(CaseFileError) as info:
        run_case(parse_case(uncontrollable_data()), quiet=True)
    message = str(info.value)
    assert "\n" not in message
    assert "[grid] relation = 'auto': the delta = 0 relation is refused (no interface gain" in message
    assert "not Schur stable" in message
    assert "and the paper's (eps, delta) relation too (no precision is certified by Lemma A.1" in message


def test_the_ladder_spans_twice_the_smallest_certified_precision_each_rung_certified():
    case = refused_case()
    deviation = [0.1]
    choice = lmi_precisions(case.system, deviation, K="auto")
    eps = np.asarray(choice.precisions)
    np.testing.assert_allclose(eps / choice.smallest, 2.0 ** (np.arange(5) / 4), rtol=1e-12)
    # no precision much below eps_0 is certified; eps_0 is (with the gain chosen for it)
    assert choice.smallest <= 0.1 * 1.02
    for single in choice.singles:
        again = quantify(case.system, deviation, single.precisions, K=single.K)
        np.testing.assert_array_equal(again.delta_matrix, single.delta_matrix)
    assert choice.joint.delta_matrix.shape == (5, 5) and np.all(choice.joint.delta_matrix < 1)
    assert choice.candidates() == (choice.joint, *choice.singles)
    one = lmi_precisions(case.system, deviation, K="auto", rungs=1)
    assert one.precisions == (one.smallest,) and one.candidates() == (one.joint,)


def test_lmi_precisions_refuses_bad_options_and_an_impossible_relation_in_one_line():
    s = LinearStochasticSystem(A=[[1.1]], B=[[0.1]], Bw=[[0.3]], states=([-5.0], [5.0]), inputs=([-1.0], [1.0]))
    for kwargs, fragment in (({"K": "lqr"}, "K must be 'auto'"), ({"rungs": 0}, "rungs must be"),
                             ({"rungs": None}, "rungs must be"), ({"rungs": True}, "rungs must be"),
                             ({"rungs": float("nan")}, "rungs must be"), ({"rungs": float("inf")}, "rungs must be"),
                             ({"span": 0.5}, "span must be"), ({"span": "2"}, "span must be"),
                             ({"span": None}, "span must be"), ({"ceiling": -1.0}, "ceiling must be"),
                             ({"ceiling": "1"}, "ceiling must be")):
        with pytest.raises(InvalidValueError, match=fragment) as bad:
            lmi_precisions(s, [0.1], **{"K": "auto", **kwargs})
        assert "\n" not in str(bad.value)
    with pytest.raises(InfeasiblePrecisionError, match=r"no precision up to 0\.05 \(the ceiling\) .*the given K") as info:
        lmi_precisions(s, [0.1], K=[[0.0]], ceiling=0.05)  # below the deviation
    assert "\n" not in str(info.value) and info.value.smallest_feasible == np.inf


def test_a_roadmap_without_waypoints_beside_the_grid_simulates():
    """A waypoint layer whose roadmap keeps no waypoint (here its tubes are too wide for this line)
    leaves the grid alone: the heterogeneous controller runs (its waypoint-to-grid table has no
    column; reading it for every run raised numpy's IndexError), with the grid's bound and closed loop."""
    from stochsynth.simulation import simulate

    data = refused_data(simulate=False, eps=[0.10009765625])
    data["waypoints"] = {"samples": 30, "steps": 3, "delta": 0.05, "K": [[-2.0]]}
    report = run_case(parse_case(data, source="no-waypoints"), quiet=True)
    assert report.result.problem.roadmap.n_waypoints == 0 and report.certified
    out = simulate(report.result.problem.system, report.result.controller(), np.array([1.0]), runs=400,
                   horizon=300, rng=np.random.default_rng(0))
    assert out.successes > 0  # undecided runs (the undiscounted policy dawdles) count as failures here
    assert report.probability_x0 <= binomtest(out.successes, out.runs).proportion_ci(0.999, method="exact").high


def test_a_candidate_without_memory_is_skipped_and_said_the_first_is_not(monkeypatch):
    """A later candidate whose abstraction would not fit the memory (``MemoryBudgetError``) is skipped
    and the report says so; the run keeps the best of the others, as certified as before.  Without a
    candidate done yet the error stands (nothing to keep)."""
    from stochsynth.errors import MemoryBudgetError
    from stochsynth.workflow import _run

    reference = run_case(refused_case(simulate=False), quiet=True)
    real, calls = _run._build_abstraction, []

    def second_too_large(case, box=None, cells=None):
        calls.append(box)
        if len(calls) == 2:
            raise MemoryBudgetError("the abstraction needs about 9 GB, 1 GB available")
        return real(case, box, cells)

    monkeypatch.setattr(_run, "_build_abstraction", second_too_large)
    report = run_case(refused_case(simulate=False), quiet=True)
    assert report.certified and report.grid.relation_used == "lmi"
    assert "(skipped: the abstraction needs about 9 GB" in report.grid.precision_choice
    assert report.probability_x0 <= reference.probability_x0 + 1e-12  # one candidate fewer
    calls.clear()
    monkeypatch.setattr(_run, "_build_abstraction", lambda *a, **k: (_ for _ in ()).throw(
        MemoryBudgetError("the abstraction needs about 9 GB, 1 GB available")))
    with pytest.raises(MemoryBudgetError, match="9 GB"):
        run_case(refused_case(simulate=False), quiet=True)


def test_beside_a_weak_delta_0_relation_a_paper_relation_not_certified_leaves_delta_0_alone():
    """Axis 1 grows by a = 1.05 with no input (:func:`uncontrollable_data`): within 5 steps the delta = 0
    relation exists, its axis-1 margin ``r_{k+1} = a r_k + 0.05`` from half a cell, 0.05, reaching
    0.34 at step 5 (0.68 of the goal's width 1: weak), while the paper's relation is not certified
    (no gain moves the eigenvalue 1.05).  The run keeps delta = 0, with the bound of the delta = 0
    relation run alone, and says why."""
    options = {"a": 1.05, "cells": (100, 20), "x0": (2.8, 0.0), "horizon": 5}
    report = run_case(parse_case(uncontrollable_data(**options)), quiet=True)
    r = 0.05
    for _ in range(5):
        r = 1.05 * r + 0.05
    share = 2 * r / 1.0
    assert 0.5 <= share < 1  # weak, with a robust interior of the goal left
    g = report.grid
    assert g.relation == "auto" and g.relation_used == "reach" and g.precision_choice is None
    assert g.relation_reason.startswith(f"delta = 0's label margins take {share:.3g} times the narrowest region's "
                                        "width, so the paper's relation was tried beside it, not certified (no "
                                        "precision is certified by Lemma A.1")
    assert g.relation_reason.endswith("); delta = 0 kept")
    alone = run_case(parse_case(uncontrollable_data(relation="reach", **options)), quiet=True)
    assert alone.grid.relation_used == "reach" and alone.grid.relation_reason is None
    assert report.certified and alone.certified and report.probability_x0 == alone.probability_x0 > 0.5
    row = next(line for line in format_summary(report).splitlines() if line.strip().startswith("relation"))
    assert "auto: delta = 0 (reach relation) (delta = 0's label margins take 0.68 times" in row
    assert report.cost.timings_s.relation_selection is None  # one candidate: nothing selected


@pytest.mark.parametrize(("options", "tried"), [({}, 6), ({"x0": 2.5, "horizon": 5}, 7)], ids=["refused", "weak"])
def test_the_relation_selection_has_its_own_timing_the_kept_candidate_the_abstraction_and_synthesis(
        monkeypatch, options, tried):
    """Auto tries the ladder's candidates (beside delta = 0 where it is weak): ``abstraction`` and
    ``synthesis`` are the kept one's (its build and its synthesis as timed here, inside the run's own
    timers; the joint ladder's, built by the abstraction stage where delta = 0 is refused, by the
    selection where delta = 0 comes first), and ``relation_selection`` at least every other build
    and synthesis timed here; the stages add up to at most ``total``.  Each synthesis is made 0.1 s
    longer, so that one and all of them differ by far more than the timers' overhead."""
    import time

    from stochsynth.workflow import _run

    builds, syntheses = [], {}  # in call order; per candidate's precisions

    def build(*args, real=_run._build_abstraction):
        start = time.perf_counter()
        value = real(*args)
        builds.append(time.perf_counter() - start)
        return value

    def synthesise(case, state, real=_run._synthesise):
        start = time.perf_counter()
        real(case, state)
        time.sleep(0.1)
        key = "delta = 0" if state.reach is not None else tuple(state.similarity_used.precisions)
        syntheses[key] = time.perf_counter() - start

    monkeypatch.setattr(_run, "_build_abstraction", build)
    monkeypatch.setattr(_run, "_synthesise", synthesise)
    report = run_case(refused_case(simulate=False, **options), quiet=True)
    t, kept = report.cost.timings_s, list(syntheses).index(tuple(report.grid.eps))
    assert report.grid.relation_used == "lmi" and len(syntheses) == tried  # the ladder, its 5 rungs (, delta = 0)
    assert len(builds) == tried  # each gain leaves uhat its own input box (the abstraction stage's: the first's)
    assert kept == tried - 6  # the joint ladder's: refused, the first candidate; weak, the second (after delta = 0)
    slack = 0.05  # the run's timers around ours
    assert list(syntheses.values())[kept] <= t.synthesis <= list(syntheses.values())[kept] + slack
    assert builds[kept] <= t.abstraction <= builds[kept] + slack
    assert t.relation_selection >= sum(builds) + sum(syntheses.values()) - t.abstraction - t.synthesis > 0.5
    stages = [getattr(t, name) for name in ("dfa", "quantification", "abstraction", "synthesis", "relation_selection")]
    assert None not in stages and sum(stages) <= t.total
    assert report_to_json(report)["cost"]["timings_s"]["relation_selection"] == t.relation_selection
    row = next(line for line in format_summary(report).splitlines() if "time relation selection" in line)
    assert row.split() == ["time", "relation", "selection", f"{t.relation_selection:.3f}", "s"]

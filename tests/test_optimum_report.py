"""``[synthesis] optimum_bound``: the abstraction's optimum beside the certified bound, in the summary and the JSON.

The bounds themselves are checked against an independent robust dynamic programme in
tests/test_invariant_relation.py; here, what a run reports of them and when it reports none.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from stochsynth.errors import CaseFileError
from stochsynth.workflow import format_summary, parse_case, report_to_json, run_case


def _case(**synthesis):
    return {
        "name": "optimum", "x0": [0.1],
        "system": {"A": [[0.9]], "B": [[1.0]], "Bw": [[0.25]], "states": {"lower": [-2.0], "upper": [2.0]},
                   "inputs": {"lower": [-0.4], "upper": [0.4]}},
        "regions": {"goal": {"lower": [0.93], "upper": [1.61]}, "safe": {"lower": [-1.57], "upper": [1.61]}},
        "spec": {"formula": "safe U goal"},
        "grid": {"cells": [50], "inputs": [5], "kernel": "exact"},
        "synthesis": {"optimum_bound": True, **synthesis},
    }


def test_a_run_reports_the_optimum_between_its_bounds():
    report = run_case(parse_case(_case(), source="optimum"), quiet=True)
    o = report.bound.optimum
    assert o is not None and o.reason is None and o.sweeps > 0
    assert o.lower is not None and o.upper is not None and o.largest_gap is not None
    assert report.probability_x0 - 1e-12 <= o.lower <= o.upper <= 1.0
    assert 0.0 <= o.upper - report.probability_x0 <= o.largest_gap
    text = format_summary(report)
    assert "abstraction's optimum" in text and f"{o.upper:.6g}]" in text
    data = json.loads(json.dumps(report_to_json(report)))
    assert data["bound"]["optimum"]["upper"] == pytest.approx(o.upper, rel=0, abs=0)
    assert report.cost.timings_s.optimum is not None


def test_without_the_key_nothing_is_computed():
    data = _case()
    del data["synthesis"]["optimum_bound"]
    report = run_case(parse_case(data, source="optimum"), quiet=True)
    assert report.bound.optimum is None and report.cost.timings_s.optimum is None
    assert "abstraction's optimum" not in format_summary(report)


def test_a_horizon_and_a_point_start_say_why_there_is_no_upper_bound():
    bounded = _case()
    bounded["spec"]["horizon"] = 5
    o = run_case(parse_case(bounded, source="optimum"), quiet=True).bound.optimum
    assert o is not None and o.upper is None and "backward induction" in o.reason
    point = _case()
    point["grid"]["start"] = "point"
    o = run_case(parse_case(point, source="optimum"), quiet=True).bound.optimum
    assert o is not None and o.upper is None and o.lower is None and "point start" in o.reason
    assert o.largest_gap is not None and np.isfinite(o.largest_gap)


def test_the_key_takes_a_boolean_only():
    with pytest.raises(CaseFileError) as info:
        parse_case(_case(optimum_bound="yes"), source="optimum")
    assert "optimum_bound" in str(info.value) and "\n" not in str(info.value)

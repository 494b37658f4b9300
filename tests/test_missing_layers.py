"""Calls that need a layer kind the problem lacks name what is missing (no AttributeError on None)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.controller import GridMode, RefinedController, WaypointMode
from stochsynth.errors import InvalidValueError
from stochsynth.model import BoxRegion, LinearStochasticSystem, RegionSet
from stochsynth.roadmap import UniformSampler, WaypointTube
from stochsynth.roadmap._waypoints import build_roadmap
from stochsynth.spec import scltl_to_dfa
from stochsynth.synthesis import SynthesisProblem, synthesize
from stochsynth.workflow import parse_case, run_case, save_values
from support import solve_grid


def integrator():
    return LinearStochasticSystem([[1.0]], [[1.0]], [[0.1]], states=([0.0], [30.0]), inputs=([-10.0], [10.0]))


@pytest.fixture(scope="module")
def goal():
    regions = RegionSet([BoxRegion("p", [20.0], [30.0])])
    return regions, scltl_to_dfa("F p", atoms=regions.atoms)


@pytest.fixture(scope="module")
def waypoint_result(goal):
    regions, dfa = goal
    system = integrator()
    roadmap = build_roadmap(system, regions, dfa, tube=WaypointTube(K=[[-0.5]], steps=1, delta_w=0.1, eps_w=1.0),
                            rng=np.random.default_rng(0),
                            sampler=UniformSampler(samples=0, extra_waypoints=[[5.0], [13.0], [21.5]]))
    return synthesize(SynthesisProblem(system, dfa, regions, roadmap=roadmap), progress=False)


@pytest.fixture(scope="module")
def grid_result(goal):
    regions, dfa = goal
    system = integrator()
    abstraction = build_abstraction(system, Grid(system.states, 30), InputGrid.from_box(system.inputs, 5))
    return solve_grid(abstraction, dfa, regions, eps=0.0, delta=0.0)


def test_related_cells_needs_grid_layers(waypoint_result):
    assert waypoint_result.probability([12.5]) == pytest.approx(0.9)  # waypoint 13: one edge into p
    with pytest.raises(InvalidValueError, match="grid layers"):
        waypoint_result.related_cells([12.5], 0)


def test_modes_need_their_layer_kind(waypoint_result, grid_result):
    with pytest.raises(InvalidValueError, match="grid layers"):
        GridMode(waypoint_result)
    with pytest.raises(InvalidValueError, match="roadmap"):
        WaypointMode(grid_result, relation_tolerance=1e-9)
    # the refined controller builds only the modes a result has
    assert [m.name for m in RefinedController(waypoint_result).modes] == ["waypoint"]
    assert [m.name for m in RefinedController(grid_result).modes] == ["grid"]


def test_save_values_needs_the_result(tmp_path):
    case = parse_case({
        "name": "tiny",
        "system": {"A": [[1.0]], "B": [[1.0]], "Bw": [[0.1]], "states": {"lower": [0.0], "upper": [30.0]},
                   "inputs": {"lower": [-10.0], "upper": [10.0]}},
        "regions": {"p": {"lower": [20.0], "upper": [30.0]}},
        "spec": {"formula": "F p"},
        "grid": {"cells": [30], "inputs": [5], "eps": [0.0], "delta": [[0.0]]},
        "synthesis": {"progress": False},
    })
    report = run_case(case, quiet=True)
    with np.load(save_values(report, tmp_path / "values.npz")) as data:
        assert data["values"].shape == (1, report.case.dfa_states, 30)
    with pytest.raises(InvalidValueError, match="SynthesisResult"):
        save_values(dataclasses.replace(report, result=None), tmp_path / "none.npz")

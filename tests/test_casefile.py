"""Case files: schema validation, error messages, shipped cases with the paper's parameters."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from stochsynth.errors import CaseFileError, StochsynthError
from stochsynth.model import LinearStochasticSystem, RegionSet
from stochsynth.workflow import (
    DEFAULT_CASE,
    Case,
    load_case,
    parse_case,
    shipped_case_path,
    shipped_cases,
)
from support import PHI_PD

SOURCE = "mine.toml"


def minimal_case() -> dict:
    """A small valid case as decoded from TOML (both layers, simulation)."""
    return {
        "name": "tiny",
        "x0": [0.0, 0.0],
        "system": {
            "A": [[0.9, 0.0], [0.0, 0.9]],
            "B": [[0.5, 0.0], [0.0, 0.5]],
            "Bw": [[0.5, 0.0], [0.0, 0.5]],
            "states": {"lower": [-5, -5], "upper": [5, 5]},
            "inputs": {"lower": [-1, -1], "upper": [1, 1]},
        },
        "regions": {
            "p1": {"lower": [3, -1], "upper": [5, 0]},
            "p2": {"lower": [3, 0], "upper": [5, 1]},
        },
        "spec": {"formula": "!p2 U p1"},
        "grid": {"cells": [10, 10], "inputs": [3, 3], "eps": [0.5, 0.2]},
        "waypoints": {"samples": 5, "steps": 3, "delta": 1e-4},
        "synthesis": {"tolerance": 1e-6},
        "simulate": {"runs": 10},
    }


def error_of(data: dict) -> str:
    with pytest.raises(CaseFileError) as info:
        parse_case(data, source=SOURCE)
    message = str(info.value)
    assert message.startswith(SOURCE), message
    return message


def test_minimal_case_builds_frozen_case_with_defaults():
    case = parse_case(minimal_case(), source=SOURCE)
    assert isinstance(case, Case)
    assert isinstance(case.system, LinearStochasticSystem)
    assert isinstance(case.regions, RegionSet)
    assert case.regions.atoms == ("p1", "p2")
    assert np.array_equal(case.system.C, np.eye(2))
    assert case.grid.kernel == "tensor" and case.grid.switching == "optimal"
    assert case.grid.region == case.system.states
    assert case.grid.sublattice == 1 and case.grid.delta is None and case.grid.K is None
    # one default per option, the library's (stochsynth._options)
    from stochsynth._options import DEFAULT_WAYPOINT_OPERATOR

    assert case.waypoints.operator == DEFAULT_WAYPOINT_OPERATOR == "multiplicative" and case.waypoints.seed == 0
    assert np.array_equal(case.waypoints.K, np.zeros((2, 2)))
    assert case.synthesis.max_iterations == 1000 and case.synthesis.progress is None
    assert case.synthesis.threads is None and np.array_equal(case.system.offset, np.zeros(2))
    assert case.simulate.runs == 10 and case.simulate.horizon == 200
    assert case.horizon is None and case.path is None


def test_case_objects_are_immutable():
    case = parse_case(minimal_case(), source=SOURCE)
    for obj in (case, case.grid, case.waypoints, case.synthesis, case.simulate):
        with pytest.raises(dataclasses.FrozenInstanceError):
            obj.name = "x"  # any attribute: frozen dataclasses refuse every assignment
    for array in (case.x0, case.grid.eps, case.waypoints.K):
        with pytest.raises(ValueError):
            array[0] = 1.0


@pytest.mark.parametrize(
    "section, valid",
    [
        (None, ["name", "x0", "system", "regions", "spec", "grid", "waypoints", "simulate"]),
        ("system", ["A", "B", "Bw", "noise_cov", "C", "offset", "states", "inputs"]),
        ("spec", ["formula", "horizon"]),
        ("grid", ["cells", "inputs", "region", "kernel", "eps", "delta", "deviation", "K", "optimize_D",
                  "switching", "surrogate_cells", "sublattice"]),
        ("waypoints", ["samples", "steps", "delta", "K", "seed", "operator", "eps_w", "max_rounds"]),
        ("synthesis", ["tolerance", "max_iterations", "progress", "threads"]),
        ("simulate", ["runs", "horizon", "seed"]),
    ],
)
def test_unknown_key_lists_the_valid_keys(section, valid):
    data = minimal_case()
    (data if section is None else data[section])["colour"] = 1
    message = error_of(data)
    assert "unknown key 'colour'" in message
    if section is not None:
        assert f"[{section}]" in message
    for key in valid:
        assert key in message


def test_unknown_key_in_a_box_and_a_region():
    data = minimal_case()
    data["system"]["states"]["middle"] = [0, 0]
    assert "[system.states]" in error_of(data)
    data = minimal_case()
    data["regions"]["p1"]["centre"] = [0, 0]
    message = error_of(data)
    assert "[regions.p1]" in message and "lower" in message and "upper" in message


def test_shape_error_names_file_matrix_and_shapes():
    data = minimal_case()
    data["system"]["B"] = [[0.5, 0.0], [0.0, 0.5], [1.0, 1.0]]
    message = error_of(data)
    assert "[system] B" in message and "(2, *)" in message and "(3, 2)" in message


@pytest.mark.parametrize(
    "key, value, expected",
    [("A", [[0.9, 0.0]], "square"), ("C", [[1.0, 0.0, 0.0]], "(*, 2)"), ("Bw", [[0.5], [0.5], [0.5]], "(2, *)")],
)
def test_system_shape_errors(key, value, expected):
    data = minimal_case()
    data["system"][key] = value
    message = error_of(data)
    assert f"[system] {key}" in message and expected in message


def test_ragged_matrix_and_wrong_dimension_box():
    data = minimal_case()
    data["system"]["A"] = [[0.9, 0.0], [0.0]]
    assert "different lengths" in error_of(data)
    data = minimal_case()
    data["system"]["inputs"] = {"lower": [-1], "upper": [1]}
    message = error_of(data)
    assert "[system] inputs" in message and "dimension 2" in message


def test_noise_cov_instead_of_bw_and_exactly_one_of_them():
    data = minimal_case()
    del data["system"]["Bw"]
    data["system"]["noise_cov"] = [[0.5, 0.0], [0.0, 0.5]]
    case = parse_case(data)
    assert np.allclose(case.system.noise_cov, 0.5 * np.eye(2))
    data["system"]["noise_cov"] = [[-1.0, 0.0], [0.0, 0.5]]
    assert "noise_cov" in error_of(data) and "semi-definite" in error_of(data)
    data["system"]["Bw"] = [[0.5, 0.0], [0.0, 0.5]]
    assert "exactly one of 'Bw' and 'noise_cov'" in error_of(data)


@pytest.mark.parametrize(
    "section, key, value, expected",
    [
        ("grid", "cells", "283", "an array of integers"),
        ("grid", "cells", [283.0, 283.0], "an array of integers"),
        ("grid", "eps", ["big", 0.2], "an array of numbers"),
        ("synthesis", "tolerance", "small", "a number"),
        ("synthesis", "tolerance", True, "a number"),
        ("synthesis", "progress", 1, "a boolean"),
        ("waypoints", "samples", 4.5, "an integer"),
        ("spec", "formula", 3, "a string"),
        ("system", "A", 0.9, "a matrix"),
        ("system", "states", [-5, 5], "a table"),
        (None, "name", 7, "a string"),
        (None, "x0", "origin", "an array of numbers"),
    ],
)
def test_wrong_type_names_the_key_and_the_expected_type(section, key, value, expected):
    data = minimal_case()
    (data if section is None else data[section])[key] = value
    message = error_of(data)
    assert key in message and f"expected {expected}" in message
    if section is not None:
        assert f"[{section}] {key}" in message


@pytest.mark.parametrize("section", ["system", "regions", "spec"])
def test_missing_required_section(section):
    data = minimal_case()
    del data[section]
    assert f"missing required key(s) '{section}'" in error_of(data)


def test_missing_required_keys_are_named():
    data = minimal_case()
    del data["grid"]["eps"], data["grid"]["cells"]
    data["grid"]["relation"] = "lmi"  # the paper's relation needs its precisions
    message = error_of(data)
    assert "[grid]" in message and "'cells'" in message and "'eps'" in message
    data = minimal_case()
    del data["name"]
    assert "'name'" in error_of(data)


def test_grid_or_waypoints_required_but_each_optional():
    data = minimal_case()
    del data["grid"]
    assert parse_case(data).grid is None
    data = minimal_case()
    del data["waypoints"]
    assert parse_case(data).waypoints is None
    del data["grid"]
    assert "at least one of the sections [grid] and [waypoints]" in error_of(data)


def test_zero_precision_needs_delta():
    data = minimal_case()
    data["grid"]["eps"] = [0.0]
    assert "explicit [grid] delta" in error_of(data)
    data["grid"]["delta"] = [[0.05]]
    case = parse_case(data)
    assert case.grid.delta.tolist() == [[0.05]]  # runs, reported as not certified (test_certification)


def test_offset_and_interface_gain_are_read_and_checked():
    data = minimal_case()
    data["system"]["offset"] = [0.5, -0.25]
    data["grid"]["K"] = [[-0.5, 0.0], [0.0, -0.5]]
    case = parse_case(data)
    assert case.system.offset.tolist() == [0.5, -0.25] and case.grid.K.tolist() == [[-0.5, 0.0], [0.0, -0.5]]
    data["grid"]["K"] = "auto"
    assert parse_case(data).grid.K == "auto"
    for section, key, value, expected in [
        ("system", "offset", [1.0, 2.0, 3.0], "expected 2 entries"),
        ("system", "offset", "big", "an array of numbers"),
        ("grid", "K", [[1.0, 0.0]], "(2, 2)"),
        ("grid", "K", "manual", '"auto"'),
    ]:
        bad = minimal_case()
        bad[section][key] = value
        message = error_of(bad)
        assert f"[{section}] {key}" in message and expected in message, message


def test_grid_value_checks():
    cases = [
        ("cells", [10, 10, 10], "expected 2 entries"),
        ("inputs", [0, 3], "integers >= 1"),
        ("delta", [[0.0, 0.1]], "(2, 2)"),
        ("delta", [[0.0, 1.5], [0.0, 0.0]], "[0, 1)"),
        ("kernel", "fast", "'tensor' or 'exact'"),
        ("switching", "surrogate", "surrogate_cells"),
        ("region", {"lower": [-9, -5], "upper": [6, 3]}, "sub-box"),
        ("deviation", [0.1], "2 entries"),
        ("sublattice", 0, ">= 1"),
    ]
    for key, value, expected in cases:
        data = minimal_case()
        data["grid"][key] = value
        message = error_of(data)
        assert "[grid] " in message and key in message and expected in message, message


def test_grid_and_waypoint_options_are_read():
    data = minimal_case()
    data["grid"].update(
        region={"lower": [-4, -4], "upper": [5, 3]},
        kernel="exact",
        delta=[[0.0, 0.168], [0.0, 0.0169]],
        deviation=[0.0353, 0.0353],
        switching="surrogate",
        surrogate_cells=[5, 5],
        sublattice=2,
    )
    data["waypoints"].update(K=[[-1.4, 0.0], [0.0, -1.4]], operator="multiplicative", eps_w=2.6825, seed=3)
    data["synthesis"]["progress"] = True
    data["spec"]["horizon"] = 6
    case = parse_case(data)
    assert case.grid.region.lower.tolist() == [-4, -4] and case.grid.kernel == "exact"
    assert case.grid.surrogate_cells == (5, 5) and case.grid.sublattice == 2
    assert case.grid.deviation.tolist() == [0.0353, 0.0353]
    assert case.waypoints.operator == "multiplicative" and case.waypoints.eps_w == 2.6825
    assert case.waypoints.K[0, 0] == -1.4 and case.waypoints.seed == 3
    assert case.synthesis.progress is True and case.horizon == 6


def test_waypoint_value_checks():
    for key, value, expected in [
        ("delta", 0.0, "(0, 1)"),
        ("K", [[1.0, 0.0]], "(2, 2)"),
        ("operator", "additive", "'multiplicative' or 'subtractive'"),
        ("steps", 0, ">= 1"),
    ]:
        data = minimal_case()
        data["waypoints"][key] = value
        message = error_of(data)
        assert f"[waypoints] {key}" in message and expected in message, message


def test_regions_polytope_and_errors():
    data = minimal_case()
    data["regions"]["p2"] = {"H": [[1.0, 0.0], [-1.0, 0.0]], "h": [5.0, -3.0]}
    assert parse_case(data).regions["p2"].H.shape == (2, 2)
    data["regions"]["p2"] = {"H": [[1.0, 0.0]], "lower": [0, 0]}
    assert "[regions.p2]" in error_of(data)
    data = minimal_case()
    data["regions"]["p2"] = {"lower": [3, 0, 0], "upper": [5, 1, 1]}
    assert "dimension" in error_of(data)
    data = minimal_case()
    data["regions"]["p2"] = [3, 5]
    assert "[regions] p2" in error_of(data)


def test_x0_and_simulate_checks():
    data = minimal_case()
    data["x0"] = [9.0, 0.0]
    assert "x0" in error_of(data) and "state space" in error_of(data)
    data["x0"] = [0.0]
    assert "expected 2 entries" in error_of(data)
    del data["x0"]
    assert "x0" in error_of(data) and "[simulate]" in error_of(data)


def test_formula_must_parse_and_use_only_region_atoms():
    data = minimal_case()
    data["spec"]["formula"] = "!p2 U p3"
    message = error_of(data)
    assert "[spec] formula" in message and "p3" in message
    data["spec"]["formula"] = "!p2 U (p1"
    message = error_of(data)
    assert "[spec] formula" in message and "\n" not in message
    data["spec"]["formula"] = "G p1"
    assert "[spec] formula" in error_of(data)


def test_every_case_error_is_a_stochsynth_error():
    assert issubclass(CaseFileError, StochsynthError) and issubclass(CaseFileError, ValueError)


# ---------------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------------


def test_load_case_from_a_path_and_toml_syntax_error(tmp_path):
    text = shipped_case_path("car_park").read_text(encoding="utf-8")
    good = tmp_path / "mine.toml"
    good.write_text(text, encoding="utf-8")
    assert load_case(good).path == good and load_case(str(good)).name == "car-park"
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[system\nA = 1\n', encoding="utf-8")
    with pytest.raises(CaseFileError) as info:
        load_case(bad)
    assert str(bad) in str(info.value) and "line 2" in str(info.value)


def test_schema_error_from_a_file_names_the_file(tmp_path):
    text = shipped_case_path("car_park").read_text(encoding="utf-8")
    path = tmp_path / "typo.toml"
    path.write_text(text.replace("cells = [283, 283]", "cell = [283, 283]"), encoding="utf-8")
    with pytest.raises(CaseFileError) as info:
        load_case(path)
    message = str(info.value)
    assert message.startswith(str(path)) and "[grid]" in message and "'cell'" in message


def test_missing_file_and_unknown_name():
    with pytest.raises(CaseFileError, match="no such case file"):
        load_case("does/not/exist.toml")
    with pytest.raises(CaseFileError, match="car_park"):
        load_case("no_such_case")


# ---------------------------------------------------------------------------------------------
# Shipped cases: the paper's parameters (section 7)
# ---------------------------------------------------------------------------------------------

SHIPPED = [
    "car_park",
    "car_park_paper",
    "package_delivery",
    "package_delivery_paper",
    "package_delivery_heterogeneous",
    "package_delivery_heterogeneous_paper",
    "package_delivery_grid_only",
    "package_delivery_waypoints_only",
]
#: The field's benchmark cases, checked in tests/test_benchmark_cases.py.
FIELD_BENCHMARKS = ["bas4d", "bas4d_variance", "integrator_chain_2", "integrator_chain_3", "package_delivery_syscore",
                    "patrol_robot", "van_der_pol"]


def test_shipped_cases_listed_with_descriptions():
    listed = shipped_cases()
    assert [c.name for c in listed] == sorted(SHIPPED + FIELD_BENCHMARKS)
    for c in listed:
        assert c.description and c.path.is_file()
    assert DEFAULT_CASE == "car_park"


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_case_loads_and_cites_the_paper(name):
    case = load_case(name)
    assert case.x0 is not None and case.simulate is not None
    first_line = shipped_case_path(name).read_text(encoding="utf-8").splitlines()[0]
    assert first_line.startswith("#") and "section" in first_line
    assert np.array_equal(case.system.A, 0.9 * np.eye(2))
    assert np.array_equal(case.system.B, 0.5 * np.eye(2))


def test_shipped_names_accept_dashes():
    assert load_case("car-park").name == load_case("car_park").name == "car-park"


def test_car_park_parameters():
    tight, case = load_case("car_park"), load_case("car_park_paper")
    assert tight.grid.relation == "auto" and tight.grid.K == "auto" and tight.grid.cells == (283, 283)
    assert tight.formula == case.formula and tight.regions.same_regions(case.regions)
    assert tight.system.same_model(case.system)
    assert case.grid.relation == "lmi"
    assert case.formula == "!p2 U p1"
    assert np.allclose(case.system.noise_cov, 0.5 * np.eye(2))
    assert case.system.states.upper.tolist() == [5, 5]
    assert case.system.inputs.lower.tolist() == [-1, -1]
    assert case.regions["p1"].lower.tolist() == [3, -1] and case.regions["p2"].upper.tolist() == [5, 1]
    assert case.grid.cells == (283, 283) and case.grid.inputs == (3, 3)
    assert case.grid.eps.tolist() == [0.5, 0.2] and case.grid.surrogate_cells == (55, 55)
    assert case.grid.delta is None  # computed; the notes reproduce the paper's values


def test_package_delivery_parameters():
    tight, case = load_case("package_delivery"), load_case("package_delivery_paper")
    assert tight.grid.relation == "auto" and tight.formula == case.formula
    assert tight.system.same_model(case.system) and tight.regions.same_regions(case.regions)
    assert case.formula == PHI_PD
    assert np.allclose(case.system.Bw, 0.5 * np.eye(2))
    assert case.system.inputs.upper.tolist() == [1.25, 1.25]
    assert case.grid.cells == (283, 283) and case.grid.inputs == (3, 3)
    assert case.grid.eps.tolist() == [0.5, 0.3]
    assert case.regions["p3"].lower.tolist() == [3, -2] and case.regions["p4"].upper.tolist() == [1, 0]


def test_heterogeneous_parameters():
    tight, case = load_case("package_delivery_heterogeneous"), load_case("package_delivery_heterogeneous_paper")
    assert tight.grid.relation == "auto" and case.grid.relation == "lmi"
    assert tight.system.same_model(case.system) and tight.regions.same_regions(case.regions)
    assert tight.grid.cells == case.grid.cells and tight.grid.region == case.grid.region
    assert tight.waypoints.samples == case.waypoints.samples
    assert case.system.states.lower.tolist() == [-20, -20]
    assert case.system.inputs.upper.tolist() == [5, 5]
    # the paper's cell size (14/318 x 8/180) on a box that reaches down to y = -7 (see the file)
    assert case.grid.cells == (318, 225) and case.grid.inputs == (14, 14)
    assert case.grid.region.lower.tolist() == [-9, -7] and case.grid.region.upper.tolist() == [5, 3]
    h = (case.grid.region.upper - case.grid.region.lower) / np.array(case.grid.cells)
    assert np.allclose(h, [14 / 318, 8 / 180])
    assert case.grid.eps.tolist() == [0.18]
    wp = case.waypoints
    assert (wp.samples, wp.steps, wp.delta) == (48, 3, 1e-4)
    assert np.array_equal(wp.K, -1.4 * np.eye(2))
    assert (wp.sampler, wp.tube, wp.operator) == ("goal", "covariance", "multiplicative")


def test_single_layer_table_cases():
    grid_only = load_case("package_delivery_grid_only")
    assert grid_only.waypoints is None
    assert grid_only.grid.cells == (568, 563) and grid_only.grid.inputs == (14, 14)
    assert grid_only.grid.region == grid_only.system.states
    waypoints_only = load_case("package_delivery_waypoints_only")
    assert waypoints_only.grid is None and waypoints_only.waypoints.samples == 48

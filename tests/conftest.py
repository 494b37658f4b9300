"""Shared fixtures: the paper's cases read from the shipped case files (session scope)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

import time  # noqa: E402

import numpy as np  # noqa: E402

from stochsynth.abstraction import Grid, InputGrid, build_abstraction  # noqa: E402
from stochsynth.roadmap import UniformSampler, WaypointTube
from stochsynth.roadmap._waypoints import build_roadmap  # noqa: E402
from stochsynth.similarity import quantify, waypoint_precision  # noqa: E402
from stochsynth.spec import scltl_to_dfa  # noqa: E402
from stochsynth.workflow import load_case  # noqa: E402
from support import PHI_PD  # noqa: E402

#: Hand-placed waypoints of the sec. 7.3 roadmap fixture.
CHAIN = [[-5.0, 0.0], [-8.5, 0.0], [-12.0, 0.0]]


@pytest.fixture(scope="session")
def pd_case():
    """Package delivery A (paper sec. 7.2), from ``cases/package_delivery.toml``."""
    return load_case("package_delivery")


@pytest.fixture(scope="session")
def car_park_case():
    """Car park (paper sec. 7.1), from ``cases/car_park.toml``."""
    return load_case("car_park")


@pytest.fixture(scope="session")
def hetero_case():
    """Package delivery with heterogeneous layers (paper sec. 7.3), the paper's grid relation."""
    return load_case("package_delivery_heterogeneous_paper")


@pytest.fixture(scope="module")
def hetero_roadmap_case(hetero_case):
    """Sec. 7.3: the case, its DFA, the tensor abstraction, the seeded roadmap with the chain
    (-12, 0) -> (-8.5, 0) -> (-5, 0), and the similarity at the case's eps (module scope)."""
    case = hetero_case
    system, regions = case.system, case.regions
    dfa = scltl_to_dfa(case.formula, atoms=regions.atoms)
    grid = Grid(case.grid.region, case.grid.cells)
    abstraction = build_abstraction(system, grid, InputGrid.from_box(system.inputs, case.grid.inputs), kernel="tensor")
    wp = case.waypoints
    eps_w = waypoint_precision(system, wp.K, wp.delta)
    roadmap = build_roadmap(system, regions, dfa,
                            tube=WaypointTube(K=wp.K, steps=wp.steps, delta_w=wp.delta, eps_w=eps_w),
                            rng=np.random.default_rng(0),
                            sampler=UniformSampler(samples=wp.samples, extra_waypoints=CHAIN, require_strongly_connected=False))
    sim = quantify(system, abstraction.deviation, float(case.grid.eps[0]))
    return case, dfa, abstraction, roadmap, sim


@pytest.fixture(scope="module")
def delivery_system(hetero_case):
    """Section 7.3: enlarged package delivery case (the shipped case file's system)."""
    return hetero_case.system


@pytest.fixture(scope="module")
def delivery_regions(hetero_case):
    return hetero_case.regions


@pytest.fixture(scope="module")
def delivery_roadmap(delivery_system, delivery_regions):
    dfa = scltl_to_dfa(PHI_PD, atoms=delivery_regions.atoms)
    start = time.perf_counter()
    roadmap = build_roadmap(delivery_system, delivery_regions, dfa,
                            tube=WaypointTube(K=-1.4 * np.eye(2), steps=3, delta_w=1e-4, eps_w=2.6825),
                            rng=np.random.default_rng(7), sampler=UniformSampler(samples=48, max_rounds=3))
    return roadmap, dfa, time.perf_counter() - start

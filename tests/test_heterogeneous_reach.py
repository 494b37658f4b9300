"""Heterogeneous layers with a delta = 0 grid relation (an invariant error set).

References are independent: sampled error boxes and ellipsoid points against the switching
sets (Def. 6.1), and the closed loop of the refined heterogeneous controller.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest

from stochsynth import GridLayers, SynthesisProblem, scltl_to_dfa, simulate, synthesize
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.abstraction.kernels import kernel_deviation
from stochsynth.roadmap import WaypointTube, build_roadmap
from stochsynth.similarity import reach_gain
from stochsynth.synthesis._switch_sets import SwitchSets
from stochsynth.workflow import load_case


@pytest.fixture(scope="module")
def hetero_reach():
    case = load_case("package_delivery_heterogeneous")
    system, regions = case.system, case.regions
    dfa = scltl_to_dfa(case.formula, atoms=regions.atoms)
    grid = Grid(case.grid.region, (140, 100))
    rel = reach_gain(system, kernel_deviation(grid, "tensor"), 0.5 * np.asarray(grid.h), steps=None, regions=regions)
    ab = build_abstraction(system, grid, InputGrid.from_box(rel.abstract_inputs, (7, 7)), kernel="tensor")
    wp = case.waypoints  # the shipped layer: goal-directed roadmap, covariance tubes
    tube = WaypointTube(K=wp.K, steps=wp.steps, delta_w=wp.delta, tube=wp.tube, input_reserve=wp.input_reserve)
    roadmap = build_roadmap(system, regions, dfa, tube=tube,
                            rng=np.random.default_rng(wp.seed), sampler=wp.roadmap_sampler(entry_box=grid.box))
    layers = GridLayers(ab, rel)
    problem = SynthesisProblem(system, dfa, regions, grid=layers, roadmap=roadmap)
    return case, layers, roadmap, problem


def test_switching_sets_hold_for_sampled_errors_and_points(hetero_reach):
    _, layers, roadmap, _ = hetero_reach
    sets = SwitchSets.build(layers, roadmap)
    grid, rng = layers.grid, np.random.default_rng(1)
    L = np.linalg.cholesky(np.asarray(roadmap.Dw, dtype=float))
    box = np.asarray(layers.reach.state_bound(None))
    # grid -> waypoint: every state related to the cell (its error in the box) lies in E(x_w)
    cells, wps = sets.to_waypoint[0]
    assert cells.size > 0
    signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)
    pick = rng.choice(cells.size, min(cells.size, 400), replace=False)
    centres = grid.centers()[cells[pick]]
    for e in np.vstack([signs * box, rng.uniform(-1, 1, (20, 2)) * box]):
        d = (centres + e - roadmap.points[wps[pick]]) @ L
        assert np.all(np.einsum("ki,ki->k", d, d) <= roadmap.eps_w**2)
    # waypoint -> grid: every point of E(x_w) lies in the grid and its own cell is among A(x_w)
    allowed = np.flatnonzero(sets.to_grid[0])
    assert allowed.size > 0
    rel_w, rel_c = sets.related[0]
    for w in allowed[:25]:
        u = rng.normal(size=(300, 2))
        u *= (rng.uniform(0, 1, (300, 1)) ** 0.5) / np.linalg.norm(u, axis=1, keepdims=True)
        x = roadmap.points[w] + roadmap.eps_w * np.linalg.solve(L.T, u.T).T  # points of {||x - x_w||_Dw <= eps_w}
        own = grid.project(x)
        assert np.all(own < grid.n_cells)
        assert np.all(np.isin(own, rel_c[rel_w == w]))


def test_heterogeneous_reach_bound_is_confirmed_by_the_closed_loop(hetero_reach):
    case, _, _, problem = hetero_reach
    res = synthesize(problem)
    assert res.certified and res.problem.kind == "heterogeneous"
    for k, x0 in enumerate(([-15.0, -15.0], [-12.0, -5.0], [0.0, -12.0])):
        bound = res.probability(x0)
        assert bound > 0.8
        out = simulate(case.system, res.controller(), np.array(x0), runs=1500, horizon=600,
                       rng=np.random.default_rng(10 + k))
        assert bound <= binomtest(out.successes, out.runs).proportion_ci(0.999, method="exact").high
        d = out.diagnostics
        assert d["switch_relation_failures"] == 0 and d["relation_losses"].sum() == 0

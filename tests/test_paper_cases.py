"""The paper's claims on its homogeneous two-layer cases (sec. 7.1 and 7.2), issue 5.

With optimal switching, staying in a layer is always allowed, so the two-layer value is at
least each single-layer value at every cell and DFA state (a theorem, asserted).  Optimal
switching is at least surrogate switching (also a theorem).  The paper observed that with
surrogate switching the two-layer value was at least the single-layer ones everywhere; we
report that share.
"""

import numpy as np
import pytest

from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.similarity import quantify
from stochsynth.spec import scltl_to_dfa
from stochsynth.workflow import load_case
from support import solve_similar

CASES = ("car_park_paper", "package_delivery_paper")  # sec. 7.1 and 7.2, the paper's settings as shipped


def solve_paper_case(name):
    case = load_case(name)
    system, regions = case.system, case.regions
    dfa = scltl_to_dfa(case.formula, atoms=regions.atoms)
    inputs = InputGrid.from_box(system.inputs, case.grid.inputs)
    abstraction = build_abstraction(system, Grid(system.states, case.grid.cells), inputs, kernel="tensor")
    surrogate = build_abstraction(system, Grid(system.states, (55, 55)), inputs, kernel="tensor")
    eps = case.grid.eps
    sim = quantify(system, abstraction.deviation, eps)
    two = solve_similar(abstraction, dfa, regions, sim)
    surr = solve_similar(abstraction, dfa, regions, sim, switching="surrogate", surrogate=surrogate)
    singles = [solve_similar(abstraction, dfa, regions, quantify(system, abstraction.deviation, float(e)))
               for e in eps]
    for i, single in enumerate(singles):  # the single layer's delta is the diagonal of the matrix
        assert single.problem.grid.delta[0, 0] == pytest.approx(sim.delta_matrix[i, i], abs=1e-6)
    return dfa, sim.delta_matrix, two, surr, singles


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_two_layers_dominate_single_layers(name):
    dfa, delta, two, surr, singles = solve_paper_case(name)
    assert two.stats.converged and surr.stats.converged and two.certified and surr.certified
    live = dfa.live_indices
    best_two = two.fixed_point_values.grid.max(axis=0)
    for i, single in enumerate(singles):
        assert single.stats.converged
        # Theorem: V(., ., i) of the two-layer programme >= the single-layer value of layer i.
        assert np.all(two.fixed_point_values.grid[i] >= single.fixed_point_values.grid[0] - 1e-9)
        assert np.all(best_two >= single.fixed_point_values.grid[0] - 1e-9)
    # Theorem: optimal switching is at least the surrogate strategy everywhere.
    assert np.all(two.fixed_point_values.grid >= surr.fixed_point_values.grid - 1e-9)
    # Multi-layer helps somewhere (the paper's point): strictly above both single layers.
    best_single = np.maximum(singles[0].values.grid[0], singles[1].values.grid[0])
    assert (two.values.grid.max(axis=0)[live] > best_single[live] + 1e-3).any()
    # The paper's observation, on the certified values of the live DFA states (accepting and
    # trap rows are equal by construction and left out): two layers, with optimal and with
    # surrogate switching, are at least the best single layer on every (q, cell) up to the
    # tolerance of the iterations.
    tol = 2 * two.stats.termination.tolerance + max(two.stats.policy_gap, singles[0].stats.policy_gap,
                                                    singles[1].stats.policy_gap)
    for res in (two, surr):
        share = float(np.mean(res.values.grid.max(axis=0)[live] >= best_single[live] - tol))
        print(f"{name}: {res.switching} two-layer >= best single layer on {100 * share:.3f}% of live (q, cell)")
        assert share == 1.0

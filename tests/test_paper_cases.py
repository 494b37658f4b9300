"""The paper's claims on its homogeneous two-layer cases (sec. 7.1 and 7.2), issue 5.

With optimal switching, staying in a layer is always allowed, so the two-layer value is at
least each single-layer value at every cell and DFA state (a theorem, asserted).  Optimal
switching is at least surrogate switching (also a theorem).  The paper observed that with
surrogate switching the two-layer value was at least the single-layer ones everywhere; we
report that share.
"""

import numpy as np
import pytest

from stochsynth import Box, LinearStochasticSystem, RegionSet
from stochsynth.layers import Grid, InputGrid, build_abstraction
from stochsynth.similarity import quantify
from stochsynth.spec import scltl_to_dfa
from stochsynth.synthesis import synthesize

PHI_PD = "!p4 U (p1 & (!(p4 | p2) U p3))"

CASES = {
    # sec. 7.1: car park, phi = !p2 U p1
    "car_park": dict(
        Bw=np.sqrt(0.5), U=1.0, eps=[0.5, 0.2], formula="!p2 U p1",
        regions={"p1": {"lower": [3, -1], "upper": [5, 0]}, "p2": {"lower": [3, 0], "upper": [5, 1]}},
    ),
    # sec. 7.2: package delivery, running example A
    "package_delivery": dict(
        Bw=0.5, U=1.25, eps=[0.5, 0.3], formula=PHI_PD,
        regions={
            "p1": {"lower": [-4, -4], "upper": [-3, -3]},
            "p2": {"lower": [0, 0], "upper": [1, 2.5]},
            "p3": {"lower": [3, -2], "upper": [5, -0.5]},
            "p4": {"lower": [0, -4], "upper": [1, 0]},
        },
    ),
}


def run_case(name, cells=283):
    c = CASES[name]
    system = LinearStochasticSystem(
        0.9 * np.eye(2), 0.5 * np.eye(2), c["Bw"] * np.eye(2),
        states=Box([-5, -5], [5, 5]), inputs=Box([-c["U"]] * 2, [c["U"]] * 2),
    )
    regions = RegionSet(c["regions"])
    dfa = scltl_to_dfa(c["formula"], atoms=regions.atoms)
    inputs = InputGrid.from_box(system.inputs, (3, 3))
    abstraction = build_abstraction(system, Grid(system.states, (cells, cells)), inputs, kernel="tensor")
    surrogate = build_abstraction(system, Grid(system.states, (55, 55)), inputs, kernel="tensor")
    sim = quantify(system, abstraction.deviation, c["eps"])
    delta = np.asarray(sim.delta)
    two = synthesize(abstraction, dfa, regions, eps=c["eps"], delta=delta, progress=False)
    surr = synthesize(abstraction, dfa, regions, eps=c["eps"], delta=delta, switching="surrogate",
                      surrogate=surrogate, progress=False)
    singles = [
        synthesize(abstraction, dfa, regions, eps=c["eps"][i], delta=delta[i, i], progress=False)
        for i in range(2)
    ]
    return dfa, delta, two, surr, singles


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_two_layers_dominate_single_layers(name):
    dfa, delta, two, surr, singles = run_case(name)
    assert two.converged and surr.converged
    best_two = two.values.max(axis=0)
    for i, single in enumerate(singles):
        assert single.converged
        # Theorem: V(., ., i) of the two-layer programme >= the single-layer value of layer i.
        assert np.all(two.values[i] >= single.values[0] - 1e-9)
        assert np.all(best_two >= single.values[0] - 1e-9)
    # Theorem: optimal switching is at least the surrogate strategy everywhere.
    assert np.all(two.values >= surr.values - 1e-9)
    # Multi-layer helps somewhere (the paper's point): strictly above both single layers.
    best_single = np.maximum(singles[0].values[0], singles[1].values[0])
    assert (best_two > best_single + 1e-3).any()
    # Surrogate switching vs single layers: the paper saw >= everywhere; report the share.
    surr_best = surr.values.max(axis=0)
    share = float(np.mean(surr_best >= best_single - 1e-9))
    print(f"{name}: surrogate two-layer >= best single layer on {100 * share:.2f}% of (q, cell)")
    assert share > 0.5

"""Finite horizons compute the values of step t only for the DFA states that can occur at step t.

References: the states after every word of length t + 1 (enumerated with ``DFA.run``), and a
dynamic programme on the whole product (every DFA state at every step) written out in the test
with scipy.stats.norm.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.stats import norm

from stochsynth import (
    GridLayers,
    InvalidValueError,
    LinearStochasticSystem,
    RefinedController,
    RegionSet,
    SynthesisProblem,
    scltl_to_dfa,
    synthesize,
)
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.errors import SpecificationError
from stochsynth.report import plot_values

A1, SIGMA, LOW, CELLS, STEPS = 0.9, 0.25, -2.0, 40, 4
SYS = LinearStochasticSystem(A=[[A1]], B=[[1.0]], Bw=[[SIGMA]], C=[[1.0]], states=([LOW], [-LOW]),
                             inputs=([-0.3], [0.3]))
REGIONS = RegionSet({"a": {"lower": [-1.5], "upper": [1.5]}, "b": {"lower": [0.8], "upper": [1.4]}})
FORMULAS = ["a U<=3 b", "G<=2 a & F[3,4] b", "F b | G<=3 a", "F<=2 b"]


@pytest.mark.parametrize("formula", FORMULAS)
def test_states_at_steps_are_those_reached_by_some_word(formula):
    dfa = scltl_to_dfa(formula, atoms=REGIONS.atoms)
    rows = dfa.states_at_steps(STEPS)
    assert rows.shape == (STEPS, dfa.n_states)
    for t in range(STEPS):
        reached = {dfa.run(word)[-1] for word in itertools.product(range(dfa.n_letters), repeat=t + 1)}
        assert {dfa.states[q] for q in np.flatnonzero(rows[t])} == reached


def test_states_at_steps_refuses_a_bad_count():
    dfa = scltl_to_dfa("F<=2 b", atoms=REGIONS.atoms)
    for bad in (-1, 2.5, True):
        with pytest.raises(SpecificationError, match="steps must be a non-negative integer"):
            dfa.states_at_steps(bad)


def _problem(formula, steps=STEPS):
    ab = build_abstraction(SYS, Grid(SYS.states, (CELLS,)), InputGrid.from_box(SYS.inputs, [5]), kernel="exact")
    dfa = scltl_to_dfa(formula, atoms=REGIONS.atoms)
    layers = GridLayers(ab, eps=[0.0], delta=[[0.0]], D=[[1.0]])  # labels of the centres
    return dfa, SynthesisProblem(SYS, dfa, REGIONS, grid=layers, horizon=steps)


def _kernel():
    """Cell centres, Gaussian cell masses ``P[i, u, j]`` of the exact kernel and the centres' letters."""
    h = -2 * LOW / CELLS
    centres = LOW + h * (np.arange(CELLS) + 0.5)
    inputs = np.linspace(-0.24, 0.24, 5)
    edges = LOW + h * np.arange(CELLS + 1)
    P = np.diff(norm.cdf((edges[None, None, :] - (A1 * centres[:, None] + inputs)[..., None]) / SIGMA), axis=-1)
    return centres, P, REGIONS.label(centres[:, None])


def _one_step(dfa, V):
    """``max_u E[V(tau(q, L(c_j)), j)]`` per input: shape (q, cell, u)."""
    _, P, letters = _kernel()
    nxt = V[np.asarray(dfa.table)[:, letters], np.arange(CELLS)]  # value of (tau(q, L(c_j)), j), shape (q, j)
    return np.einsum("iuj,qj->qiu", P, nxt)


def _product_values(dfa, steps=STEPS):
    """``V_N(q, i)`` for every DFA state: max over inputs of the Gaussian cell masses, all states."""
    centres = _kernel()[0]
    accepting = np.asarray(dfa.accepting_mask)
    V = np.repeat(accepting[:, None].astype(float), CELLS, axis=1)  # (q, cell)
    for _ in range(steps):
        V = np.where(accepting[:, None], 1.0, np.max(_one_step(dfa, V), axis=2))
    return centres, V


@pytest.mark.parametrize("formula", FORMULAS)
def test_values_of_the_states_that_can_occur_equal_the_whole_product(formula):
    dfa, problem = _problem(formula)
    res = synthesize(problem)
    centres, V = _product_values(dfa)
    start = problem.start_states
    live = dfa.live_indices
    for q in live[start[live]]:
        np.testing.assert_allclose(res.values.grid[0, q], V[q], atol=1e-12)
    np.testing.assert_allclose([res.probability([c]) for c in centres],
                               V[dfa.table[dfa.initial_index, REGIONS.label(centres[:, None])], np.arange(CELLS)],
                               atol=1e-12)
    for q in live[~start[live]]:
        assert not res.values.grid[0, q].any()  # not computed: 0, a lower bound


def test_a_start_in_a_state_that_cannot_occur_is_refused():
    dfa, problem = _problem("G<=2 a & F[3,4] b")
    live = dfa.live_indices
    skipped = live[~problem.start_states[live]]
    assert skipped.size  # the DFA counts time: most live states cannot follow the first label
    _, V = _product_values(dfa)
    assert V[skipped].max() > 0.1  # their values exist, but the problem did not compute them
    res = synthesize(problem)
    name = dfa.states[int(skipped[0])]
    with pytest.raises(InvalidValueError, match=f"DFA state '{name}' cannot be the state after the first label"):
        res.probability([0.0], dfa_state=name)
    with pytest.raises(InvalidValueError, match="cannot be the state after the first label"):
        RefinedController(res, dfa_state=name).start(np.zeros((1, 1)))
    with pytest.raises(InvalidValueError, match="its values were not computed"):
        plot_values(res, dfa_state=name)
    with pytest.raises(InvalidValueError, match="its values were not computed"):
        res.value_stats(q=name)
    fig = plot_values(res)  # one panel per state a start may be in
    shown = live[problem.start_states[live]]
    assert len([ax for ax in fig.axes if ax.get_title()]) >= shown.size


def test_decisions_after_the_horizon_cover_the_states_that_can_occur_after_it():
    """``F<=4 b`` with a horizon of 2 steps: the DFA still counts after the horizon, and the
    decisions applied there (no guarantee) are the one-step-to-go ones for those states too."""
    dfa, problem = _problem("F<=4 b", steps=2)
    live = dfa.live_indices
    later = dfa.states_after(problem.dfa.states_at_steps(2)[-1])
    assert (later[live] & ~problem.dfa.states_at_steps(2)[-1][live]).any()  # states only after the horizon
    res = synthesize(problem)
    after = np.asarray(res.policy.at(2).grid_input)[0]
    accepting = np.asarray(dfa.accepting_mask)
    one = _one_step(dfa, np.repeat(accepting[:, None].astype(float), CELLS, axis=1))  # (q, cell, u)
    for q in live[later[live]]:
        chosen = one[q, np.arange(CELLS), after[q]]
        np.testing.assert_allclose(chosen, one[q].max(axis=1), atol=1e-12)  # a maximiser of the last step
        assert one[q].max() > 0.1


def test_unbounded_problems_compute_every_state():
    dfa, problem = _problem("F<=2 b")
    assert problem.states_by_step is not None
    unbounded = SynthesisProblem(SYS, dfa, REGIONS, grid=problem.grid)
    assert unbounded.states_by_step is None and unbounded.start_states.all()


def test_labels_axis_by_axis_only_where_the_output_map_selects_state_axes():
    from stochsynth.synthesis._grid_backup import _output_lattice

    grid = Grid(([0.0, 0.0, 0.0], [1.0, 2.0, 3.0]), (2, 3, 4))
    lattice = _output_lattice(grid, np.array([[1.0, 0, 0], [0, 0, 1.0]]))
    assert lattice is not None and [v.size for v in lattice] == [2, 4]
    np.testing.assert_allclose(lattice[1], grid.axes[2])
    for C in ([[0, 0, 1.0], [1.0, 0, 0]], [[2.0, 0, 0]], [[1.0, 1.0, 0]]):  # reordered, scaled, mixed
        assert _output_lattice(grid, np.array(C)) is None

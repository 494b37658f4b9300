"""Robust value iteration (issue 5) against independent dense computations."""


import numpy as np
import pytest

from stochsynth import Box, BoxRegion, InvalidValueError, LinearStochasticSystem, RegionSet, ShapeError
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.errors import SpecificationError
from stochsynth.spec import scltl_to_dfa
from stochsynth.synthesis import Decisions, GridLayers, Tolerance, synthesize
from support import PHI_PD, solve_grid, storm_pmax


# ---------------------------------------------------------------------------------------------
# Independent dense reference: transition matrices from transition_row, product built by hand.
# ---------------------------------------------------------------------------------------------
def dense_transitions(abstraction):
    """P[u, cell, cell'] from the row access (sink mass dropped)."""
    N, M = abstraction.grid.n_cells, abstraction.inputs.n_inputs
    P = np.zeros((M, N, N))
    for u in range(M):
        for c in range(N):
            idx, p = abstraction.transition_row(c, u)
            P[u, c, idx] = p
    return P


def letters_within(regions, y, eps):
    """All letters of points within distance eps of the 1-D point y (by brute force sampling)."""
    if eps == 0:
        return {int(regions.label(np.array([[y]]))[0])}
    pts = np.linspace(y - eps, y + eps, 4001)[:, None]
    out = set(int(v) for v in regions.label(pts))
    return out


def dense_robust_values(abstraction, dfa, regions, eps, delta, *, sweeps, horizon=False):
    """Robust operator of eq:Bell-orig with explicit loops (single layer, 1-D)."""
    P = dense_transitions(abstraction)
    centres = abstraction.grid.centers()[:, 0]
    nq = len(dfa.states)
    acc = np.asarray(dfa.accepting_mask)
    trap = np.asarray(dfa.trap_mask)
    succ = [[{int(dfa.table[q, L]) for L in letters_within(regions, y, eps)} for y in centres] for q in range(nq)]
    V = np.zeros((nq, len(centres)))
    V[acc] = 1.0
    for _ in range(sweeps):
        Vbar = V.copy()
        W = np.array([[min(Vbar[qp, c] for qp in succ[q][c]) for c in range(len(centres))] for q in range(nq)])
        new = V.copy()
        for q in range(nq):
            if acc[q] or trap[q]:
                continue
            E = P @ W[q]  # (M, N)
            new[q] = np.clip(E.max(axis=0) - delta, 0, 1)
        V = new
    return V


@pytest.fixture(scope="module")
def line_case():
    sys1 = LinearStochasticSystem(
        [[0.8]], [[1.0]], [[0.4]], states=Box([-3.0], [3.0]), inputs=Box([-0.6], [0.6])
    )
    regions = RegionSet([BoxRegion("a", [1.5], [3.0]), BoxRegion("b", [-0.5], [0.5])])
    grid = Grid(sys1.states, (24,))
    inputs = InputGrid.from_box(sys1.inputs, (3,))
    return sys1, regions, grid, inputs


@pytest.mark.parametrize("kernel", ["exact", "tensor"])
def test_1d_fixed_point_matches_dense_solver(line_case, kernel):
    system, regions, grid, inputs = line_case
    abstraction = build_abstraction(system, grid, inputs, kernel=kernel)
    dfa = scltl_to_dfa("!b U a", atoms=regions.atoms)
    result = solve_grid(abstraction, dfa, regions, eps=0.0, delta=0.0, termination=Tolerance(1e-12, 5000))
    ref = dense_robust_values(abstraction, dfa, regions, 0.0, 0.0, sweeps=5000)
    assert result.stats.converged
    np.testing.assert_allclose(result.fixed_point_values.grid[0], ref, atol=1e-9)
    # The stored policy's own evaluation (the certified values) attains the fixed point here.
    np.testing.assert_allclose(result.values.grid[0], ref, atol=1e-8)
    assert result.values.grid[0].max() > 0.5  # a nontrivial case


def test_1d_robust_operator_with_eps_and_delta(line_case):
    system, regions, grid, inputs = line_case
    abstraction = build_abstraction(system, grid, inputs, kernel="exact")
    dfa = scltl_to_dfa("!b U a", atoms=regions.atoms)
    eps, delta = 0.2, 0.01
    result = solve_grid(abstraction, dfa, regions, eps=eps, delta=delta, horizon=40)
    ref = dense_robust_values(abstraction, dfa, regions, eps, delta, sweeps=40)
    np.testing.assert_allclose(result.values.grid[0], ref, atol=1e-12)
    plain = solve_grid(abstraction, dfa, regions, eps=0.0, delta=0.0, horizon=40)
    assert np.all(result.values.grid <= plain.values.grid + 1e-12)  # robustness only lowers the bound
    assert (result.values.grid < plain.values.grid - 1e-3).any()


def test_finite_horizon_equals_backward_recursion(line_case):
    system, regions, grid, inputs = line_case
    abstraction = build_abstraction(system, grid, inputs, kernel="tensor")
    dfa = scltl_to_dfa("F a", atoms=regions.atoms)
    P = dense_transitions(abstraction)
    labels = regions.label(grid.centers())
    nq = len(dfa.states)
    acc = np.asarray(dfa.accepting_mask)
    # Backward recursion over the explicit product: V_k(c, q) = max_u sum_c' P(c'|c,u) Vbar(c', q').
    V = np.zeros((nq, grid.n_cells))
    for _ in range(6):
        new = np.zeros_like(V)
        for q in range(nq):
            if acc[q]:
                new[q] = 1.0
                continue
            nxt = dfa.table[q, labels]
            target = np.where(acc[nxt], 1.0, V[nxt, np.arange(grid.n_cells)])
            new[q] = (P @ target).max(axis=0)
        V = new
    result = solve_grid(abstraction, dfa, regions, eps=0.0, delta=0.0, horizon=6)
    assert result.stats.sweeps == 6 and result.stats.converged
    np.testing.assert_allclose(result.values.grid[0], V, atol=1e-12)
    assert result.policy.by_step.grid_input.shape == (6, 1, nq, grid.n_cells)
    assert result.policy.horizon == 6
    shorter = solve_grid(abstraction, dfa, regions, eps=0.0, delta=0.0, horizon=3)
    assert np.all(shorter.values.grid <= result.values.grid + 1e-15)


def test_validation_errors(line_case):
    system, regions, grid, inputs = line_case
    abstraction = build_abstraction(system, grid, inputs, kernel="tensor")
    dfa = scltl_to_dfa("F a", atoms=regions.atoms)
    with pytest.raises(ShapeError, match=r"delta must have shape \(2, 2\) for 2 layer\(s\), got shape \(2,\)"):
        solve_grid(abstraction, dfa, regions, eps=[0.2, 0.1], delta=[0.1, 0.1])
    with pytest.raises(InvalidValueError, match=r"delta entries must lie in \[0, 1\]"):
        solve_grid(abstraction, dfa, regions, eps=0.1, delta=1.5)
    with pytest.raises(InvalidValueError, match="switching must be one of"):
        solve_grid(abstraction, dfa, regions, eps=0.1, delta=0.1, switching="best")
    with pytest.raises(InvalidValueError, match="needs grid layers and a surrogate abstraction"):
        solve_grid(abstraction, dfa, regions, eps=[0.2, 0.1], delta=np.zeros((2, 2)), switching="surrogate")
    other = scltl_to_dfa("F a", atoms=("a",))
    with pytest.raises(SpecificationError, match="differ from the regions"):
        solve_grid(abstraction, other, regions, eps=0.1, delta=0.1)
    with pytest.raises(InvalidValueError, match="horizon must be a number of steps"):
        solve_grid(abstraction, dfa, regions, eps=0.1, delta=0.1, horizon=2.5)
    with pytest.raises(InvalidValueError, match="needs a SynthesisProblem"):
        synthesize(abstraction)


def test_grid_layers_check_the_interface_gain(line_case):
    system, regions, grid, inputs = line_case
    abstraction = build_abstraction(system, grid, inputs, kernel="tensor")
    with pytest.raises(ShapeError, match=r"K must have shape \(1, 1\), got shape \(1, 2\)"):
        GridLayers(abstraction, eps=0.1, delta=0.1, D=np.eye(1), K=np.zeros((1, 2)))
    with pytest.raises(InvalidValueError, match="K must be finite"):
        GridLayers(abstraction, eps=0.1, delta=0.1, D=np.eye(1), K=[[np.nan]])
    layers = GridLayers(abstraction, eps=0.1, delta=0.1, D=np.eye(1), K=[[0.5]])
    assert layers.K is not None and layers.K.shape == (1, 1) and not layers.K.flags.writeable


def test_decisions_are_read_only_and_do_not_share_the_callers_arrays(line_case):
    system, regions, grid, inputs = line_case
    abstraction = build_abstraction(system, grid, inputs, kernel="tensor")
    dfa = scltl_to_dfa("F a", atoms=regions.atoms)
    mine = np.zeros((1, len(dfa.states), grid.n_cells), dtype=np.int64)
    decisions = Decisions(grid_input=mine, grid_layer=mine)
    mine[0, 0, 0] = 2
    assert decisions.grid_input[0, 0, 0] == 0 and not decisions.grid_input.flags.writeable
    timed = solve_grid(abstraction, dfa, regions, eps=0.0, delta=0.0, horizon=4).policy
    stationary = solve_grid(abstraction, dfa, regions, eps=0.0, delta=0.0).policy
    for d in (timed.by_step, timed.after, stationary.decisions):
        assert not d.grid_input.flags.writeable and not d.grid_layer.flags.writeable


def test_partial_value_iteration_mask(line_case):
    system, regions, grid, inputs = line_case
    abstraction = build_abstraction(system, grid, inputs, kernel="tensor")
    dfa = scltl_to_dfa("F a", atoms=regions.atoms)
    mask = grid.centers()[:, 0] > 0
    full = solve_grid(abstraction, dfa, regions, eps=[0.0, 0.0], delta=np.zeros((2, 2)), horizon=10)
    part = solve_grid(abstraction, dfa, regions, eps=[0.0, 0.0], delta=np.zeros((2, 2)), horizon=10,
                      masks=np.stack([np.ones_like(mask), mask]))
    live = ~np.asarray(dfa.accepting_mask)
    assert np.all(part.values.grid[1][:, ~mask][live] == 0.0)
    # Layer 0 may switch into layer 1 only where it is computed; never better than the full one.
    assert np.all(part.values.grid <= full.values.grid + 1e-15)
    np.testing.assert_allclose(part.values.grid[0], full.values.grid[0], atol=1e-12)  # both layers are identical here


@pytest.mark.slow
def test_values_equal_storm_on_the_exported_product(tmp_path):
    """eps = 0, delta = 0: V equals Storm's Pmax=? [F "accept"] on every product state (issue 5)."""
    pytest.importorskip("stormpy")


    system = LinearStochasticSystem(
        0.9 * np.eye(2), 0.5 * np.eye(2), 0.5 * np.eye(2),
        states=Box([-5, -5], [5, 5]), inputs=Box([-1.25, -1.25], [1.25, 1.25]),
    )
    regions = RegionSet({
        "p1": {"lower": [-4, -4], "upper": [-3, -3]},
        "p2": {"lower": [0, 0], "upper": [1, 2.5]},
        "p3": {"lower": [3, -2], "upper": [5, -0.5]},
        "p4": {"lower": [0, -4], "upper": [1, 0]},
    })
    dfa = scltl_to_dfa(PHI_PD, atoms=regions.atoms)
    assert len(dfa.states) >= 3
    grid = Grid(system.states, (14, 14))
    abstraction = build_abstraction(system, grid, InputGrid.from_box(system.inputs, (3, 3)), kernel="tensor")
    storm, out = storm_pmax(abstraction, dfa, regions, tmp_path / "pd")

    result = solve_grid(abstraction, dfa, regions, eps=0.0, delta=0.0, termination=Tolerance(1e-12, 20000))
    ours = result.fixed_point_values.grid[0].T.ravel()  # product state s = cell * n_states + q
    np.testing.assert_allclose(storm[: out.sink], ours, atol=1e-6)
    assert storm[out.sink] == 0.0
    q1 = [q for q in range(len(dfa.states)) if not dfa.accepting_mask[q] and not dfa.trap_mask[q]]
    assert all(result.values.grid[0, q].max() > 0.3 for q in q1)  # both live DFA states are non-trivial
    np.testing.assert_allclose(result.values.grid[0].T.ravel(), storm[: out.sink], atol=1e-6)  # the stored policy too

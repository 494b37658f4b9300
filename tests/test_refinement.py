"""Refined controller on the real model: closed-loop Monte-Carlo against the certified bound.

Every end-to-end test compares like with like: either the infinite-horizon bound against runs
simulated until every run is decided (accepting or trap DFA state), or a finite-horizon bound
(``synthesize(..., horizon=T)``) against the rate within ``T`` steps.  The check is
``bound <= upper end of the 99% Clopper-Pearson interval``.  Grids are reduced (100 x 100, 3 x 3
inputs) to keep the file fast; the deltas are computed by ``quantify`` for each grid.
"""

from functools import cache

import numpy as np
import pytest

from stochsynth.abstraction import Grid, InputGrid, TensorSettings, build_abstraction
from stochsynth.controller import RefinedController, coupling_probability
from stochsynth.errors import InvalidValueError, NoiseRecoveryError, ShapeError
from stochsynth.model import LinearStochasticSystem, RegionSet
from stochsynth.roadmap import UniformSampler, WaypointTube
from stochsynth.similarity import quantify
from stochsynth.simulation import simulate
from stochsynth.spec import scltl_to_dfa
from stochsynth.synthesis import SynthesisProblem, Tolerance, synthesize
from support import LEVEL, car_park_regions, car_park_system, solve_grid, solve_similar
from support import assert_bound_below_interval as _below

RUNS = 4000


# ---------------------------------------------------------------------------------------------
# Cases
# ---------------------------------------------------------------------------------------------


def correlated_system():
    return LinearStochasticSystem(
        [[0.85, 0.1], [-0.05, 0.9]], 0.5 * np.eye(2), noise_cov=[[0.3, 0.1], [0.1, 0.25]],
        states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]),
    )


def package_delivery():
    from stochsynth.workflow import load_case

    case = load_case("package_delivery")
    return case.system, case.regions, case.formula


@cache
def pipeline(case: str, *, cells=100, kernel="exact", sublattice=1, horizon=None, K=None):
    """(system, regions, abstraction, similarity, result) of a case, cached across tests."""
    if case == "pd":
        system, regions, formula = package_delivery()
        eps = [0.5, 0.3]
    else:
        system = car_park_system() if case == "car" else correlated_system()
        regions, formula = car_park_regions(), "!p2 U p1"
        eps = [0.5, 0.2] if case == "car" else [0.5, 0.25]
    dfa = scltl_to_dfa(formula, atoms=regions.atoms)
    Kmat = None if K is None else K * np.eye(2)
    if Kmat is None:
        input_box = system.inputs
        sim = None
    else:
        # the abstract inputs must leave room for the feedback: quantify first (deviation of
        # the grid does not depend on the inputs)
        probe = build_abstraction(system, Grid(system.states, cells), InputGrid.from_box(system.inputs, 3),
                                  kernel=kernel, tensor=TensorSettings(sublattice=sublattice))
        sim = quantify(system, probe.deviation, eps, K=Kmat)
        input_box = sim.abstract_inputs
    abstraction = build_abstraction(system, Grid(system.states, cells), InputGrid.from_box(input_box, 3),
                                    kernel=kernel, tensor=TensorSettings(sublattice=sublattice))
    if sim is None:
        sim = quantify(system, abstraction.deviation, eps)
    result = solve_similar(abstraction, dfa, regions, sim, horizon=horizon)
    return system, regions, abstraction, sim, result


def best_start(result, regions) -> np.ndarray:
    """Cell centre with the largest bound among cells carrying no atom (so qbar0 = q0)."""
    centres = result.grid.centers()
    v = result.values.grid.max(axis=0)[result.dfa.initial_index]
    v = np.where(regions.label(centres) == 0, v, -1.0)
    return centres[int(np.argmax(v))]


@cache
def closed_loop(case, x0=None, *, runs=RUNS, sim_horizon=600, seed=0, dfa_state=None, **options):
    system, regions, abstraction, sim, result = pipeline(case, **options)
    x0 = best_start(result, regions) if x0 is None else np.asarray(x0, float)
    controller = RefinedController(result, dfa_state=dfa_state)
    out = simulate(system, controller, x0, runs=runs, horizon=sim_horizon, rng=np.random.default_rng(seed))
    return out, result, sim, x0


def assert_bound_below_interval(out, bound, *, steps=None):
    _below(out, bound, steps=steps)
    wlo, whi = out.interval(level=LEVEL, method="wilson", steps=steps)
    assert bound <= whi


def assert_losses_rare(out, sim):
    """Per switch (i, j): loss frequency <= delta_ij + sampling error; none on the coupling event."""
    d = out.diagnostics
    delta = np.asarray(sim.delta_matrix)
    n = d["transitions"]
    for i, j in zip(*np.nonzero(n)):
        p, k = delta[i, j], d["relation_losses"][i, j]
        allowance = p * n[i, j] + 4 * np.sqrt(n[i, j] * p * (1 - p)) + 3
        assert k <= allowance, f"switch {i}->{j}: {k} losses in {n[i, j]} steps, delta {p:.4f}"
        # the coupling event itself happens with probability >= 1 - delta_ij
        assert d["coupled"][i, j] >= (1 - p) * n[i, j] - 4 * np.sqrt(n[i, j] * p * (1 - p)) - 3
    assert d["losses_while_coupled"] == 0
    assert d["max_shift_ratio"] <= 1 + 1e-9


# ---------------------------------------------------------------------------------------------
# The abstract update is the abstraction's own kernel
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "case, kernel, sublattice, cells",
    [("car", "exact", 1, 23), ("car", "tensor", 1, 23), ("car", "tensor", 2, 23), ("corr", "tensor", 1, 23),
     ("corr", "exact", 1, 12)],
)
def test_abstract_successor_matches_transition_rows(case, kernel, sublattice, cells):
    system = car_park_system() if case == "car" else correlated_system()
    abstraction = build_abstraction(system, Grid(system.states, cells), InputGrid.from_box(system.inputs, 3),
                                    kernel=kernel, tensor=TensorSettings(sublattice=sublattice))
    sim = quantify(system, abstraction.deviation, 1.0)
    dfa = scltl_to_dfa("!p2 U p1", atoms=car_park_regions().atoms)
    result = solve_similar(abstraction, dfa, car_park_regions(), sim, termination=Tolerance(max_sweeps=2))
    mode = RefinedController(result).grid_mode
    rng = np.random.default_rng(7)
    samples = 100_000
    for cell, u in [(0, 0), (int(abstraction.n_cells // 2 + 5), 4), (abstraction.n_cells - 8, 8)]:
        what = rng.standard_normal((samples, system.nw))
        nxt = mode.abstract_successor(np.full(samples, cell), np.full(samples, u), what)
        freq = np.bincount(nxt, minlength=abstraction.n_cells + 1) / samples
        idx, p = abstraction.transition_row(cell, u)
        prob = np.zeros(abstraction.n_cells)
        prob[idx] = p
        err = 5 * np.sqrt(prob * (1 - prob) / samples) + 1e-4
        assert np.all(np.abs(freq[:-1] - prob) <= err + (prob == 0) * 2e-4)
        # mass the kernel drops (truncation, sink) is where the sampled chain leaves the grid
        assert abs(freq[-1] - (1 - prob.sum())) <= 5 * np.sqrt(max(freq[-1], 1e-6) / samples) + 1e-3


# ---------------------------------------------------------------------------------------------
# Bound versus empirical rate
# ---------------------------------------------------------------------------------------------


def test_car_park_bound_until_decided():
    out, result, sim, x0 = closed_loop("car")
    bound = result.probability(x0)
    assert out.bound == pytest.approx(bound)
    assert bound > 0.2  # a meaningful check, not a trivial 0 <= rate
    assert out.undecided <= 0.002 * out.runs  # practically every run decided: like with like
    assert_bound_below_interval(out, bound)


def test_car_park_relation_losses_are_rare():
    out, result, sim, x0 = closed_loop("car")
    assert_losses_rare(out, sim)
    d = out.diagnostics
    assert d["transitions"][1, 1] > 1000 and d["transitions"][0, 1] > 100  # both layers used
    assert d["guaranteed_runs"] == int(np.count_nonzero(out.violations == 0))
    assert np.all((out.first_violation >= 1) == (out.violations > 0))


def test_car_park_tensor_kernel():
    out, result, sim, x0 = closed_loop("car", kernel="tensor")
    bound = result.probability(x0)
    assert bound > 0.2 and out.undecided <= 0.002 * out.runs
    assert_bound_below_interval(out, bound)
    assert_losses_rare(out, sim)


def test_car_park_finite_horizon_time_varying_policy():
    T = 8
    out, result, sim, x0 = closed_loop("car", horizon=T, sim_horizon=T)
    assert result.policy.by_step.grid_input.shape[0] == T and result.policy.horizon == T
    bound = result.probability(x0)
    assert bound > 0.2
    assert out.steps_run <= T
    assert_bound_below_interval(out, bound, steps=T)


def _picked_up_state(dfa) -> int:
    """The DFA state reached from q0 by reading p1 (package picked up)."""
    return int(dfa.table[dfa.initial_index, dfa.letter_mask({"p1"})])


def test_package_delivery_after_pick_up():
    # On the reduced grid the bound for q0 is 0 everywhere (delta_11 > 0 eats the small
    # pick-up probability), so the DFA is started in the "picked up" state q1, from which
    # entering P2 (losing the package) returns to q0: the cyclic part of phi_PD is exercised.
    system, regions, abstraction, sim, result = pipeline("pd")
    q1 = _picked_up_state(result.dfa)
    assert q1 != result.dfa.initial_index and not result.dfa.accepting_mask[q1]
    x0 = (0.5, 3.5)  # just above P2
    out, result, sim, x0 = closed_loop("pd", x0=x0, runs=3000, sim_horizon=1500, dfa_state=q1)
    bound = out.bound
    assert bound > 0.2
    # eq:R computed independently: the best value over all cells related to x0 in some layer.
    layers = result.problem.grid
    diff = result.grid.centers() - np.asarray(x0)
    dist_sq = np.einsum("ci,ij,cj->c", diff, layers.D, diff)
    best = max(result.values.grid[i, q1, dist_sq <= layers.eps[i] ** 2].max() for i in range(layers.n_layers))
    assert bound == pytest.approx(best, abs=1e-12)
    assert out.undecided <= 0.002 * out.runs
    assert_bound_below_interval(out, bound)
    assert_losses_rare(out, sim)


@pytest.mark.slow
def test_package_delivery_full_grid_from_the_initial_state():
    """Sec. 7.2 at the paper's 283 x 283 grid: the bound in q0 is positive; the closed loop
    from the best start (DFA in q0) satisfies phi_PD at least that often."""
    out, result, sim, x0 = closed_loop("pd", runs=2000, sim_horizon=1500, cells=283, kernel="tensor")
    assert result.dfa.initial_index == 0 and out.bound > 0.05
    assert out.undecided <= 0.005 * out.runs
    assert_bound_below_interval(out, out.bound)
    assert_losses_rare(out, sim)


def test_nondiagonal_dynamics_correlated_noise():
    T = 12
    system, regions, abstraction, sim, result = pipeline("corr", kernel="tensor", horizon=T)
    assert not np.allclose(system.Bw, np.diag(np.diag(system.Bw)))
    out, result, sim, x0 = closed_loop("corr", kernel="tensor", horizon=T, sim_horizon=T)
    bound = result.probability(x0)
    assert bound > 0.1
    assert_bound_below_interval(out, bound, steps=T)
    assert_losses_rare(out, sim)


def test_interface_with_feedback_gain():
    out, result, sim, x0 = closed_loop("car", K=-0.4, runs=3000)
    assert sim.K is not None
    assert out.diagnostics["inputs_outside_U"] == 0  # related pairs keep u = uhat + K e in U
    bound = result.probability(x0)
    assert bound > 0.1 and out.undecided <= 0.002 * out.runs
    assert_bound_below_interval(out, bound)
    assert_losses_rare(out, sim)


# ---------------------------------------------------------------------------------------------
# Reporting and edge cases
# ---------------------------------------------------------------------------------------------


def _small_pipeline():
    return pipeline("car", cells=40, kernel="exact")


def test_wrong_F_is_reported_not_hidden():
    system, regions, abstraction, sim, result = _small_pipeline()
    controller = RefinedController(result)
    controller.grid_mode.F = np.zeros_like(sim.F) + 2.0  # not the LMI's F
    out = simulate(system, controller, best_start(result, regions), runs=500, horizon=30,
                   rng=np.random.default_rng(3))
    d = out.diagnostics
    assert d["losses_while_coupled"] > 0 and d["max_shift_ratio"] > 1
    assert np.count_nonzero(out.violations) > 0
    assert d["guaranteed_runs"] < out.runs


def test_start_in_goal_outside_grid_and_checks():
    system, regions, abstraction, sim, result = _small_pipeline()
    controller = RefinedController(result)
    rng = np.random.default_rng(4)
    out = simulate(system, controller, [4.0, -0.5], runs=10, horizon=5, rng=rng)
    assert out.rate == 1.0 and np.all(out.accept_step == 0) and out.bound == 1.0 and out.steps_run == 0
    # x0 outside the grid: bound 0, no guarantee, but the controller still drives the run
    state = controller.start(np.array([[7.0, 7.0]]))
    assert state.bound[0] == 0.0 and not state.guaranteed[0]
    out = simulate(system, controller, [7.0, 7.0], runs=20, horizon=20, rng=rng)
    assert out.bound == 0.0 and out.steps_run > 0
    # several initial states at once: bounds per run
    x0 = np.array([[4.0, -0.5]] * 5 + [[2.0, -0.5]] * 5)
    out = simulate(system, controller, x0, runs=10, horizon=50, rng=rng)
    per_run = out.diagnostics["bound_per_run"]
    assert out.bound is None and np.all(per_run[:5] == 1.0)
    assert per_run[5] == pytest.approx(result.probability(np.array([2.0, -0.5])))
    with pytest.raises(ShapeError, match=r"x0 must have shape \(runs, 2\)"):
        controller.start(np.zeros((3, 3)))
    with pytest.raises(InvalidValueError):
        controller.observe(state, [0], 0, np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), rng=None)


def test_simulation_summary_says_whether_the_bound_is_certified():
    # eps and delta given by hand (no similarity result): the bound rests on an unverified delta
    system, regions, abstraction, sim, certified = _small_pipeline()
    dfa = scltl_to_dfa("!p2 U p1", atoms=regions.atoms)
    result = solve_grid(abstraction, dfa, regions, eps=[0.5, 0.2], delta=[[0.0, 0.05], [0.0, 0.05]])
    assert not result.certified
    x0 = best_start(result, regions)
    out = simulate(system, RefinedController(result), x0, runs=200, horizon=30, rng=np.random.default_rng(0))
    assert out.bound is not None and not out.bound_certified
    text = out.summary()
    assert "certified bound" not in text
    assert "NOT certified: " + "; ".join(result.certification.reasons) in text
    # the similarity-quantified result is certified, and says so
    assert certified.certified
    out = simulate(system, RefinedController(certified), best_start(certified, regions), runs=200, horizon=30,
                   rng=np.random.default_rng(0))
    assert out.bound_certified and f"certified bound {out.bound:.4f}" in out.summary()


def test_rank_deficient_noise_is_refused():
    # more noise channels than states: w is not determined by the observed step
    dfa = scltl_to_dfa("!p2 U p1", atoms=car_park_regions().atoms)
    system3 = LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), [[0.5, 0.1, 0.0], [0.0, 0.5, 0.1]],
                                     states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
    abstraction3 = build_abstraction(system3, Grid(system3.states, 20), InputGrid.from_box(system3.inputs, 3),
                                     kernel="tensor")
    result3 = solve_grid(abstraction3, dfa, car_park_regions(), eps=1.0, delta=0.5, termination=Tolerance(max_sweeps=2))
    with pytest.raises(NoiseRecoveryError, match="full column rank"):
        RefinedController(result3)


def test_coupling_rate_in_closed_loop_matches_shift_norms():
    # On one switch the per-step coupling frequency is the mean of 2 Phi(-||g||/2).
    system, regions, abstraction, sim, result = _small_pipeline()
    controller = RefinedController(result)
    rng = np.random.default_rng(5)
    x0 = best_start(result, regions)
    state = controller.start(np.repeat(x0[None], 20000, 0))
    idx = np.arange(20000)
    x = np.repeat(x0[None], 20000, 0) + rng.uniform(-0.05, 0.05, size=(20000, 2))
    mode = controller.grid_mode
    u = controller.control(state, idx, 0, x)
    i, j = state.grid.layer, state.grid.next_layer
    g = np.einsum("rkn,rn->rk", mode.F[i, j], x - mode.grid.centers_of(state.grid.cell))
    p = coupling_probability(g)
    x_next = system.step(x, u, rng.standard_normal((20000, 2)))
    controller.observe(state, idx, 0, x, u, x_next, rng=rng)
    n, c = state.grid_stats.transitions.sum(), state.grid_stats.coupled.sum()
    assert n == 20000
    assert abs(c / n - p.mean()) <= 5 * np.sqrt(p.mean() * (1 - p.mean()) / n) + 1e-9


# ---------------------------------------------------------------------------------------------
# Waypoint mode (nominal path tracking u = v_k + K (x - z_k))
# ---------------------------------------------------------------------------------------------


def test_waypoint_mode_tracks_edges_and_respects_bound():
    from stochsynth.model import BoxRegion
    from stochsynth.roadmap._waypoints import build_roadmap

    # 1-D integrator, waypoints 5 and 25, the 2-step edge passes z_1 = 15 inside p (as in
    # tests/test_waypoints.py); eps_w = 1 is above the eps_w of delta_w = 0.1 (0.33), so sound.
    system = LinearStochasticSystem([[1.0]], [[1.0]], [[0.1]], states=([0.0], [40.0]), inputs=([-12.0], [12.0]))
    regions = RegionSet([BoxRegion("p", [13.5], [16.5]), BoxRegion("g", [23.5], [40.0])])
    roadmap = build_roadmap(system, regions, tube=WaypointTube(K=[[-0.5]], steps=2, delta_w=0.1, eps_w=1.0),
                            rng=np.random.default_rng(0),
                            sampler=UniformSampler(samples=0, extra_waypoints=[[5.0], [25.0]]))
    dfa = scltl_to_dfa("!p U g | F (p & X g)", atoms=regions.atoms)
    result = synthesize(SynthesisProblem(system, dfa, regions, roadmap=roadmap), progress=False)
    controller = RefinedController(result)
    x0 = np.array([5.3])
    bound = result.probability(x0)
    assert bound == pytest.approx(0.81)
    out = simulate(system, controller, x0, runs=3000, horizon=10, rng=np.random.default_rng(8),
                   keep_trajectories=True)
    assert out.bound == pytest.approx(bound)
    assert_bound_below_interval(out, bound)
    assert np.all(out.accept_step[out.satisfied] == 2)  # the edge reaches g after its 2 steps
    assert np.allclose(out.trajectories[:, 1, 0], 15.0, atol=1.0)  # tube E(z_1) around 15
    d = out.diagnostics
    n = d["tube_steps"]
    assert n > 0 and d["tube_exits"] <= 0.1 * n + 4 * np.sqrt(n * 0.09) + 3
    # a point in no ellipsoid: bound 0 and no guarantee, still controlled
    state = controller.start(np.array([[12.0]]))
    assert state.bound[0] == 0.0 and not state.guaranteed[0]

"""Properties of the bound over small random cases (hypothesis): monotone in delta and in the horizon."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.model import LinearStochasticSystem, RegionSet
from stochsynth.spec import scltl_to_dfa
from stochsynth.synthesis import Tolerance, evaluate_policy
from support import solve_grid

FORMULAS = ("F a", "!b U a", "F (a & F b)", "!b U (a & X a)")
SETTINGS = settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def cases(draw):
    dim = draw(st.integers(1, 2))
    a = draw(st.lists(st.floats(0.4, 1.0), min_size=dim, max_size=dim))
    sigma = draw(st.floats(0.15, 0.8))
    cells = tuple(draw(st.lists(st.integers(5, 12), min_size=dim, max_size=dim)))
    kernel = draw(st.sampled_from(["tensor", "exact"]))
    system = LinearStochasticSystem(np.diag(a), np.eye(dim), sigma * np.eye(dim),
                                    states=([-2.0] * dim, [2.0] * dim), inputs=([-0.5] * dim, [0.5] * dim))
    lo_a = draw(st.floats(-2.0, 1.0))
    lo_b = draw(st.floats(-2.0, 1.0))
    regions = RegionSet({"a": {"lower": [lo_a] * dim, "upper": [lo_a + 1.0] * dim},
                         "b": {"lower": [lo_b] * dim, "upper": [lo_b + 0.7] * dim}})
    dfa = scltl_to_dfa(draw(st.sampled_from(FORMULAS)), atoms=regions.atoms)
    abstraction = build_abstraction(system, Grid(system.states, cells), InputGrid.from_box(system.inputs, (3,) * dim),
                                    kernel=kernel)
    nr = draw(st.integers(1, 2))
    eps = np.array(draw(st.lists(st.floats(0.0, 0.4), min_size=nr, max_size=nr)))
    delta = np.array(draw(st.lists(st.lists(st.floats(0.0, 0.3), min_size=nr, max_size=nr), min_size=nr, max_size=nr)))
    return abstraction, dfa, regions, eps, delta


@SETTINGS
@given(cases(), st.floats(0.0, 0.3))
def test_bounds_never_increase_when_delta_grows(case, extra):
    abstraction, dfa, regions, eps, delta = case
    bigger = np.minimum(delta + extra, 1.0)
    for horizon in (None, 7):
        small = solve_grid(abstraction, dfa, regions, eps=eps, delta=delta, horizon=horizon, termination=Tolerance(1e-10))
        large = solve_grid(abstraction, dfa, regions, eps=eps, delta=bigger, horizon=horizon, termination=Tolerance(1e-10))
        assert np.all(large.fixed_point_values.grid <= small.fixed_point_values.grid + 1e-9)
        if horizon is not None:  # exact N-step values, attained by the time-varying policy
            assert np.all(large.values.grid <= small.values.grid + 1e-12)


@SETTINGS
@given(cases(), st.integers(0, 6))
def test_longer_horizons_never_lower_the_bound_and_stay_below_the_unbounded_one(case, n):
    abstraction, dfa, regions, eps, delta = case
    short = solve_grid(abstraction, dfa, regions, eps=eps, delta=delta, horizon=n)
    longer = solve_grid(abstraction, dfa, regions, eps=eps, delta=delta, horizon=n + 1)
    unbounded = solve_grid(abstraction, dfa, regions, eps=eps, delta=delta, termination=Tolerance(1e-12, 5000))
    assert np.all(short.values.grid <= longer.values.grid + 1e-12)
    assert np.all(longer.values.grid <= unbounded.fixed_point_values.grid + 1e-9)
    # the certified (evaluated) stationary bound never exceeds the policy's own values: the sweeps
    # from 0 run until nothing changes, each a lower bound of them
    # (the optimal fixed point is no such bound: a solve out of sweeps stops below the optimum,
    # and the evaluation from its iterate goes on rising)
    own, _, _ = evaluate_policy(unbounded.problem, unbounded.policy, termination=Tolerance(0.0, 100_000),
                                evaluation="sweeps")
    assert np.all(unbounded.values.grid <= own.grid + 1e-12)
    x0 = abstraction.grid.centers()[abstraction.grid.n_cells // 2]
    assert short.probability(x0) <= longer.probability(x0) + 1e-12

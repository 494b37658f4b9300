"""The accelerated evaluation of a stationary policy: Anderson's fixed point, the certificate, the order.

References are independent: a linear fixed point solved by ``numpy.linalg.solve``; the exact
values of the synthesised policy, from its Markov chain written out here with scipy.stats.norm
(exact cell masses, the invariant margin in closed form) and solved as a linear system; the DFA's
successor relation read off its table.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from stochsynth import (
    CaseFileError,
    GridLayers,
    LinearStochasticSystem,
    RegionSet,
    SynthesisProblem,
    reach_relation,
    scltl_to_dfa,
    synthesize,
)
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.synthesis._anderson import anderson_fixed_point
from stochsynth.synthesis._evaluate import _components, evaluate_stationary
from stochsynth.synthesis._operator import ProductOperator
from stochsynth.synthesis._termination import Tolerance
from stochsynth.synthesis._warm_start import (
    ANDERSON_RESIDUAL,
    ROUNDING_SLACK,
    LiveVector,
    certified_warm_start,
    is_sub_solution,
    lowered_sub_solution,
    rounding_slack,
    solve_warm_start,
    warm_start_discount,
)
from stochsynth.workflow import parse_case, run_case

A1, B1, K1, SIGMA, H, U, LOW, CELLS = 0.9, 1.0, -0.6, 0.25, 0.08, 0.3, -2.0, 50
SYS1 = LinearStochasticSystem(A=[[A1]], B=[[B1]], Bw=[[SIGMA]], states=([LOW], [LOW + CELLS * H]), inputs=([-U], [U]))
REGIONS = RegionSet({"goal": {"lower": [0.93], "upper": [1.61]}, "safe": {"lower": [-1.57], "upper": [1.61]}})


def _problem(formula="safe U goal", regions=REGIONS):
    rel = reach_relation(SYS1, [H / 2], [H / 2], steps=None, K=[[K1]])
    ab = build_abstraction(SYS1, Grid(SYS1.states, (CELLS,)), InputGrid.from_box(rel.abstract_inputs, [5]),
                           kernel="exact")
    return SynthesisProblem(SYS1, scltl_to_dfa(formula, atoms=regions.atoms), regions, grid=GridLayers(ab, rel))


def _exact_policy_values(result):
    """``V = b + Q V`` of the policy's chain (``safe U goal``), solved exactly, written out here."""
    r = (H / 2) / (1 - abs(A1 + K1))
    centres = LOW + H * (np.arange(CELLS) + 0.5)
    edges = LOW + H * np.arange(CELLS + 1)
    u_half = U - abs(K1) * r
    inputs = np.linspace(-u_half, u_half, 11)[1::2]
    np.testing.assert_allclose(result.problem.grid.abstraction.inputs.points[:, 0], inputs, rtol=1e-12)
    q = result.initial_dfa_state([0.0])
    chosen = inputs[np.asarray(result.policy.decisions.grid_input[0, q], dtype=int)]
    mean = A1 * centres + B1 * chosen
    P = np.diff(norm.cdf((edges[None, :] - mean[:, None]) / SIGMA), axis=-1)  # (cell, next cell)
    goal = (centres - r >= 0.93) & (centres + r <= 1.61)
    live = (centres - r >= -1.57) & (centres + r <= 1.61) & ~goal
    b = P[:, goal].sum(axis=1)
    Q = np.where(live[None, :], P, 0.0)
    return q, np.linalg.solve(np.eye(CELLS) - Q, b)


# -- Anderson's fixed point ---------------------------------------------------------------------------

def test_anderson_solves_a_slow_linear_fixed_point_in_far_fewer_evaluations():
    rng = np.random.default_rng(4)
    n = 300
    Q = rng.random((n, n))
    Q *= 0.995 / Q.sum(axis=1, keepdims=True)  # sub-stochastic, spectral radius 0.995
    b = 0.005 * rng.random(n)
    exact = np.linalg.solve(np.eye(n) - Q, b)

    def F(x):
        return b + Q @ x

    run = anderson_fixed_point(F, np.zeros(n), memory=10, residual_target=1e-13, max_evaluations=2000)
    assert run.residual <= 1e-13 and np.max(np.abs(run.x - exact)) < 1e-10
    plain, x = 0, np.zeros(n)
    while np.max(np.abs(F(x) - x)) > 1e-13:
        x, plain = F(x), plain + 1
    assert run.evaluations * 10 < plain


# -- the certificate ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def result():
    return synthesize(_problem())


def test_accelerated_values_lie_below_and_near_the_policys_exact_values(result):
    q, exact = _exact_policy_values(result)
    ours = np.asarray(result.values.grid[0, q])
    assert result.stats.evaluation_method == "accelerated" and result.certified
    assert np.all(ours <= exact + 1e-12)
    assert np.max(exact - ours) < 1e-5
    plain = synthesize(_problem(), evaluation="sweeps")
    assert np.all(np.asarray(plain.values.grid[0, q]) <= exact + 1e-12)
    assert result.stats.evaluation_sweeps * 3 < plain.stats.evaluation_sweeps


def test_the_certificate_refuses_optimistic_candidates_and_keeps_sound_ones(result):
    q, exact = _exact_policy_values(result)
    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    flat = LiveVector(operator)
    gamma = warm_start_discount(1e-6)

    def F(x):
        return gamma * flat.apply(x)

    assert flat.size == CELLS
    positive = exact > 1e-3
    # above the policy's values where they are positive: refused
    assert not is_sub_solution(F, np.where(positive, exact + 1e-6, 0.0))
    assert not is_sub_solution(F, np.minimum(exact * (1 + 1e-5), 1.0))
    # the discounted fixed point, slightly disturbed, lowered: sound and close
    discounted = anderson_fixed_point(F, np.zeros(CELLS), memory=8, residual_target=1e-14, max_evaluations=5000).x
    rng = np.random.default_rng(0)
    for scale in (0.0, 1e-12, 1e-9, 1e-4):
        x = np.clip(discounted + scale * rng.standard_normal(CELLS), 0, 1)
        W, shift = lowered_sub_solution(F, x, F(x), gamma)
        assert W is not None and np.all(W <= exact + 1e-12)
        if scale <= 1e-12:
            assert shift < 1e-4 and np.max(exact - W) < 2e-4
    # a candidate far above is lowered to nothing useful, but never above
    W, _ = lowered_sub_solution(F, np.ones(CELLS), F(np.ones(CELLS)), gamma)
    assert W is None or np.all(W <= exact + 1e-12)
    assert ROUNDING_SLACK > 0


def test_the_shift_does_not_depend_on_the_last_bits_of_the_operator(result):
    """A converged candidate is lowered by a constant: an operator one rounding away (another
    BLAS thread count, another machine) gives the same shift and values within 1e-14."""
    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    flat = LiveVector(operator)
    gamma = warm_start_discount(1e-6)

    def F(x):
        return gamma * flat.apply(x)

    def F_rounded(x):
        return F(x) * (1.0 - 2.0**-52)

    x = anderson_fixed_point(F, np.zeros(CELLS), memory=8, residual_target=1e-14, max_evaluations=5000).x
    W1, c1 = lowered_sub_solution(F, x, F(x), gamma)
    W2, c2 = lowered_sub_solution(F_rounded, x, F_rounded(x), gamma)
    assert W1 is not None and W2 is not None and c1 == c2
    assert np.max(np.abs(W1 - W2)) < 1e-14


def test_a_candidate_with_a_nan_is_refused():
    """A NaN is not > 0, so the check's ``W > 0`` would pass over it: a candidate that is not finite
    is refused before anything is evaluated (a caller's ``solved`` iterate may hold one)."""
    calls = []

    def F(x):
        calls.append(1)
        return 0.5 * x

    W = np.array([np.nan, 0.0, 0.0])
    assert not is_sub_solution(F, W) and calls == []
    start, _ = lowered_sub_solution(F, W, W, 0.5)
    assert start is None
    assert is_sub_solution(F, np.zeros(3))  # zeros pass (nothing to check)


def test_a_warm_start_that_fails_its_check_starts_from_zero(result, monkeypatch):
    import stochsynth.synthesis._warm_start as warm_start

    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    monkeypatch.setattr(warm_start, "is_sub_solution", lambda F, W, slack: False)
    out = evaluate_stationary(operator, Tolerance(1e-6, 5000))
    assert out.warm_starts[0].values is None
    reference = evaluate_stationary(operator, Tolerance(1e-6, 5000), evaluation="sweeps")
    np.testing.assert_array_equal(out.values.grid, reference.values.grid)


# -- the solve's last iterate as a start ---------------------------------------------------------------

def test_a_discounted_solve_ends_at_a_certified_start_below_the_policys_exact_values(result):
    """The solve (the default discount of a reach relation) ends below ``gamma T_pi`` of itself:
    lowered by ``(ANDERSON_RESIDUAL + 2 s) / (1 - gamma)`` (a few 1e-8) it passes the check, lies
    below the exact values of the policy's chain, and the sweeps from it need fewer sweeps than
    from 0 for values as close to the exact ones."""
    q, exact = _exact_policy_values(result)
    assert result.stats.discount < 1.0
    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    start, sweeps = solve_warm_start(operator, result.fixed_point_values, result.stats.discount)
    assert start is not None and sweeps == 1
    W = np.asarray(start.grid[0, q])
    assert np.all(W <= exact + 1e-12)
    solved = np.asarray(result.fixed_point_values.grid[0, q])
    shift = (ANDERSON_RESIDUAL + 2 * rounding_slack(result.problem)) / (1.0 - result.stats.discount)
    assert shift < 1e-7 and np.max(solved - W) <= shift + 1e-15  # lowered by a few 1e-8 only
    tol = Tolerance(1e-6, 5000)
    warm = evaluate_stationary(operator, tol, solved=result.fixed_point_values, solve_discount=result.stats.discount)
    cold = evaluate_stationary(operator, tol)
    assert warm.from_solve and not cold.from_solve
    ours = np.asarray(warm.values.grid[0, q])
    assert np.all(ours <= exact + 1e-12) and np.max(exact - ours) < 1e-5
    assert warm.sweeps < cold.sweeps


def test_an_optimistic_solve_iterate_is_refused_and_the_evaluation_stays_below_the_exact_values(result):
    q, exact = _exact_policy_values(result)
    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    gamma = result.stats.discount
    template = result.fixed_point_values
    for bad in (np.minimum(exact + 1e-4, 1.0), np.ones(CELLS), np.minimum(exact * (1 + 1e-3), 1.0)):
        grid = np.array(template.grid)
        grid[0, q] = bad
        optimistic = type(template)(grid, None)
        start, _ = solve_warm_start(operator, optimistic, gamma)
        assert start is None or np.all(np.asarray(start.grid[0, q]) <= exact + 1e-12)
        out = evaluate_stationary(operator, Tolerance(1e-6, 5000), solved=optimistic, solve_discount=gamma)
        assert np.all(np.asarray(out.values.grid[0, q]) <= exact + 1e-12)
    assert solve_warm_start(operator, template, 1.0) == (None, 0)  # undiscounted: no claim to check


@pytest.mark.parametrize("seed_kind", ["solve", "noise", "ones"])
@pytest.mark.parametrize("unique_start", [False, True])
def test_an_undiscounted_solve_seeds_the_accelerated_iteration_and_is_trusted_for_nothing(result, seed_kind,
                                                                                          unique_start):
    """With discount 1 and no unique start the solve's iterate only seeds Anderson's iteration;
    with it (this kernel's rows lose mass: noise), a good iterate starts the sweeps and a bad one
    fails its check.  Whatever it holds, the values stay below the policy's exact values, and a
    good seed needs fewer sweeps than none."""
    q, exact = _exact_policy_values(result)
    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    grid = np.array(result.fixed_point_values.grid)
    if seed_kind == "noise":
        grid[0, q] = np.random.default_rng(3).uniform(0, 1, CELLS)
    elif seed_kind == "ones":
        grid[0, q] = 1.0
    seed = type(result.fixed_point_values)(grid, None)
    tol = Tolerance(1e-6, 5000)
    out = evaluate_stationary(operator, tol, solved=seed, solve_discount=1.0, unique_start=unique_start)
    if unique_start and seed_kind == "solve":
        assert out.from_solve
    else:
        assert not out.from_solve and len(out.warm_starts) == 1
    ours = np.asarray(out.values.grid[0, q])
    assert np.all(ours <= exact + 1e-12) and np.max(exact - ours) < 1e-5
    if seed_kind == "solve" and not unique_start:  # (with it, this discounted iterate rises from V_gamma)
        assert out.sweeps < evaluate_stationary(operator, tol).sweeps


def test_sweeps_to_tolerance_zero_stay_below_the_policys_values_in_extended_precision(result):
    """Every sweep is lowered by the rounding slack: run to a change of 0, the values stay below the
    fixed point of the kernel's own chain, solved here and refined with longdouble residuals (without
    the slack they ended up to 2.5e-17 above it on this problem)."""
    q = result.initial_dfa_state([0.0])
    kernel = result.problem.grid.abstraction.kernel_impl
    chosen = np.asarray(result.policy.decisions.grid_input[0, q], dtype=int)
    P = np.zeros((CELLS, CELLS))
    for u in np.unique(chosen):
        rows = np.flatnonzero(chosen == u)
        P[rows] = kernel.matrix(int(u), -1.0, cells=rows).toarray()
    r = (H / 2) / (1 - abs(A1 + K1))
    centres = LOW + H * (np.arange(CELLS) + 0.5)
    goal = (centres - r >= 0.93) & (centres + r <= 1.61)
    live = (centres - r >= -1.57) & (centres + r <= 1.61) & ~goal
    Q = np.where(live[None, :], P, 0.0)  # every row: a cell's value reads its successors' labels
    b = P[:, goal].astype(np.longdouble).sum(axis=1)
    x = np.linalg.solve(np.eye(CELLS) - Q, b.astype(float)).astype(np.longdouble)
    for _ in range(4):  # refinement: the residual in longdouble
        residual = b + Q.astype(np.longdouble) @ x - x
        x = x + np.linalg.solve(np.eye(CELLS) - Q, residual.astype(float)).astype(np.longdouble)
    assert float(np.max(np.abs(b + Q.astype(np.longdouble) @ x - x))) < 1e-18
    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    for kw in ({"evaluation": "sweeps"},
               {"solved": result.fixed_point_values, "solve_discount": result.stats.discount}):
        out = evaluate_stationary(operator, Tolerance(0.0, 400000), **kw)
        ours = np.asarray(out.values.grid[0, q]).astype(np.longdouble)
        assert out.converged
        assert np.all(ours <= x), float(np.max(ours - x))  # every cell: its successors decide
        assert float(np.max(x - ours)) < 1e-9  # the slack costs little


# -- one DFA component at a time ------------------------------------------------------------------------

@pytest.mark.parametrize("formula", ["safe U goal", "F a & F b", "!o U (p & (!o U d))", "F (a & F (b & F c))",
                                     "(a U b) & F c", "!p4 U (p1 & (!(p4 | p2) U p3))"])
def test_live_components_come_successors_first(formula):
    dfa = scltl_to_dfa(formula)
    components = dfa.live_components()
    assert sorted(int(q) for c in components for q in c) == sorted(int(q) for q in dfa.live_indices)
    table = np.asarray(dfa.table)
    seen: set[int] = set()
    for comp in components:
        members = {int(q) for q in comp}
        for q in members:  # a live successor lies in this component or an earlier one
            for nxt in table[q]:
                nxt = int(nxt)
                assert nxt in members or nxt in seen or nxt not in set(dfa.live_indices.tolist())
        seen |= members


def test_a_sequence_is_evaluated_one_component_at_a_time_with_the_same_values():
    regions = RegionSet({"a": {"lower": [-1.9], "upper": [-1.2]}, "b": {"lower": [0.93], "upper": [1.61]}})
    result = synthesize(_problem("F (a & F b)", regions))
    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    assert len(_components(operator)) == 2
    ours = evaluate_stationary(operator, Tolerance(1e-10, 20000))
    whole = evaluate_stationary(operator, Tolerance(1e-10, 20000), evaluation="sweeps")
    assert ours.converged and whole.converged and len(ours.warm_starts) == 2
    assert all(w.values is not None for w in ours.warm_starts)
    assert np.max(np.abs(ours.values.grid - whole.values.grid)) < 1e-6
    assert np.max(ours.values.grid) > 0.5


# -- the case file ----------------------------------------------------------------------------------------

def _case(evaluation):
    return {
        "name": "evaluation", "x0": [0.0],
        "system": {"A": [[A1]], "B": [[B1]], "Bw": [[SIGMA]], "states": {"lower": [LOW], "upper": [LOW + CELLS * H]},
                   "inputs": {"lower": [-U], "upper": [U]}},
        "regions": {"goal": {"lower": [0.93], "upper": [1.61]}, "safe": {"lower": [-1.57], "upper": [1.61]}},
        "spec": {"formula": "safe U goal"},
        "grid": {"cells": [CELLS], "inputs": [5], "kernel": "exact"},
        "synthesis": {"evaluation": evaluation},
    }


def test_the_case_file_chooses_the_evaluation_and_names_the_choices():
    fast = run_case(parse_case(_case("accelerated"), source="e"), quiet=True).result
    slow = run_case(parse_case(_case("sweeps"), source="e"), quiet=True).result
    assert fast.stats.evaluation_method == "accelerated" and slow.stats.evaluation_method == "sweeps"
    assert abs(fast.probability([0.0]) - slow.probability([0.0])) < 1e-4
    with pytest.raises(CaseFileError, match=r"\[synthesis\] evaluation: expected 'accelerated' or 'sweeps', got 'fast'"):
        parse_case(_case("fast"), source="e")


# -- the progress bar's estimate ------------------------------------------------------------------

def test_predicted_sweeps_of_a_geometric_sequence():
    """Changes 0.9^k: after sweep k the change is 0.9^k, and the tolerance 1e-6 is reached at
    ceil(log(1e-6) / log(0.9)) = 132 sweeps, whatever k the prediction is made at."""
    tol = Tolerance(1e-6, 1000)
    for k in (10, 50, 120):
        recent = [0.9 ** j for j in range(k - 7, k + 1)]
        assert tol.predicted_sweeps(k, recent) == 132
    assert tol.predicted_sweeps(10, [0.1, 0.2, 0.3]) is None  # rising: no estimate yet
    assert Tolerance(1e-6, 100).predicted_sweeps(50, [0.9 ** j for j in range(43, 51)]) == 100  # the budget
    assert tol.predicted_sweeps(200, [1e-5, 1e-7]) == 200  # already below the tolerance


def test_progress_bars_of_the_solve_and_the_evaluation_end_near_their_sweeps(result, capsys):
    """The bars' final totals (their estimates) on a real problem: within a few sweeps of the sweeps run."""
    problem = result.problem
    out = synthesize(problem, termination=Tolerance(1e-8, 5000), progress=True, evaluation="sweeps")
    text = capsys.readouterr().err.replace("\r", "\n")
    for label, sweeps in (("value iteration", out.stats.sweeps), ("policy evaluation", out.stats.evaluation_sweeps)):
        last = [line for line in text.splitlines() if line.startswith(label) and "/" in line][-1]
        done, total = (int(v) for v in last.split("|")[2].split()[0].split("/"))
        assert done == sweeps and abs(total - sweeps) <= max(3, 0.05 * sweeps), (label, done, total)


def test_the_warm_starts_accelerated_iteration_shows_a_bar(result, capsys):
    """With progress the accelerated iteration's sweeps have their own bar (it can take most of an
    evaluation); it counts every evaluation of the operator, and without progress nothing is shown."""
    operator = ProductOperator(result.problem).fixed(result.policy.decisions)
    quiet = certified_warm_start(operator, Tolerance(1e-8, 5000))
    assert capsys.readouterr().err == ""
    shown = certified_warm_start(operator, Tolerance(1e-8, 5000), progress=True)
    text = capsys.readouterr().err.replace("\r", "\n")
    last = [line for line in text.splitlines() if line.startswith("policy evaluation (warm start)") and "/" in line][-1]
    assert int(last.split("|")[2].split()[0].split("/")[0]) == shown.sweeps
    np.testing.assert_array_equal(shown.values.grid, quiet.values.grid)

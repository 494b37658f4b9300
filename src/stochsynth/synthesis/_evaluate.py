"""The certified values of a given policy on a problem: a stored controller re-evaluated.

A stationary policy is evaluated by its own operator from 0 with the loop of
:func:`synthesize` (the same sweeps, so the same numbers); a time-varying one by backward
induction over its steps, each with the labels of its step and only the DFA states that can
occur then (``SynthesisProblem.states_by_step``), as the synthesis computed them.
"""

from __future__ import annotations

from ..errors import InvalidValueError
from ._fixed_point import iterate
from ._operator import ProductOperator, Values
from ._policy import StationaryPolicy, TimeVaryingPolicy
from ._problem import SynthesisProblem
from ._termination import Tolerance

__all__ = ["evaluate_policy"]


def evaluate_policy(problem: SynthesisProblem, policy: StationaryPolicy | TimeVaryingPolicy, *,
                    tolerance: float, max_sweeps: int) -> tuple[Values, int, bool]:
    """The values of ``policy`` on ``problem``: ``(values, sweeps, converged)``.

    Parameters
    ----------
    problem : SynthesisProblem
    policy : StationaryPolicy or TimeVaryingPolicy
        A stationary policy for an unbounded problem, a time-varying one of the problem's
        horizon (grid layers only) for a bounded one.
    tolerance, max_sweeps : float, int
        The stopping rule of a stationary policy's evaluation (its synthesis's).

    Raises
    ------
    InvalidValueError
        A policy of the wrong type or horizon for the problem, or a time-varying policy with
        waypoints (not supported).
    """
    operator = ProductOperator(problem)
    if problem.horizon is None:
        if not isinstance(policy, StationaryPolicy):
            raise InvalidValueError("an unbounded problem is evaluated with a stationary policy")
        run = iterate(operator.fixed(policy.decisions), Tolerance(float(tolerance), int(max_sweeps)), record=False)
        return run.values.frozen(), run.sweeps, run.converged
    if not isinstance(policy, TimeVaryingPolicy) or policy.horizon != problem.horizon:
        raise InvalidValueError(f"a {problem.horizon}-step problem is evaluated with a time-varying policy of "
                                f"{problem.horizon} steps")
    if problem.roadmap is not None or operator.grid is None:
        raise InvalidValueError("the evaluation of a time-varying policy with waypoints is not supported")
    backup, live = operator.grid, operator.live
    values = operator.initial()
    grid = values.grid
    assert grid is not None  # grid layers, checked above
    N = problem.horizon
    for k in range(1, N + 1):  # k steps to go: decisions of time N - k, successors at step N - k + 1
        t = N - k
        d = policy.at(t)
        assert d.grid_input is not None and d.grid_layer is not None  # a grid policy decides both
        rows = None if operator.rows_by_step is None else operator.rows_by_step[t]
        if live.size:
            grid[:, live, :] = backup.fixed(d.grid_input, d.grid_layer, rows)(grid, t + 1)
    return Values(grid, values.waypoint).frozen(), N, True

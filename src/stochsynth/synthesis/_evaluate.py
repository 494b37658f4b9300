"""The certified values of a policy: a stationary one evaluated, a stored controller re-evaluated.

A stationary policy ``pi`` is evaluated by its own operator ``T_pi`` (:func:`evaluate_stationary`,
the same for :func:`synthesize` and for :func:`evaluate_policy`, so the same numbers). With
``evaluation="accelerated"`` the sweeps start from a certified warm start: an Anderson-accelerated
fixed point of the discounted ``gamma T_pi``, lowered until it lies below its own image
(:func:`certified_warm_start`, docs/theory/synthesis.md section 7); ``"sweeps"`` starts from 0.
A time-varying policy is evaluated by backward induction over its steps, each with the labels of
its step and only the DFA states that can occur then (``SynthesisProblem.states_by_step``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._options import DEFAULT_EVALUATION, EVALUATIONS, Evaluation
from .._threads import blas_threads
from ..errors import InvalidValueError
from ._extrapolation import extrapolate
from ._fixed_point import iterate
from ._operator import FixedPolicyOperator, ProductOperator, Values
from ._policy import StationaryPolicy, TimeVaryingPolicy
from ._problem import SynthesisProblem
from ._termination import Termination, Tolerance, check_tolerance
from ._warm_start import (
    WarmStart,
    certified_warm_start,
    solve_warm_start,
    unique_fixed_point_start,
    warm_start_shift,
)

__all__ = ["StationaryEvaluation", "evaluate_policy", "evaluate_stationary"]

#: Sweeps from 0 before the accelerated evaluation decides whether a warm start pays (then a few
#: more measure the rate); a warm start is built when more than ``ACCELERATE_AFTER`` sweeps
#: are predicted to remain.
PROBE_SWEEPS, RATE_SWEEPS, ACCELERATE_AFTER = 20, 5, 40
_LABEL = "policy evaluation"


@dataclass(frozen=True)
class StationaryEvaluation:
    """The certified values of a stationary policy and how they were computed.

    Attributes
    ----------
    values : Values
        Read-only; a lower bound of the policy's values (of the abstraction).
    sweeps : int
        Sweeps in all (warm starts included), each over the DFA states of one component.
    converged : bool
        The last sweep of every component changed no value by more than the tolerance.
    method : {"accelerated", "sweeps"}
        The method asked for.
    warm_starts : tuple of WarmStart
        Per component evaluated (in order), with ``"accelerated"``; a failed check leaves its
        component to start from 0.
    from_solve : bool
        The sweeps began at the solve's last iterate, lowered and checked
        (:func:`solve_warm_start`), not at 0.
    """

    values: Values
    sweeps: int
    converged: bool
    method: str
    warm_starts: tuple[WarmStart, ...]
    from_solve: bool = False


class _ComponentOperator:
    """``T_pi`` on the DFA states of one component (grid layers only); the other states held."""

    lag = 1

    def __init__(self, operator: FixedPolicyOperator, rows: np.ndarray, values: Values):
        base = self.base = operator.base
        assert base.grid is not None and operator.decisions.grid_input is not None  # grid layers only
        assert operator.decisions.grid_layer is not None
        self.rows = rows
        self.live = base.live[rows]
        self.values = values
        self.step = base.grid.fixed(operator.decisions.grid_input, operator.decisions.grid_layer, rows)

    def initial(self) -> Values:
        """The values computed so far (a copy)."""
        assert self.values.grid is not None  # grid layers
        return Values(self.values.grid.copy(), None)

    def sweep(self, latest: Values, waypoint_lag, steps_to_go, *, record: bool = False):
        """One sweep of this component's states: ``(NR, len(rows), N)``."""
        assert latest.grid is not None
        return self.step(latest.grid)[:, self.rows], None, None


def _components(operator: FixedPolicyOperator) -> list[np.ndarray | None]:
    """Positions in ``live`` of each DFA component, successors first; ``[None]``: all at once
    (waypoints, whose switches couple the kinds of layer, or a single component)."""
    base = operator.base
    if base.waypoint is not None or base.grid is None:
        return [None]
    position = {int(q): k for k, q in enumerate(base.live)}
    components: list[np.ndarray | None] = [np.array([position[int(q)] for q in c], dtype=np.int64)
                                           for c in base.problem.dfa.live_components()]
    return [None] if len(components) <= 1 else components

def evaluate_stationary(operator: FixedPolicyOperator, tolerance: Tolerance, *,
                        evaluation: Evaluation = DEFAULT_EVALUATION, progress: bool = False,
                        solved: Values | None = None, solve_discount: float = 1.0,
                        unique_start: bool = True) -> StationaryEvaluation:
    """The certified values of a stationary policy: sweeps of ``T_pi`` until a change ``<= tolerance``.

    With ``"accelerated"``, per DFA component: :data:`PROBE_SWEEPS` sweeps from 0, a few more
    that measure their rate, and when more than :data:`ACCELERATE_AFTER` are predicted to remain,
    the sweeps go on from the larger of the last sweep and :func:`certified_warm_start` (both lie
    below their image and below ``V_pi``, so their maximum does).  Given the solve's iterate
    (grid layers), it seeds :func:`certified_warm_start` at once, and the sweeps begin at the
    larger of that start and :func:`solve_warm_start` where it passes its check
    (docs/theory/synthesis.md section 7).

    Parameters
    ----------
    operator : FixedPolicyOperator
    tolerance : Tolerance
        The stopping rule of the sweeps; ``max_sweeps`` bounds the sweeps of each component (and
        the accelerated iteration's separately).
    evaluation : {"accelerated", "sweeps"}
        With a certified warm start where it pays, or from 0.
    progress : bool
        Progress bars of the sweeps on stderr (their totals predicted from the rate).
    solved, solve_discount : Values, float, optional
        The last iterate of the solve that chose the policy, and its discount: with
        ``"accelerated"``, the sweeps begin at :func:`solve_warm_start` where it passes its check.
    unique_start : bool
        With an undiscounted solve, begin the sweeps at :func:`unique_fixed_point_start` where it
        passes its check (then :func:`_from_certified`); ``False`` repeats evaluations made before
        it existed.
    """
    if evaluation not in EVALUATIONS:
        raise InvalidValueError(f"evaluation must be one of {EVALUATIONS}, got {evaluation!r}")
    if evaluation == "sweeps":
        run = iterate(operator, tolerance, record=False, progress=progress, label=_LABEL)
        return StationaryEvaluation(run.values.frozen(), run.sweeps, run.converged, evaluation, ())
    checked = 0  # the sweeps of a failed check count too
    if solved is not None and solve_discount == 1.0 and unique_start:
        first, checked = unique_fixed_point_start(operator, solved)
        if first is not None:
            return _from_certified(operator, tolerance, progress, first, checked)
    start, sweeps = (None, 0) if solved is None else solve_warm_start(operator, solved, solve_discount)
    sweeps += checked
    # the solve's iterate seeds the accelerated iteration (grid layers; with waypoints, whose
    # coupled iteration measured no gain from it, the sweeps probe from the solve's start)
    seed = solved if operator.base.waypoint is None else None
    values = operator.initial() if start is None else start
    converged, warm_starts = True, []
    for rows in _components(operator):
        part = operator if rows is None else _ComponentOperator(operator, rows, values)
        if seed is not None:
            run, warm = _seeded(part, tolerance, progress, seed, start=values if rows is None else None)
        else:
            run, warm = _accelerated(part, tolerance, progress, start=start)
        if warm is not None:
            warm_starts.append(warm)
            sweeps += warm.sweeps
        values, sweeps, converged = run.values, sweeps + run.sweeps, converged and run.converged
    return StationaryEvaluation(values.frozen(), sweeps, converged, evaluation, tuple(warm_starts), start is not None)


def _from_certified(operator: FixedPolicyOperator, tolerance: Tolerance, progress: bool, start: Values,
                    sweeps: int) -> StationaryEvaluation:
    """Sweeps from the certified ``start`` (near ``V_pi``), one DFA component at a time, as
    :func:`_accelerated` makes them (a warm start where many sweeps are predicted to remain).

    Where they end without one, one more sweep measures the rate ``rho`` of the last two changes:
    the sweeps stopped about ``c rho / (1 - rho)`` below ``V_pi`` (``c`` the last change); where
    that exceeds the tolerance, certified extrapolations (:func:`extrapolate`) close it, and where
    they stop short of a warm start's shift (:func:`warm_start_shift`), :func:`certified_warm_start`
    is built too, seeded at their values, and the sweeps go on from the larger of the two."""
    values, converged, warm_starts = start, True, []
    shift = warm_start_shift(tolerance, operator.base.problem)
    for rows in _components(operator):
        part = operator if rows is None else _ComponentOperator(operator, rows, values)
        run, warm = _accelerated(part, tolerance, progress, start=values if rows is None else None)
        sweeps += run.sweeps + (0 if warm is None else warm.sweeps)
        if warm is not None:
            warm_starts.append(warm)
        elif run.converged and run.final_change > 0.0 and tolerance.max_sweeps - run.sweeps > 2:
            run, more, warm = _close_the_rest(part, run, tolerance, shift, progress)
            sweeps += more
            if warm is not None:
                warm_starts.append(warm)
        values, converged = run.values, converged and run.converged
    return StationaryEvaluation(values.frozen(), sweeps, converged, "accelerated", tuple(warm_starts), True)


def _close_the_rest(part, run, tolerance: Tolerance, shift: float, progress: bool):
    """After sweeps that met the tolerance with budget left: one more sweep for the rate, the
    extrapolations, the sweeps to the tolerance, and the warm start where the extrapolation stopped
    short of its shift; within what is left of the component's ``max_sweeps``.  Returns the last
    run, the sweeps spent and the warm start (or ``None``)."""
    left = tolerance.max_sweeps - run.sweeps  # the component's budget, as _accelerated's
    previous = run.values.copy()
    more = iterate(part, Tolerance(tolerance.tolerance, 1), record=False, start=run.values)
    ahead = extrapolate(part, previous, more.values, more.final_change / run.final_change,
                        target=tolerance.tolerance, max_sweeps=left - 2)
    left -= more.sweeps + ahead.sweeps
    run = iterate(part, Tolerance(tolerance.tolerance, left), record=False, progress=progress, label=_LABEL,
                  start=ahead.values)
    left -= run.sweeps
    spent = more.sweeps + ahead.sweeps + run.sweeps
    if not (ahead.rise > shift and left > 2):
        return run, spent, None
    warm = certified_warm_start(part, Tolerance(tolerance.tolerance, left - 2), start=run.values, progress=progress)
    left -= warm.sweeps
    spent += warm.sweeps
    if warm.values is not None and left >= 1:
        run = iterate(part, Tolerance(tolerance.tolerance, left), record=False, progress=progress, label=_LABEL,
                      start=_larger(run.values, warm.values))
        spent += run.sweeps
    return run, spent, warm


def _accelerated(part, tolerance: Tolerance, progress: bool = False, *, start: Values | None = None):
    """Sweeps of one component from ``start`` (a certified start; default 0), from a certified
    warm start when the rate says it pays."""
    budget = tolerance.max_sweeps
    probe = iterate(part, Tolerance(tolerance.tolerance, min(PROBE_SWEEPS, budget)), record=False,
                    progress=progress, label=_LABEL, start=start)
    if probe.converged or probe.sweeps >= budget:
        return probe, None
    first_change = probe.final_change
    more = iterate(part, Tolerance(tolerance.tolerance, min(RATE_SWEEPS, budget - probe.sweeps)), record=False,
                   start=probe.values)
    done = probe.sweeps + more.sweeps
    if more.converged or done >= budget:
        return _counted(more, done), None
    rate = (more.final_change / first_change) ** (1.0 / more.sweeps) if first_change > 0 else 0.0
    if rate >= 1.0 or tolerance.tolerance <= 0.0:
        remaining = np.inf
    else:
        remaining = np.log(tolerance.tolerance / more.final_change) / np.log(rate)
    start, warm = more.values, None
    if remaining > ACCELERATE_AFTER:
        warm = certified_warm_start(part, tolerance, start=start, progress=progress)
        if warm.values is not None:
            start = _larger(start, warm.values)
    run = iterate(part, Tolerance(tolerance.tolerance, budget - done), record=False, start=start,
                  progress=progress, label=_LABEL)
    return _counted(run, done + run.sweeps), warm


def _seeded(part, tolerance: Tolerance, progress: bool, seed: Values, *, start: Values | None = None):
    """Sweeps of one component from the larger of ``start`` (default: its initial values; a
    certified start) and a certified warm start whose accelerated iteration begins at ``seed``
    (the solve's last iterate, near the policy's values): no probe."""
    warm = certified_warm_start(part, tolerance, start=seed, progress=progress)
    base = part.initial() if start is None else start
    run = iterate(part, tolerance, record=False, start=base if warm.values is None else _larger(base, warm.values),
                  progress=progress, label=_LABEL)
    return run, warm


def _counted(run, sweeps: int):
    run.sweeps = sweeps
    return run


def _larger(a: Values, b: Values) -> Values:
    grid = None if a.grid is None or b.grid is None else np.maximum(a.grid, b.grid)
    waypoint = None if a.waypoint is None or b.waypoint is None else np.maximum(a.waypoint, b.waypoint)
    return Values(grid, waypoint)


def evaluate_policy(problem: SynthesisProblem, policy: StationaryPolicy | TimeVaryingPolicy, *,
                    termination: Termination, evaluation: Evaluation = DEFAULT_EVALUATION,
                    solved: Values | None = None, solve_discount: float = 1.0,
                    unique_start: bool = True) -> tuple[Values, int, bool]:
    """The values of ``policy`` on ``problem``: ``(values, sweeps, converged)``.

    Parameters
    ----------
    problem : SynthesisProblem
    policy : StationaryPolicy or TimeVaryingPolicy
        A stationary policy for an unbounded problem, a time-varying one of the problem's
        horizon (grid layers only) for a bounded one.
    termination : Tolerance or FixedHorizon
        Its synthesis's (:attr:`SolverStats.termination`): the :class:`Tolerance` that stops a
        stationary policy's evaluation; with a horizon it is not read (the evaluation makes the
        horizon's steps).
    evaluation : {"accelerated", "sweeps"}
        How a stationary policy is evaluated (its synthesis's :attr:`SolverStats.evaluation_method`).
    solved, solve_discount : Values, float, optional
        A stationary policy's synthesis's last iterate and discount (:func:`evaluate_stationary`;
        nothing is assumed of them): given where :attr:`SolverStats.evaluation_seeded`, the values
        are those of the synthesis.
    unique_start : bool
        As :func:`evaluate_stationary` (:attr:`SolverStats.unique_fixed_point_start` repeats a
        synthesis).

    Raises
    ------
    InvalidValueError
        A policy of the wrong type or horizon for the problem, a time-varying policy with
        waypoints (not supported), or an unbounded problem without a :class:`Tolerance`.
    """
    with blas_threads():  # the threads of the synthesis, so that the sums round alike
        return _evaluate_policy(problem, policy, termination, evaluation, solved, solve_discount, unique_start)


def _evaluate_policy(problem, policy, termination, evaluation, solved=None,
                     solve_discount=1.0, unique_start=True) -> tuple[Values, int, bool]:
    operator = ProductOperator(problem)
    if problem.horizon is None:
        if not isinstance(policy, StationaryPolicy):
            raise InvalidValueError("an unbounded problem is evaluated with a stationary policy")
        out = evaluate_stationary(operator.fixed(policy.decisions), check_tolerance(termination), evaluation=evaluation,
                                  solved=solved, solve_discount=solve_discount, unique_start=unique_start)
        return out.values, out.sweeps, out.converged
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

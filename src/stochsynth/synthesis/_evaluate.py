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

from .._numerics import UNIT_ROUNDOFF
from .._options import DEFAULT_EVALUATION, EVALUATIONS, Evaluation
from .._threads import blas_threads
from ..errors import InvalidValueError
from ._anderson import anderson_fixed_point
from ._fixed_point import iterate
from ._operator import FixedPolicyOperator, ProductOperator, Values
from ._policy import StationaryPolicy, TimeVaryingPolicy
from ._problem import SynthesisProblem
from ._termination import Termination, Tolerance, check_tolerance

__all__ = ["StationaryEvaluation", "WarmStart", "certified_warm_start", "evaluate_policy", "evaluate_stationary"]

#: Differences kept by the Anderson window of the accelerated evaluation (at most).
ANDERSON_MEMORY = 24
#: Bytes the window may take (two arrays of differences); a large problem keeps fewer.
ANDERSON_WINDOW_BYTES = 512 * 2**20
#: Residual ``max |gamma T_pi(V) - V|`` at which the accelerated fixed point stops.
ANDERSON_RESIDUAL = 1e-13
#: Least absolute slack for the rounding of one computed value of ``T_pi`` in the certificate
#: (:func:`rounding_slack` raises it for kernels with long rows).
ROUNDING_SLACK = 1e-13
#: Sweeps from 0 before the accelerated evaluation decides whether a warm start pays (then a few
#: more measure the rate); a warm start is built when more than ``ACCELERATE_AFTER`` sweeps
#: are predicted to remain.
PROBE_SWEEPS, RATE_SWEEPS, ACCELERATE_AFTER = 20, 5, 40
_LABEL = "policy evaluation"


def anderson_memory(n_values: int) -> int:
    """Differences the window keeps for ``n_values`` live values: ``ANDERSON_MEMORY`` or fewer
    (at least 2) so that the two arrays of differences fit ``ANDERSON_WINDOW_BYTES``.

    Parameters
    ----------
    n_values : int
    """
    return int(min(ANDERSON_MEMORY, max(2, ANDERSON_WINDOW_BYTES // (16 * max(int(n_values), 1)))))


def evaluation_window_bytes(n_values: int) -> int:
    """Bytes of the accelerated evaluation's window for ``n_values`` live values.

    Parameters
    ----------
    n_values : int
    """
    return 16 * anderson_memory(n_values) * int(n_values)


def rounding_slack(problem: SynthesisProblem | None) -> float:
    """A bound on the rounding of one computed value of ``T_pi`` (values in [0, 1]).

    ``max(ROUNDING_SLACK, 2 (terms + 8) u)`` with ``terms`` the products the grid kernel sums for
    one value (``TransitionKernel.summed_terms``: ``sum`` over the axes for the separable tensor
    and Kronecker kernels, ``prod(2 L_i + 1)`` for a window per row) and ``u`` the unit
    round-off; a waypoint edge multiplies one value by its probability.

    Parameters
    ----------
    problem : SynthesisProblem or None
    """
    if problem is None or problem.grid is None:
        return ROUNDING_SLACK
    terms = float(problem.grid.abstraction.kernel_impl.summed_terms)
    return max(ROUNDING_SLACK, 2.0 * (terms + 8.0) * UNIT_ROUNDOFF)


def warm_start_discount(tolerance: float) -> float:
    """``gamma`` of the warm start: ``1 - max(tolerance / 10, 1e-9)``.

    The warm start is lowered by about ``2e-13 / (1 - gamma)`` (the certificate's shift) and
    lies below the discounted value, so ``1 - gamma`` balances the two against ``tolerance``.

    Parameters
    ----------
    tolerance : float
    """
    return 1.0 - max(float(tolerance) / 10.0, 1e-9)


@dataclass(frozen=True)
class WarmStart:
    """What :func:`certified_warm_start` found.

    Attributes
    ----------
    values : Values or None
        ``W`` with ``W <= gamma T_pi(W)`` (checked), hence ``W <= V_pi``; ``None`` when the check
        failed (the evaluation then starts from 0).
    sweeps : int
        Applications of ``T_pi`` (the accelerated iteration and the check).
    discount : float
        ``gamma``.
    shift : float
        How far the accelerated fixed point was lowered to pass the check.
    residual : float
        ``max |gamma T_pi(V) - V|`` of the accelerated fixed point.
    """

    values: Values | None
    sweeps: int
    discount: float
    shift: float
    residual: float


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
    """

    values: Values
    sweeps: int
    converged: bool
    method: str
    warm_starts: tuple[WarmStart, ...]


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


class _Flat:
    """The live values of a problem as one vector (grid layers, then waypoints)."""

    def __init__(self, operator):
        self.operator = operator
        self.template = operator.initial()
        self.live = operator.live
        g, w = self.template.grid, self.template.waypoint
        self.n_grid = 0 if g is None else g.shape[0] * self.live.size * g.shape[2]
        self.n_waypoint = 0 if w is None else self.live.size * w.shape[1]

    @property
    def size(self) -> int:
        return self.n_grid + self.n_waypoint

    def vector(self, values: Values) -> np.ndarray:
        parts = []
        if values.grid is not None:
            parts.append(values.grid[:, self.live, :].ravel())
        if values.waypoint is not None:
            parts.append(values.waypoint[self.live].ravel())
        return np.concatenate(parts) if len(parts) > 1 else parts[0].copy()

    def values(self, x: np.ndarray) -> Values:
        g, w = self.template.grid, self.template.waypoint
        grid = waypoint = None
        if g is not None:
            grid = g.copy()
            grid[:, self.live, :] = x[:self.n_grid].reshape(g.shape[0], self.live.size, g.shape[2])
        if w is not None:
            waypoint = w.copy()
            waypoint[self.live] = x[self.n_grid:].reshape(self.live.size, w.shape[1])
        return Values(grid, waypoint)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """``T_pi`` of the live values ``x``, as a vector."""
        values = self.values(x)
        g_new, w_new, _ = self.operator.sweep(values, values.waypoint, None)
        parts = []
        if g_new is not None:
            parts.append(g_new.ravel())
        if w_new is not None:
            parts.append(np.asarray(w_new)[self.live].ravel())
        return np.concatenate(parts) if len(parts) > 1 else parts[0].copy()


def certified_warm_start(operator, tolerance: Tolerance, *, start: Values | None = None) -> WarmStart:
    """A start ``W <= V_pi`` with ``W <= T_pi(W)`` for the sweeps of a stationary policy.

    ``V``: the Anderson-accelerated fixed point of ``gamma T_pi`` (``gamma`` of
    :func:`warm_start_discount`); ``W = max(V - c, 0)`` with ``c = (max(V - gamma T_pi(V))^+ +
    2 s) / (1 - gamma)``, ``s`` the rounding slack, checked: ``W <= gamma T_pi(W) - s`` where
    ``W > 0``.  Then ``W`` lies below the fixed point of the contraction ``gamma T_pi``, which lies
    below ``V_pi`` (docs/theory/synthesis.md section 7).

    Parameters
    ----------
    operator : FixedPolicyOperator or a component of one
        The values it holds outside its own live states are those the start is built on.
    tolerance : Tolerance
        Its tolerance sets ``gamma``; its ``max_sweeps`` bounds the accelerated iteration.
    start : Values, optional
        Where the accelerated iteration starts (default 0); nothing is assumed of it.
    """
    flat = _Flat(operator)
    gamma = warm_start_discount(tolerance.tolerance)
    if flat.size == 0:
        return WarmStart(flat.template, 0, gamma, 0.0, 0.0)

    def F(x):
        return gamma * flat.apply(x)

    x0 = np.zeros(flat.size) if start is None else flat.vector(start)
    run = anderson_fixed_point(F, x0, memory=anderson_memory(flat.size),
                               residual_target=ANDERSON_RESIDUAL,
                               max_evaluations=tolerance.max_sweeps)
    W, shift = lowered_sub_solution(F, run.x, run.fx, gamma, slack=rounding_slack(_problem_of(operator)))
    return WarmStart(None if W is None else flat.values(W), run.evaluations + 1, gamma, shift, run.residual)


def lowered_sub_solution(F, x: np.ndarray, fx: np.ndarray, gamma: float, *,
                         slack: float = ROUNDING_SLACK) -> tuple[np.ndarray | None, float]:
    """``W = max(x - c, 0)`` with ``W <= F(W)`` checked, for ``F = gamma T`` (``T`` monotone, ``T(V - c)
    >= T(V) - c``, values in [0, 1]); ``(None, c)`` when the check fails.

    ``c = (max(e, ANDERSON_RESIDUAL) + 2 s) / (1 - gamma)`` with ``e = max(x - fx)^+`` and ``s``
    the rounding slack; the check asks ``W <= F(W) - s`` wherever ``W > 0``.  A converged
    candidate has ``e <= ANDERSON_RESIDUAL``, so ``c`` does not depend on the last bits of ``F``
    (which change with the BLAS threads): the values are reproducible.  One evaluation of ``F``.

    Parameters
    ----------
    F : callable
    x, fx : ndarray
        A candidate and ``F(x)``.
    gamma : float
        ``< 1``.
    slack : float
        ``s``, a bound on the rounding of one computed value of ``F``.
    """
    excess = max(ANDERSON_RESIDUAL, float(np.max(x - fx, initial=0.0)))
    shift = (excess + 2.0 * slack) / (1.0 - gamma)
    W = np.maximum(x - shift, 0.0)
    return (W if is_sub_solution(F, W, slack=slack) else None), shift


def is_sub_solution(F, W: np.ndarray, *, slack: float = ROUNDING_SLACK) -> bool:
    """``W <= F(W) - s`` wherever ``W > 0`` (``s = slack``): then ``W`` lies below the fixed point
    of the contraction ``F`` (one evaluation of ``F``).

    Parameters
    ----------
    F : callable
    W : ndarray
    slack : float
    """
    FW = F(W)
    positive = W > 0.0
    return bool(np.all(W[positive] <= FW[positive] - slack))


def _problem_of(operator) -> SynthesisProblem | None:
    base = getattr(operator, "base", None)
    return None if base is None else base.problem


def evaluate_stationary(operator: FixedPolicyOperator, tolerance: Tolerance, *,
                        evaluation: Evaluation = DEFAULT_EVALUATION, progress: bool = False) -> StationaryEvaluation:
    """The certified values of a stationary policy: sweeps of ``T_pi`` until a change ``<= tolerance``.

    With ``"accelerated"``, per DFA component: :data:`PROBE_SWEEPS` sweeps from 0, a few more
    that measure their rate, and when more than :data:`ACCELERATE_AFTER` are predicted to remain,
    the sweeps go on from the larger of the last sweep and :func:`certified_warm_start` (both lie
    below their image and below ``V_pi``, so their maximum does).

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
    """
    if evaluation not in EVALUATIONS:
        raise InvalidValueError(f"evaluation must be one of {EVALUATIONS}, got {evaluation!r}")
    if evaluation == "sweeps":
        run = iterate(operator, tolerance, record=False, progress=progress, label=_LABEL)
        return StationaryEvaluation(run.values.frozen(), run.sweeps, run.converged, evaluation, ())
    values = operator.initial()
    sweeps, converged, warm_starts = 0, True, []
    for rows in _components(operator):
        part = operator if rows is None else _ComponentOperator(operator, rows, values)
        run, warm = _accelerated(part, tolerance, progress)
        if warm is not None:
            warm_starts.append(warm)
            sweeps += warm.sweeps
        values, sweeps, converged = run.values, sweeps + run.sweeps, converged and run.converged
    return StationaryEvaluation(values.frozen(), sweeps, converged, evaluation, tuple(warm_starts))


def _accelerated(part, tolerance: Tolerance, progress: bool = False):
    """Sweeps of one component from 0, from a certified warm start when the rate says it pays."""
    budget = tolerance.max_sweeps
    probe = iterate(part, Tolerance(tolerance.tolerance, min(PROBE_SWEEPS, budget)), record=False,
                    progress=progress, label=_LABEL)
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
        warm = certified_warm_start(part, tolerance, start=start)
        if warm.values is not None:
            start = _larger(start, warm.values)
    run = iterate(part, Tolerance(tolerance.tolerance, budget - done), record=False, start=start,
                  progress=progress, label=_LABEL)
    return _counted(run, done + run.sweeps), warm


def _counted(run, sweeps: int):
    run.sweeps = sweeps
    return run


def _larger(a: Values, b: Values) -> Values:
    grid = None if a.grid is None or b.grid is None else np.maximum(a.grid, b.grid)
    waypoint = None if a.waypoint is None or b.waypoint is None else np.maximum(a.waypoint, b.waypoint)
    return Values(grid, waypoint)


def evaluate_policy(problem: SynthesisProblem, policy: StationaryPolicy | TimeVaryingPolicy, *,
                    termination: Termination,
                    evaluation: Evaluation = DEFAULT_EVALUATION) -> tuple[Values, int, bool]:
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

    Raises
    ------
    InvalidValueError
        A policy of the wrong type or horizon for the problem, a time-varying policy with
        waypoints (not supported), or an unbounded problem without a :class:`Tolerance`.
    """
    with blas_threads():  # the threads of the synthesis, so that the sums round alike
        return _evaluate_policy(problem, policy, termination, evaluation)


def _evaluate_policy(problem, policy, termination, evaluation) -> tuple[Values, int, bool]:
    operator = ProductOperator(problem)
    if problem.horizon is None:
        if not isinstance(policy, StationaryPolicy):
            raise InvalidValueError("an unbounded problem is evaluated with a stationary policy")
        out = evaluate_stationary(operator.fixed(policy.decisions), check_tolerance(termination), evaluation=evaluation)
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

"""``synthesize``: run the fixed-point loop on a problem, record the policy, certify it."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .._memory import SynthesisSizes, check_memory, estimate_synthesis_bytes
from .._options import (
    DEFAULT_EVALUATION,
    DEFAULT_SWITCHING,
    DELTA0_POLICY_DISCOUNT,
    EVALUATIONS,
    SWITCHINGS,
    Evaluation,
    Switching,
)
from .._progress import wants_progress
from .._threads import blas_threads
from ..errors import InvalidValueError
from ._certification import Certification
from ._evaluate import _evaluate_policy, evaluate_stationary
from ._fixed_point import FixedPointRun, iterate
from ._layers import GridLayers
from ._operator import ProductOperator, Values
from ._policy import StationaryPolicy, TimeVaryingPolicy
from ._problem import SynthesisProblem
from ._result import SolverStats, SynthesisResult
from ._termination import FixedHorizon, Tolerance, check_tolerance
from ._warm_start import evaluation_window_bytes

if TYPE_CHECKING:
    from ..abstraction import GridAbstraction

__all__ = ["default_discount", "synthesize"]


def estimate_problem_bytes(problem: SynthesisProblem) -> int:
    """Bytes :func:`synthesize` allocates for the grid part of ``problem`` (0 without grid layers).

    Parameters
    ----------
    problem : SynthesisProblem
    """
    if problem.grid is None:
        return 0
    ab = problem.grid.abstraction
    live = problem.dfa.live_indices
    batch = problem.states_per_sweep
    window = 0 if problem.horizon is not None else evaluation_window_bytes(problem.grid.n_layers * int(live.size)
                                                                             * ab.grid.n_cells)
    robust = problem.grid.robust  # its own peak of one sweep, beside the exact kernel's arrays
    sizes = SynthesisSizes(ab.grid.n_cells, ab.inputs.n_inputs, problem.grid.n_layers, problem.dfa.n_states,
                           n_live=int(live.size), batch=max(batch, 1))
    total = estimate_synthesis_bytes(
        sizes, kernel="exact" if robust else ab.kernel, blurred_shape=ab.blurred_shape, horizon=problem.horizon,
        expectation_bytes=None if robust else ab.max_expectation_bytes(max(batch, 1)), evaluation_bytes=window,
    )
    return total + (int(ab.max_expectation_bytes(max(batch, 1)) or 0) if robust else 0)


def _check_memory(problem: SynthesisProblem) -> None:
    """Stop with :class:`MemoryBudgetError` before allocating when the grid part cannot fit."""
    if problem.grid is None:
        return
    n_cells, n_states = problem.grid.grid.n_cells, problem.dfa.n_states
    check_memory(estimate_problem_bytes(problem),
                 what=f"synthesize on {n_cells} cells x {n_states} DFA states x {problem.grid.n_layers} layer(s)")


def _surrogate_layers(problem: SynthesisProblem, layers: GridLayers, surrogate: GridAbstraction,
                      tol: Tolerance) -> np.ndarray:
    """Alg. 2: the layer switches of optimal switching on ``surrogate``, mapped to the fine grid."""
    coarse = GridLayers(surrogate, eps=layers.eps, delta=layers.delta, D=layers.D, K=layers.K)
    coarse_problem = SynthesisProblem(problem.system, problem.dfa, problem.regions, grid=coarse)
    result = _solve(coarse_problem, "optimal", None, tol, False, False, evaluation="sweeps")
    policy = result.policy
    assert isinstance(policy, StationaryPolicy)  # the coarse problem has no horizon
    nearest = surrogate.grid.nearest_cell(layers.grid.centers())
    chosen = np.asarray(policy.decisions.grid_layer)[:, :, nearest]
    return chosen[:, problem.dfa.live_indices, :].astype(np.int64)


def _gap(fixed: Values, certified: Values, live: np.ndarray) -> float:
    gaps = [0.0]
    if fixed.grid is not None:
        assert certified.grid is not None  # both are values of the same problem
        gaps.append(float(np.max(fixed.grid[:, live] - certified.grid[:, live], initial=0.0)))
    if fixed.waypoint is not None:
        assert certified.waypoint is not None
        gaps.append(float(np.max(fixed.waypoint[live] - certified.waypoint[live], initial=0.0)))
    return max(gaps)


def synthesize(
    problem: SynthesisProblem,
    *,
    switching: Switching = DEFAULT_SWITCHING,
    surrogate: GridAbstraction | None = None,
    termination: Tolerance = Tolerance(),
    evaluate_policy: bool = True,
    progress: bool | None = None,
    discount: float | None = None,
    evaluation: Evaluation = DEFAULT_EVALUATION,
) -> SynthesisResult:
    """Robust value iteration on a problem's layers (eq:Tmu-epsdel, eq:Bel_PRM, eq:overallBell).

    With ``problem.horizon = N`` exactly ``N`` sweeps are made on one step clock and the
    time-varying policy attains the values.  Without a horizon the loop runs until the
    sup-norm change of a sweep is ``<= termination.tolerance`` (or ``termination.max_sweeps``
    sweeps); the greedy stationary policy is then evaluated by its own operator from 0, and that
    evaluation is the certified bound (undiscounted reachability does not guarantee that a
    greedy policy attains the fixed point: staying in a layer with ``delta_ii = 0`` is free, so
    it may circle).

    Parameters
    ----------
    problem : SynthesisProblem
    switching : {"optimal", "surrogate"}
        Layer switching: maximise over the next layer every sweep, or (Alg. 2) fix the switches
        to those of optimal switching on ``surrogate``, mapped by the nearest surrogate cell.
    surrogate : GridAbstraction, optional
        A coarse abstraction of the same system and box; required for ``"surrogate"``.
    termination : Tolerance
        Stopping rule of the unbounded iteration and of the policy evaluation: their tolerance
        and the largest number of sweeps of either loop (default ``Tolerance()``: 1e-6, 1000
        sweeps).  With a horizon the loop makes exactly ``problem.horizon`` sweeps, and the
        tolerance only stops the unbounded solve on ``surrogate``; a :class:`FixedHorizon` is
        refused (the horizon is the problem's).
    evaluate_policy : bool
        Evaluate the stored stationary policy.  When False the fixed point is reported and the
        result says it is not certified.
    progress : bool, optional
        A progress bar on stderr; default: when stderr is a terminal.
    discount : float, optional
        Unbounded problems: the discount in ``(0, 1]`` of the value iteration that chooses the
        stationary policy (it then prefers an early success); the bound is the policy's
        undiscounted evaluation.  Default :func:`default_discount` (0.99999 with a reach
        relation, whose delta = 0 otherwise leaves the greedy policy no reason to hurry; else 1).
        Ignored with a horizon.
    evaluation : {"accelerated", "sweeps"}
        Unbounded problems: the sweeps of the stored policy's evaluation start from a certified
        warm start (an Anderson-accelerated discounted fixed point lowered until it lies below
        its own image; docs/theory/synthesis.md section 7), or from 0.  Both stop when a sweep
        changes no value by more than the tolerance; every iterate of either is a lower bound.

    Returns
    -------
    SynthesisResult
    """
    if not isinstance(problem, SynthesisProblem):
        raise InvalidValueError(
            f"synthesize needs a SynthesisProblem, got {type(problem).__name__}; build one with "
            "SynthesisProblem(system, dfa, regions, grid=GridLayers(abstraction, similarity))"
        )
    if switching not in SWITCHINGS:
        raise InvalidValueError(f"switching must be one of {SWITCHINGS}, got {switching!r}")
    if evaluation not in EVALUATIONS:
        raise InvalidValueError(f"evaluation must be one of {EVALUATIONS}, got {evaluation!r}")
    tol = check_tolerance(termination)
    bar = wants_progress(progress)
    gamma = _check_discount(default_discount(problem) if discount is None else discount)
    with blas_threads():
        return _solve(problem, switching, surrogate, tol, evaluate_policy, bar, gamma, evaluation=evaluation)


def default_discount(problem: SynthesisProblem) -> float:
    """The discount that chooses the policy of ``problem`` when none is given.

    :data:`~stochsynth._options.DELTA0_POLICY_DISCOUNT` for an unbounded problem whose grid layer
    has a reach relation (delta = 0), else 1.

    Parameters
    ----------
    problem : SynthesisProblem
    """
    delta0 = problem.grid is not None and (problem.grid.reach is not None or problem.grid.robust)
    return DELTA0_POLICY_DISCOUNT if problem.horizon is None and delta0 else 1.0


def _check_discount(discount) -> float:
    gamma = float(discount)
    if not 0.0 < gamma <= 1.0:
        raise InvalidValueError(f"discount must lie in (0, 1], got {discount!r}")
    return gamma


@dataclass(frozen=True)
class _Settings:
    """How :func:`_solve` iterates and evaluates: the unbounded loop's stopping rule, the discount of
    its sweeps (1 with a horizon), the bar, and whether and how a stationary policy is evaluated."""

    tol: Tolerance
    discount: float
    progress: bool
    evaluate_policy: bool
    evaluation: Evaluation


@dataclass(frozen=True)
class _Iterated:
    """The optimal sweeps of a problem: their operator, their run and its values frozen (the fixed point)."""

    operator: ProductOperator
    run: FixedPointRun
    fixed_point: Values


@dataclass(frozen=True)
class _Certified:
    """The values reported for a policy, their certification, and how they were evaluated (none: 0 sweeps)."""

    values: Values
    certification: Certification
    sweeps: int = 0
    converged: bool | None = None
    gap: float | None = None
    method: str | None = None
    seeded: bool = False


@contextmanager
def _timed(timings: dict[str, float], phase: str) -> Iterator[None]:
    """Record the seconds of the ``with`` block as ``timings[phase]``."""
    t0 = time.perf_counter()
    yield
    timings[phase] = time.perf_counter() - t0


def _surrogate_switches(problem: SynthesisProblem, switching: str, surrogate: GridAbstraction | None,
                        tol: Tolerance, timings: dict[str, float]) -> np.ndarray | None:
    """The layer switches fixed by surrogate switching (Alg. 2), or ``None`` for optimal switching."""
    if switching != "surrogate":
        return None
    if problem.grid is None or surrogate is None:
        raise InvalidValueError("switching='surrogate' needs grid layers and a surrogate abstraction (surrogate=...)")
    with _timed(timings, "surrogate"):
        return _surrogate_layers(problem, problem.grid, surrogate, tol)


def _switching_used(problem: SynthesisProblem, switching: str) -> str:
    """The switching the result reports: ``"none"`` without grid layers, ``"single"`` with one layer."""
    nr = 0 if problem.grid is None else problem.grid.n_layers
    return "none" if nr == 0 else ("single" if nr == 1 else switching)


def _time_varying_policy(iterated: _Iterated, horizon: int) -> TimeVaryingPolicy:
    """The recorded decisions of every step; after the horizon, those with one step to go."""
    run = iterated.run
    if horizon == 0:
        operator = iterated.operator
        after = operator.greedy(operator.initial())
    else:
        assert run.by_step is not None  # iterate(record=True) stacks the decisions of every step
        after = run.by_step._map(lambda a: a[-1])
    return TimeVaryingPolicy(run.by_step if run.by_step is not None else after._map(lambda a: a[None][:0]),
                             horizon, after)


def _time_varying_evaluation(problem: SynthesisProblem, policy: TimeVaryingPolicy, fixed_point: Values,
                             settings: _Settings, timings: dict[str, float]) -> _Certified:
    """The fixed point, which the time-varying policy attains; on a robust abstraction its own evaluation."""
    if not (settings.evaluate_policy and policy.horizon > 0 and problem.grid is not None and problem.grid.robust):
        return _Certified(fixed_point, problem.certification)
    # a robust abstraction's policy operator reads small reach boxes tighter than its sweeps
    with _timed(timings, "policy_evaluation"):
        evaluated, sweeps, converged = _evaluate_policy(problem, policy, settings.tol, "sweeps")
        values = evaluated.frozen()
    return _Certified(values, problem.certification, sweeps, converged, None, "sweeps")


def _stationary_policy_and_evaluation(problem: SynthesisProblem, iterated: _Iterated, settings: _Settings,
                                      timings: dict[str, float]) -> tuple[StationaryPolicy, _Certified]:
    """The greedy decisions of the last sweep, and the values of their own evaluation (the certified
    bound); not evaluated, the fixed point, which is then not certified."""
    run, operator = iterated.run, iterated.operator
    assert run.decisions is not None  # iterate(record=True) records the final greedy decisions
    policy = StationaryPolicy(run.decisions)
    if not settings.evaluate_policy:
        return policy, _Certified(iterated.fixed_point, problem.certification.extended(
            "the stored stationary policy was not evaluated (evaluate_policy=False): the values "
            "are the fixed point, which the greedy policy need not attain"
        ))
    with _timed(timings, "policy_evaluation"):
        evaluated = evaluate_stationary(operator.fixed(run.decisions), settings.tol, evaluation=settings.evaluation,
                                        progress=settings.progress, solved=run.values, solve_discount=settings.discount)
    # a discounted fixed point is no optimum: the gap would mean nothing
    gap = _gap(iterated.fixed_point, evaluated.values, operator.live) if settings.discount == 1.0 else None
    return policy, _Certified(evaluated.values, problem.certification, evaluated.sweeps, evaluated.converged, gap,
                              evaluated.method, evaluated.method == "accelerated")


def _solve(problem: SynthesisProblem, switching: str, surrogate: GridAbstraction | None, tol: Tolerance,
           evaluate_policy: bool, progress: bool, discount: float = 1.0, *,
           evaluation: Evaluation = DEFAULT_EVALUATION) -> SynthesisResult:
    """:func:`synthesize` on checked arguments: switches, operator, sweeps, policy, its values, stats."""
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    _check_memory(problem)
    fixed_layer = _surrogate_switches(problem, switching, surrogate, tol, timings)
    with _timed(timings, "labelling"):
        operator = ProductOperator(problem, fixed_layer=fixed_layer)
    termination = tol if problem.horizon is None else FixedHorizon(problem.horizon)
    settings = _Settings(tol, discount if problem.horizon is None else 1.0, progress, evaluate_policy, evaluation)
    with _timed(timings, "sweeps"):
        run = iterate(operator, termination, record=True, progress=progress, discount=settings.discount)
    iterated = _Iterated(operator, run, run.values.frozen())

    policy: StationaryPolicy | TimeVaryingPolicy
    if problem.horizon is not None:
        policy = _time_varying_policy(iterated, problem.horizon)
        certified = _time_varying_evaluation(problem, policy, iterated.fixed_point, settings, timings)
    else:
        policy, certified = _stationary_policy_and_evaluation(problem, iterated, settings, timings)
    timings["total"] = time.perf_counter() - t_start
    stats = SolverStats(termination, run.sweeps, run.converged, run.final_change, certified.sweeps,
                        certified.converged, certified.gap, dict(timings), settings.discount, certified.method,
                        certified.seeded, certified.seeded)
    return SynthesisResult(problem, policy, certified.values, iterated.fixed_point, stats, certified.certification,
                           _switching_used(problem, switching), operator.switches)

"""Vectorised Monte-Carlo simulation of a refined controller on the real model.

Every run starts at ``x0`` and evolves by ``x+ = A x + B u + Bw w`` with ``w ~ N(0, I)`` drawn
here; the controller chooses ``u`` and tracks the DFA on the true output.  The loop is over time
steps only; all runs advance together (runs that reached an accepting or trap DFA state are
masked out when ``stop_when_decided``).

The controller follows :class:`ClosedLoopController` (implemented by
:class:`stochsynth.controller.RefinedController`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from scipy.special import betaincinv, ndtri

from .._options import DEFAULT_INTERVAL, IntervalMethod
from .._threads import blas_threads
from .._validation import require_finite
from ..errors import InvalidValueError, ShapeError

if TYPE_CHECKING:
    from ..spec import DFA
    from ..synthesis import Certification

__all__ = ["ClosedLoopController", "SimulationResult", "simulate", "wilson_interval", "clopper_pearson_interval"]


class ClosedLoopController(Protocol):
    """What :func:`simulate` needs from a controller.

    ``start`` returns a state with ``q`` (DFA state per run, ``qbar0``), ``bound`` (the bound per
    run), ``violations`` and ``first_violation``; ``observe`` updates ``state.q``.  A protocol:
    it is not instantiated itself.

    Parameters
    ----------
    *args, **kwargs
        None: the implementations define their own constructors.

    Attributes
    ----------
    dfa : DFA
        The automaton whose ``accepting_mask`` and ``trap_mask`` decide the runs.
    certification : Certification, optional
        Whether the bound of ``start`` is certified; a controller without it has its bound
        reported as not certified.
    """

    dfa: DFA

    def start(self, x0: np.ndarray, *, rng: np.random.Generator) -> Any:
        """Memory for runs starting at ``x0`` ``(runs, n)``.

        Parameters
        ----------
        x0 : ndarray, shape (runs, n)
            Initial states.
        rng : numpy.random.Generator
        """
        ...

    def control(self, state: Any, idx: np.ndarray, t: int, x: np.ndarray) -> np.ndarray:
        """Inputs ``(len(idx), m)`` for the runs ``idx`` at time ``t``.

        Parameters
        ----------
        state
            The memory returned by :meth:`start`.
        idx : ndarray of int
            The runs still simulated.
        t : int
            Time step.
        x : ndarray, shape (len(idx), n)
            Their states.
        """
        ...

    def observe(self, state: Any, idx: np.ndarray, t: int, x: np.ndarray, u: np.ndarray,
                x_next: np.ndarray, *, rng: np.random.Generator) -> None:
        """Update the memory after the step.

        Parameters
        ----------
        state
            The memory returned by :meth:`start`.
        idx : ndarray of int
            The runs that made the step.
        t : int
            Time of the step.
        x, u, x_next : ndarray
            States, inputs and successor states of the runs.
        rng : numpy.random.Generator
        """
        ...

    def diagnostics(self, state: Any) -> dict:
        """Counters copied into :attr:`SimulationResult.diagnostics` (optional).

        Parameters
        ----------
        state
            The memory returned by :meth:`start`.
        """
        ...


def _check_level(level: float) -> float:
    level = float(level)
    if not 0.0 < level < 1.0:
        raise InvalidValueError(f"confidence level must lie in (0, 1), got {level}")
    return level


def _check_interval_arguments(successes: int, trials: int, level: float) -> float:
    level = _check_level(level)
    if trials <= 0:
        raise InvalidValueError(f"trials must be positive, got {trials}")
    if not 0 <= successes <= trials:
        raise InvalidValueError(f"successes must lie in 0..{trials}, got {successes}")
    return level


def wilson_interval(successes: int, trials: int, *, level: float = 0.99) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion.

    Parameters
    ----------
    successes, trials : int
    level : float
        Two-sided confidence level.

    Returns
    -------
    (lower, upper) : tuple of float
    """
    level = _check_interval_arguments(successes, trials, level)
    z = float(ndtri(0.5 + level / 2.0))
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z / denom * np.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials))
    return max(0.0, centre - half), min(1.0, centre + half)


def clopper_pearson_interval(successes: int, trials: int, *, level: float = 0.99) -> tuple[float, float]:
    """Exact (Clopper–Pearson) interval for a binomial proportion, via beta quantiles.

    Parameters
    ----------
    successes, trials : int
    level : float
        Two-sided confidence level.

    Returns
    -------
    (lower, upper) : tuple of float
    """
    level = _check_interval_arguments(successes, trials, level)
    alpha = 1.0 - level
    k, n = int(successes), int(trials)
    lower = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, alpha / 2))
    upper = 1.0 if k == n else float(betaincinv(k + 1, n - k, 1 - alpha / 2))
    return lower, upper


_INTERVALS = {"wilson": wilson_interval, "clopper-pearson": clopper_pearson_interval}


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Outcome of :func:`simulate`, one entry per run.

    Attributes
    ----------
    satisfied : ndarray of bool, shape (runs,)
        The DFA reached an accepting state within ``horizon`` steps.
    accept_step : ndarray of int, shape (runs,)
        First time ``t`` with an accepting DFA state (0: ``qbar0`` already accepting), -1 if never.
    trapped : ndarray of bool, shape (runs,)
        The DFA reached a trap state (the specification can no longer be satisfied).
    violations : ndarray of int, shape (runs,)
        Steps at which the controller lost the simulation relation (see the controller).
    first_violation : ndarray of int, shape (runs,)
        Time of the first violation (the state index ``t + 1`` of the step), -1 if none.
    trajectories : ndarray or None, shape (runs, horizon + 1, n)
        States; NaN after a run stopped (``stop_when_decided``).
    horizon : int
    steps_run : int
        Time steps actually simulated (fewer than ``horizon`` when every run was decided).
    bound : float or None
        Lower bound reported by the controller at ``x0`` (``None`` when unknown or when runs
        started from different bounds; then see ``diagnostics['bound_per_run']``).  It is
        certified only when :attr:`bound_certified` is True.
    elapsed : float
        Wall-clock seconds of the simulation.
    diagnostics : dict
        Controller statistics (per-switch transition and violation counts, coupling rate, ...).
    certification : Certification or None
        The controller's certification of ``bound`` (``None``: the controller reports none).
    """

    satisfied: np.ndarray
    accept_step: np.ndarray
    trapped: np.ndarray
    violations: np.ndarray
    first_violation: np.ndarray
    trajectories: np.ndarray | None
    horizon: int
    steps_run: int
    bound: float | None
    elapsed: float
    diagnostics: dict = field(default_factory=dict)
    certification: Certification | None = None

    @property
    def satisfied_in_relation(self) -> np.ndarray:
        """Runs that satisfied the specification with no relation loss at or before their decision.

        The event a certified bound is about: its dynamic programme counts the loss of the
        relation (for a delta = 0 relation, the abstract state leaving the grid; for Lemma A.1's,
        also a failed coupling) as failure, while :attr:`satisfied` also counts runs that lost it
        and still satisfied the formula, e.g. by leaving the grid and coming back.
        """
        decided = np.where(self.accept_step >= 0, self.accept_step, np.iinfo(np.int64).max)
        kept = (self.first_violation < 0) | (self.first_violation > decided)
        return self.satisfied & kept

    def interval_in_relation(self, *, level: float = 0.99, method: IntervalMethod = DEFAULT_INTERVAL):
        """Confidence interval of the rate of :attr:`satisfied_in_relation`.

        Parameters
        ----------
        level : float
        method : {"clopper-pearson", "wilson"}
        """
        return _interval(int(np.count_nonzero(self.satisfied_in_relation)), self.runs, level, method)

    @property
    def bound_certified(self) -> bool:
        """Whether :attr:`bound` is a certified lower bound (the controller says so)."""
        return self.certification is not None and self.certification.certified

    @property
    def runs(self) -> int:
        """Number of runs."""
        return int(self.satisfied.shape[0])

    @property
    def successes(self) -> int:
        """Number of satisfying runs."""
        return int(np.count_nonzero(self.satisfied))

    @property
    def rate(self) -> float:
        """Empirical satisfaction probability."""
        return self.successes / self.runs

    @property
    def undecided(self) -> int:
        """Runs that reached neither an accepting nor a trap state."""
        return int(np.count_nonzero(~self.satisfied & ~self.trapped))

    @property
    def violation_rate(self) -> float:
        """Fraction of runs with at least one relation violation."""
        return float(np.count_nonzero(self.violations > 0)) / self.runs

    def rate_within(self, steps: int) -> float:
        """Fraction of runs accepted within ``steps`` steps (``0 <= accept_step <= steps``).

        Parameters
        ----------
        steps : int
            Number of time steps.
        """
        return self._successes_within(steps) / self.runs

    def _successes_within(self, steps: int) -> int:
        return int(np.count_nonzero((self.accept_step >= 0) & (self.accept_step <= steps)))

    def interval(self, *, level: float = 0.99, method: IntervalMethod = DEFAULT_INTERVAL, steps: int | None = None):
        """Two-sided confidence interval of the satisfaction probability.

        Parameters
        ----------
        level : float
            Confidence level, e.g. 0.99.
        method : {"clopper-pearson", "wilson"}
        steps : int, optional
            Count successes within ``steps`` steps only (default: the whole horizon).

        Returns
        -------
        (lower, upper) : tuple of float
        """
        k = self.successes if steps is None else self._successes_within(steps)
        return _interval(k, self.runs, level, method)

    def summary(self, *, level: float = 0.99) -> str:
        """A few lines: runs, satisfied with the Clopper-Pearson interval, violations, the bound.

        Parameters
        ----------
        level : float
            Confidence level of the interval.
        """
        lo, hi = self.interval(level=level)
        lines = [
            f"Monte-Carlo: {self.runs} runs, horizon {self.horizon} ({self.steps_run} steps run, "
            f"{self.elapsed:.2f} s)",
            f"  satisfied {self.successes} ({self.rate:.4f}), {int(level * 100)}% Clopper-Pearson "
            f"[{lo:.4f}, {hi:.4f}]",
            f"  trapped {int(np.count_nonzero(self.trapped))}, undecided {self.undecided}",
            f"  runs with relation violations {int(np.count_nonzero(self.violations > 0))} "
            f"({self.violation_rate:.4f})",
        ]
        k = int(np.count_nonzero(self.satisfied_in_relation))
        if k != self.successes:
            g_lo, g_hi = _interval(k, self.runs, level, DEFAULT_INTERVAL)
            lines.append(f"  satisfied with no relation loss before the decision (the event of the bound) {k} "
                         f"({k / self.runs:.4f}) [{g_lo:.4f}, {g_hi:.4f}]")
        if self.bound is not None:
            verdict = "consistent" if self.bound <= hi else "VIOLATED"
            if self.bound_certified:
                lines.append(f"  certified bound {self.bound:.4f}: {verdict} with the interval")
            else:
                why = ("the controller reports no certification" if self.certification is None
                       else "; ".join(self.certification.reasons))
                lines.append(f"  bound {self.bound:.4f} (NOT certified: {why}): {verdict} with the interval")
        return "\n".join(lines)

    def __str__(self):
        return self.summary()


def _interval(k: int, runs: int, level: float, method: str):
    try:
        fn = _INTERVALS[method]
    except KeyError:
        raise InvalidValueError(f"method must be one of {sorted(_INTERVALS)}, got {method!r}") from None
    return fn(k, runs, level=level)


def _initial_states(x0, runs: int, n: int) -> np.ndarray:
    x0 = np.asarray(x0, dtype=float)
    if x0.shape == (n,):
        x = np.repeat(x0[None, :], runs, axis=0)
    elif x0.shape == (runs, n):
        x = x0.copy()
    else:
        raise ShapeError(f"x0 must have shape ({n},) or ({runs}, {n}), got shape {x0.shape}")
    require_finite("x0", x)
    return x


def _check_options(runs, horizon, rng):
    if int(runs) != runs or runs < 1:
        raise InvalidValueError(f"runs must be a positive integer, got {runs!r}")
    if int(horizon) != horizon or horizon < 0:
        raise InvalidValueError(f"horizon must be a non-negative integer, got {horizon!r}")
    if not isinstance(rng, np.random.Generator):
        raise InvalidValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")


def _common_bound(state) -> float | None:
    bound = getattr(state, "bound", None)
    if bound is None:
        return None
    b = np.asarray(bound, dtype=float)
    return float(b.flat[0]) if np.all(b == b.flat[0]) else None


def simulate(
    system,
    controller,
    x0,
    *,
    runs: int,
    horizon: int,
    rng: np.random.Generator,
    keep_trajectories: bool = False,
    stop_when_decided: bool = True,
) -> SimulationResult:
    """Simulate the closed loop ``system x controller`` for many runs at once.

    Parameters
    ----------
    system : LinearStochasticSystem
        The real model (the noise is drawn here, ``w ~ N(0, I)``).
    controller : ClosedLoopController
        E.g. a :class:`~stochsynth.controller.RefinedController`.
    x0 : array_like, shape (n,) or (runs, n)
        Initial state(s).
    runs : int
    horizon : int
        Number of time steps.
    rng : numpy.random.Generator
        Used for the process noise and passed to the controller (coupling draws).
    keep_trajectories : bool
        Store the states ``(runs, horizon + 1, n)`` (memory ``runs * horizon * n * 8`` bytes).
    stop_when_decided : bool
        Stop simulating runs whose DFA state is accepting or a trap (their outcome is fixed).

    Returns
    -------
    SimulationResult
    """
    _check_options(runs, horizon, rng)
    with blas_threads():
        return _simulate(system, controller, x0, runs, horizon, rng, keep_trajectories, stop_when_decided)


def _simulate(system, controller, x0, runs, horizon, rng, keep_trajectories, stop_when_decided) -> SimulationResult:
    t_start = time.perf_counter()
    runs, horizon, n = int(runs), int(horizon), system.n
    x = _initial_states(x0, runs, n)
    state = controller.start(x, rng=rng)
    accepting = np.asarray(controller.dfa.accepting_mask, dtype=bool)
    traps = np.asarray(controller.dfa.trap_mask, dtype=bool)

    accept_step = np.where(accepting[state.q], 0, -1).astype(np.int64)
    trapped = traps[state.q].copy()
    trajectories = None
    if keep_trajectories:
        trajectories = np.full((runs, horizon + 1, n), np.nan)
        trajectories[:, 0] = x

    steps_run = 0
    for t in range(horizon):
        if stop_when_decided:
            active = np.flatnonzero((accept_step < 0) & ~trapped)
            if active.size == 0:
                break
        else:
            active = np.arange(runs)
        xa = x[active]
        u = controller.control(state, active, t, xa)
        w = rng.standard_normal((active.size, system.nw))
        x_next = system.step(xa, u, w)
        controller.observe(state, active, t, xa, u, x_next, rng=rng)
        x[active] = x_next
        if trajectories is not None:
            trajectories[active, t + 1] = x_next
        q = state.q[active]
        newly = accepting[q] & (accept_step[active] < 0)
        accept_step[active[newly]] = t + 1
        trapped[active] |= traps[q]
        steps_run = t + 1

    violations = np.asarray(getattr(state, "violations", np.zeros(runs, np.int64))).copy()
    first_violation = np.asarray(getattr(state, "first_violation", np.full(runs, -1))).copy()
    diagnostics = dict(controller.diagnostics(state)) if hasattr(controller, "diagnostics") else {}
    bound = _common_bound(state)
    if bound is None and getattr(state, "bound", None) is not None:
        diagnostics["bound_per_run"] = np.asarray(state.bound).copy()
    return SimulationResult(
        satisfied=accept_step >= 0,
        accept_step=accept_step,
        trapped=trapped,
        violations=violations,
        first_violation=first_violation,
        trajectories=trajectories,
        horizon=horizon,
        steps_run=steps_run,
        bound=bound,
        elapsed=time.perf_counter() - t_start,
        diagnostics=diagnostics,
        certification=getattr(controller, "certification", None),
    )

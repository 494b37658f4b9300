"""The one value-iteration loop: optimal sweeps, time-varying recording, policy evaluation."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .._progress import progress_bar
from ._operator import Values
from ._policy import Decisions
from ._termination import FixedHorizon, Termination, Tolerance

__all__ = ["FixedPointRun", "iterate"]


@dataclass
class FixedPointRun:
    """What :func:`iterate` computed.

    Attributes
    ----------
    values : Values
        The last iterate.
    decisions : Decisions or None
        Greedy decisions of the last sweep (stationary), or ``None``.
    by_step : Decisions or None
        With a :class:`FixedHorizon`: decisions per time ``t`` (leading axis ``horizon``).
    sweeps : int
    converged : bool
        The termination criterion was met (tolerance reached, or every step of the horizon done).
    final_change : float
        Sup-norm change of the last sweep over live states.
    """

    values: Values
    decisions: Decisions | None
    by_step: Decisions | None
    sweeps: int
    converged: bool
    final_change: float


#: Changes the progress bar's estimate of the sweeps to go reads (``Tolerance.predicted_sweeps``).
_RATE_WINDOW = 8


def _show(bar, termination: Termination, sweeps: int, change: float, recent: deque) -> None:
    """One sweep on the bar; with a tolerance its total becomes the predicted number of sweeps
    (so the bar's remaining time is an estimate), until the changes start to fall."""
    bar.update(1)
    bar.set_postfix(change=f"{change:.1e}", refresh=False)
    if isinstance(termination, Tolerance):
        recent.append(change)
        total = termination.predicted_sweeps(sweeps, recent) if len(recent) == recent.maxlen else None
        if total is not None and total >= sweeps:
            bar.total = total + 1  # the recording sweep after the criterion
    bar.refresh()


def _change(old: Values, g_new, w_new, live: np.ndarray) -> float:
    change = 0.0
    if g_new is not None and g_new.size:
        assert old.grid is not None  # a grid sweep updates grid values
        change = max(change, float(np.max(np.abs(g_new - old.grid[:, live, :]))))
    if w_new is not None and live.size and w_new.size:
        assert old.waypoint is not None  # a waypoint sweep updates waypoint values
        change = max(change, float(np.max(np.abs(w_new[live] - old.waypoint[live]))))
    return change


def _apply(values: Values, g_new, w_new, live: np.ndarray) -> Values:
    if g_new is not None:
        assert values.grid is not None  # as in _change
        values.grid[:, live, :] = g_new
    return Values(values.grid, values.waypoint if w_new is None else w_new)


def _stack(steps: list[Decisions]) -> Decisions:
    first = steps[0]
    return Decisions._adopt(**{f.name: np.stack([getattr(d, f.name) for d in steps])
                               for f in fields(Decisions) if getattr(first, f.name) is not None})


@dataclass
class _Loop:
    """The state of one run of :func:`iterate`: the iterate, the sweeps made, the last change, the bar."""

    operator: Any
    termination: Termination
    discount: float
    values: Values
    bar: Any
    sweeps: int = 0
    recent: deque = field(default_factory=lambda: deque(maxlen=_RATE_WINDOW))
    live: np.ndarray = field(init=False)
    change: float = field(init=False)

    def __post_init__(self):
        self.live = self.operator.live
        self.change = 0.0 if self.live.size == 0 else np.inf

    def sweep(self, waypoint_lag, steps_to_go: int | None, *, record: bool) -> Decisions | None:
        """One sweep of the operator (discounted): the new iterate, its change, the bar; its decisions if recorded."""
        g_new, w_new, dec = self.operator.sweep(self.values, waypoint_lag, steps_to_go, record=record)
        if self.discount != 1.0:
            if g_new is not None:
                g_new *= self.discount
            if w_new is not None:  # the live rows (accepting ones stay 1, as the grid's)
                w_new = w_new.copy()
                w_new[self.live] *= self.discount
        self.change = _change(self.values, g_new, w_new, self.live)
        self.values = _apply(self.values, g_new, w_new, self.live)
        self.sweeps += 1
        if self.bar is not None:
            _show(self.bar, self.termination, self.sweeps, self.change, self.recent)
        return dec

    def close_bar(self) -> None:
        """Close the progress bar, if any."""
        if self.bar is not None:
            self.bar.close()

    def result(self, decisions: Decisions | None, by_step: Decisions | None, *, converged: bool) -> FixedPointRun:
        """The run as :func:`iterate` returns it (a change never computed reads 0)."""
        change = float(self.change) if np.isfinite(self.change) else 0.0
        return FixedPointRun(self.values, decisions, by_step, self.sweeps, bool(converged), change)


def _fixed_horizon(loop: _Loop, termination: FixedHorizon, record: bool) -> FixedPointRun:
    """``termination.steps`` sweeps on one step clock; with ``record``, the decisions of every step."""
    by_step: list = [None] * termination.steps
    waypoint = loop.values.waypoint
    # an edge of n_s = lag steps reads the waypoint values of n_s steps fewer to go (V_0 while there are none)
    lagged = deque([None if waypoint is None else waypoint.copy()], maxlen=loop.operator.lag)
    while loop.live.size and loop.sweeps < termination.max_sweeps:
        dec = loop.sweep(lagged[0], loop.sweeps + 1, record=record)
        if loop.values.waypoint is not None:
            lagged.append(loop.values.waypoint.copy())
        if record:  # sweep k computes the values with k steps to go: time steps - k
            by_step[termination.steps - loop.sweeps] = dec
    loop.close_bar()
    if record and not loop.live.size:
        by_step = [loop.operator.default_decisions()] * termination.steps
    return loop.result(None, _stack(by_step) if record and by_step else None, converged=True)


def _sweeps_until_reached(loop: _Loop, termination: Tolerance, record: bool) -> tuple[Decisions | None, bool]:
    """Sweep until ``termination`` is reached, then with ``record`` once more to record the greedy decisions.

    Returns the recorded decisions (or ``None``) and whether the loop ended so, not out of sweeps.
    """
    recording = False
    while loop.live.size and loop.sweeps < termination.max_sweeps:
        dec = loop.sweep(loop.values.waypoint, None, record=recording)
        if recording:  # the recording sweep after the criterion was met
            return dec, True
        if termination.reached(loop.change, loop.sweeps):
            if not record:
                return None, True
            recording = True
    return None, False


def _until_tolerance(loop: _Loop, termination: Tolerance, record: bool) -> FixedPointRun:
    """Optimal sweeps until ``termination`` is reached; with ``record``, the final greedy decisions."""
    decisions, reached = _sweeps_until_reached(loop, termination, record)
    loop.close_bar()
    if record and decisions is None:
        # Out of sweeps: the greedy decisions of the last values, which are kept unchanged.
        decisions = loop.operator.greedy(loop.values)
    return loop.result(decisions, None, converged=reached or not loop.live.size)


def iterate(operator, termination: Termination, *, record: bool, progress: bool = False,
            discount: float = 1.0, start: Values | None = None, label: str = "value iteration") -> FixedPointRun:
    """Iterate ``operator`` from ``V_0`` until ``termination`` says stop.

    Parameters
    ----------
    operator : ProductOperator or FixedPolicyOperator
    termination : FixedHorizon or Tolerance
    record : bool
        Record decisions: every sweep for a fixed horizon, the final greedy ones otherwise.
    progress : bool
        A progress bar on stderr.
    discount : float
        Factor on every value of every sweep, grid and waypoint (``1``: none).  Values iterated
        with a discount below 1 are no bound: they only choose a policy that prefers early
        success, whose undiscounted evaluation is the bound.
    start : Values, optional
        ``V_0`` instead of ``operator.initial()`` (not copied): a certified lower bound below
        its own image, so that every iterate stays one (``_warm_start.certified_warm_start``).
    label : str
        The progress bar's name.

    Returns
    -------
    FixedPointRun
    """
    values = operator.initial() if start is None else start
    bar = progress_bar(termination.max_sweeps, enabled=progress, desc=label, unit="sweep")
    loop = _Loop(operator, termination, discount, values, bar)
    if isinstance(termination, FixedHorizon):
        return _fixed_horizon(loop, termination, record)
    return _until_tolerance(loop, termination, record)

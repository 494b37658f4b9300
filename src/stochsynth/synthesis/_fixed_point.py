"""The one value-iteration loop: optimal sweeps, time-varying recording, policy evaluation."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, fields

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


def iterate(operator, termination: Termination, *, record: bool, progress: bool = False,  # noqa: C901, PLR0912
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
        Factor on the grid values of every sweep (``1``: none).  Values iterated with a
        discount below 1 are no bound: they only choose a policy that prefers early success,
        whose undiscounted evaluation is the bound.
    start : Values, optional
        ``V_0`` instead of ``operator.initial()`` (not copied): a certified lower bound below
        its own image, so that every iterate stays one (``_evaluate.certified_warm_start``).
    label : str
        The progress bar's name.

    Returns
    -------
    FixedPointRun
    """
    live = operator.live
    values = operator.initial() if start is None else start
    horizon = isinstance(termination, FixedHorizon)
    lagged = deque([None if values.waypoint is None else values.waypoint.copy()], maxlen=operator.lag)
    bar = progress_bar(termination.max_sweeps, enabled=progress, desc=label, unit="sweep")
    recent: deque = deque(maxlen=_RATE_WINDOW)
    sweeps, change, converged = 0, 0.0 if live.size == 0 else np.inf, live.size == 0
    by_step: list = [None] * (termination.steps if horizon else 0)
    decisions = None
    want = horizon and record
    while live.size and sweeps < termination.max_sweeps:
        steps_to_go = sweeps + 1 if horizon else None
        w_lag = lagged[0] if horizon else values.waypoint
        g_new, w_new, dec = operator.sweep(values, w_lag, steps_to_go, record=want)
        if discount != 1.0 and g_new is not None:
            g_new *= discount
        change = _change(values, g_new, w_new, live)
        values = _apply(values, g_new, w_new, live)
        sweeps += 1
        if horizon and values.waypoint is not None:
            lagged.append(values.waypoint.copy())
        if bar is not None:
            _show(bar, termination, sweeps, change, recent)
        if horizon:
            if record:
                by_step[termination.steps - sweeps] = dec
            continue
        if want:  # the recording sweep after the criterion was met
            decisions, converged = dec, True
            break
        if termination.reached(change, sweeps):
            if not record:
                converged = True
                break
            want = True
    if bar is not None:
        bar.close()
    if horizon:
        converged = True
        if record and not live.size:
            by_step = [operator.default_decisions()] * termination.steps
    elif record and decisions is None:
        # Out of sweeps: the greedy decisions of the last values, which are kept unchanged.
        decisions = operator.greedy(values)
    stacked = _stack(by_step) if horizon and record and by_step else None
    return FixedPointRun(values, decisions, stacked, sweeps, bool(converged), float(change) if np.isfinite(change) else 0.0)

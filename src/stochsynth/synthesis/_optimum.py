"""Bounds on the abstraction's optimum: how far the certified bound is from the best one it allows.

``V*``, the least fixed point of the problem's optimal operator ``T*`` (the best bound this
abstraction, with its relation, labels and delta, could certify), lies between a lower bound (one
sweep of ``T*`` from the certified values) and an upper bound ``U``: any ``U`` with ``T*(U) <= U``
lies above the least fixed point (Knaster-Tarski), checked with the sweep's rounding; every later
sweep ``U <- T*(U)`` raised by that rounding stays above ``V*``.  Finding ``U`` is a guess
(optimistic value iteration); only the check makes it a bound (docs/theory/synthesis.md section 8).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidValueError
from ._grid_backup import ROUNDING_SLACK
from ._operator import ProductOperator, Values

__all__ = ["OptimumBounds", "guess_passes", "optimum_bounds"]

#: Sweeps of the guess between two raises of its offset, and the offset's growth at each raise.
RAISE_EVERY, RAISE_FACTOR = 10, 4.0


@dataclass(frozen=True)
class OptimumBounds:
    """Bounds on the optimum ``V*`` of a synthesis problem's abstraction, state by state.

    Attributes
    ----------
    lower : Values
        ``V* >= lower >=`` the certified values of the stored policy (read-only).
    upper : Values or None
        ``V* <= upper`` (read-only); ``None`` when no upper bound was found (``reason`` says why).
    sweeps : int
        Optimal sweeps spent.
    reason : str or None
        Why there is no upper bound.
    """

    lower: Values
    upper: Values | None
    sweeps: int
    reason: str | None = None

    def at(self, result, x0) -> tuple[float, float | None]:
        """``(lower, upper)`` of the optimum from ``x0``: the start :meth:`SynthesisResult.start`
        chooses, read in these values (``upper`` ``None`` without an upper bound).

        Parameters
        ----------
        result : SynthesisResult
            The result the bounds were computed for.
        x0 : array_like, shape (n,)
        """
        low = dataclasses.replace(result, values=self.lower).probability(x0)
        high = None if self.upper is None else dataclasses.replace(result, values=self.upper).probability(x0)
        return low, high


class _Live:
    """The live values of a problem as one vector, their rounding slack, and the optimal sweep."""

    def __init__(self, problem):
        self.operator = ProductOperator(problem)
        self.live = self.operator.live
        grid = self.operator.grid
        #: exact T*(U) <= computed T*(U) + slack: a sweep lowers its values by r, of which rounding
        #: takes at most r / 2 (``value_rounding``), so 1.5 r, plus what the kernel subtracts of its
        #: own (an FFT blur its error bound); waypoints lower by ROUNDING_SLACK, and a switch from a
        #: waypoint into the grid reads grid values, so with switches it takes the grid's slack too.
        self.grid_slack = 0.0 if grid is None else (
            1.5 * grid.rounding + grid.abstraction.kernel_impl.expectation_shortfall())
        self.waypoint_slack = 1.5 * ROUNDING_SLACK
        if self.operator.switches is not None:
            self.waypoint_slack = max(self.waypoint_slack, self.grid_slack)

    def parts(self, values: Values) -> list[np.ndarray]:
        out = []
        if values.grid is not None:
            out.append(values.grid[:, self.live, :])
        if values.waypoint is not None:
            out.append(values.waypoint[self.live])
        return out

    def slacks(self, values: Values) -> list[float]:
        return [s for v, s in ((values.grid, self.grid_slack), (values.waypoint, self.waypoint_slack)) if v is not None]

    def sweep(self, values: Values) -> list[np.ndarray]:
        """``T*`` of ``values`` on the live states (lowered by the sweep's rounding slack)."""
        g, w, _ = self.operator.sweep(values, values.waypoint, None, record=False)
        return [p for p in (g, None if w is None else w[self.live]) if p is not None]

    def with_parts(self, template: Values, parts: list[np.ndarray]) -> Values:
        grid = None if template.grid is None else template.grid.copy()
        waypoint = None if template.waypoint is None else template.waypoint.copy()
        k = 0
        if grid is not None:
            grid[:, self.live, :] = parts[k]
            k += 1
        if waypoint is not None:
            waypoint[self.live] = parts[k]
        return Values(grid, waypoint)


def guess_passes(image: list[np.ndarray], guess: list[np.ndarray], slacks: list[float]) -> bool:
    """Whether ``T*(U) <= U`` holds exactly, from the computed ``image = T*(U)`` (each part lowered by
    the sweep's rounding, at most ``slack`` below the exact value): ``image + slack <= U``, or
    ``U = 1`` (``T*(U) <= 1`` always).

    Parameters
    ----------
    image, guess : list of ndarray
        The live parts of ``T*(U)`` and of ``U`` (:meth:`_Live.parts`).
    slacks : list of float
    """
    return all(bool(np.all((u >= 1.0) | (t + s <= u))) for t, u, s in zip(image, guess, slacks))


def _refusal(result) -> str | None:
    problem = result.problem
    if problem.grid is not None and problem.grid.robust:
        return ("a robust abstraction's operator bounds its own rounding and step loss from below only, "
                "so no computed sweep is known to lie above its exact value")
    if not result.certified:
        return "the values are not certified (no bound on the optimum of what was not verified)"
    if problem.horizon is not None:
        return ("with a horizon the values are the optimum's own backward induction, up to the rounding "
                "of its sweeps (each lowers its values by at most twice its rounding)")
    return None


def optimum_bounds(result, *, max_sweeps: int | None = None) -> OptimumBounds:
    """Bounds on the optimum of ``result``'s abstraction (the best bound it could certify).

    ``lower`` is one optimal sweep from the certified values and ``upper`` a verified guess:
    ``U = values + e`` followed by optimal sweeps until ``T*(U) <= U`` holds with the rounding slack (``e`` starts
    at twice the largest change of the lower sweep and grows by :data:`RAISE_FACTOR` every
    :data:`RAISE_EVERY` sweeps),
    then the remaining sweeps ``U <- T*(U) +`` slack tighten it; ``None`` when no guess passed
    within ``max_sweeps``.

    Parameters
    ----------
    result : SynthesisResult
        Of an unbounded problem, certified (``result.certified``), of grid layers that are not a
        robust abstraction, of waypoints, or of both; otherwise no upper bound (``reason``).
    max_sweeps : int, optional
        Optimal sweeps at most (default: half the solve's sweeps, at least 40).

    Raises
    ------
    InvalidValueError
        ``max_sweeps`` not a positive integer.
    """
    budget = max(40, result.stats.sweeps // 2) if max_sweeps is None else max_sweeps
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 1:
        raise InvalidValueError(f"max_sweeps must be a positive integer, got {max_sweeps!r}")
    values = result.values
    refused = _refusal(result)
    if refused is not None:
        return OptimumBounds(values, None, 0, refused)
    return _unbounded(_Live(result.problem), values, int(budget))


def _unbounded(live: _Live, values: Values, budget: int) -> OptimumBounds:
    slacks = live.slacks(values)
    base = live.parts(values)
    first = live.sweep(values)
    lower = live.with_parts(values, [np.maximum(b, f) for b, f in zip(base, first)]).frozen()
    offset = max(2.0 * max(float(np.max(f - b, initial=0.0)) for f, b in zip(first, base)), 1e-9)
    guess = [np.minimum(b + offset, 1.0) for b in base]
    sweeps, since_raise, verified = 1, 0, False
    while sweeps < budget:
        image = live.sweep(live.with_parts(values, guess))
        sweeps += 1
        if not verified and guess_passes(image, guess, slacks):
            verified = True  # T*(guess) <= guess exactly: guess lies above V*
        if verified:  # T*(U) + slack >= exact T*(U) >= T*(V*) = V*: still above V*
            guess = [np.minimum(u, np.minimum(t + s, 1.0)) for t, u, s in zip(image, guess, slacks)]
            continue
        since_raise += 1
        if since_raise == RAISE_EVERY:  # raise the guess where it still fails the check
            offset, since_raise = offset * RAISE_FACTOR, 0
            image = [np.where((u < 1.0) & (t + s > u), np.minimum(t + offset, 1.0), t)
                     for t, u, s in zip(image, guess, slacks)]
        guess = image
    if not verified:
        return OptimumBounds(lower, None, sweeps, f"no guess passed the check within {budget} sweeps")
    return OptimumBounds(lower, live.with_parts(values, guess).frozen(), sweeps)

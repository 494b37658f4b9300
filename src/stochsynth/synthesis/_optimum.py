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

from .._progress import progress_bar, wants_progress
from .._validation import as_int
from ._grid_backup import ROUNDING_SLACK
from ._operator import ProductOperator, Values
from ._warm_start import LiveVector

__all__ = ["OptimumBounds", "guess_passes", "guess_slack", "optimum_bounds"]

#: Sweeps of the guess between two raises of its offset, and the offset's growth at each raise.
RAISE_EVERY, RAISE_FACTOR = 10, 4.0
#: The name of the sweeps' progress bar.
_BAR_LABEL = "optimum bounds"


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
    largest_gap : float or None
        The largest ``upper - certified value`` over the live states (``None`` without ``upper``).
    """

    lower: Values
    upper: Values | None
    sweeps: int
    reason: str | None = None
    largest_gap: float | None = None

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


def guess_slack(flat: LiveVector) -> np.ndarray:
    """Per live value (``flat``'s order), how far below the exact ``T*(U)`` the computed one may lie.

    A sweep lowers its values by ``r``, of which rounding takes at most ``r / 2``
    (``value_rounding``), so ``1.5 r``, plus what the kernel subtracts of its own (an FFT blur its
    error bound); waypoints lower by ``ROUNDING_SLACK``, and a switch from a waypoint into the grid
    reads grid values, so with switches they take the grid's slack too.

    Parameters
    ----------
    flat : LiveVector
        The live values of a :class:`ProductOperator`.
    """
    operator = flat.operator
    grid = operator.grid
    grid_slack = 0.0 if grid is None else 1.5 * grid.rounding + grid.abstraction.kernel_impl.expectation_shortfall()
    waypoint_slack = 1.5 * ROUNDING_SLACK
    if operator.switches is not None:
        waypoint_slack = max(waypoint_slack, grid_slack)
    return np.concatenate([np.full(flat.n_grid, grid_slack), np.full(flat.n_waypoint, waypoint_slack)])


def guess_passes(image: np.ndarray, guess: np.ndarray, slack: np.ndarray) -> bool:
    """Whether ``T*(U) <= U`` holds exactly, from the computed ``image = T*(U)`` (each value at most
    ``slack`` below the exact one, :func:`guess_slack`): ``image + slack <= U``, or ``U = 1``
    (``T*(U) <= 1`` always).

    Parameters
    ----------
    image, guess, slack : ndarray
        The live values of ``T*(U)`` and of ``U`` (``LiveVector.vector``), and their slack.
    """
    return bool(np.all((guess >= 1.0) | (image + slack <= guess)))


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


def optimum_bounds(result, *, max_sweeps: int | None = None, progress: bool | None = None) -> OptimumBounds:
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
    progress : bool, optional
        A progress bar of the sweeps on stderr (their total is ``max_sweeps``); default: when
        stderr is a terminal.

    Raises
    ------
    InvalidValueError
        ``max_sweeps`` not a positive integer.
    """
    budget = (max(40, result.stats.sweeps // 2) if max_sweeps is None else
              as_int("max_sweeps", max_sweeps, minimum=1, expected="a positive integer"))
    values = result.values
    refused = _refusal(result)
    if refused is not None:
        return OptimumBounds(values, None, 0, refused)
    bar = progress_bar(budget, enabled=wants_progress(progress), desc=_BAR_LABEL, unit="sweep")
    try:
        return _unbounded(LiveVector(ProductOperator(result.problem)), values, budget, bar)
    finally:
        if bar is not None:  # the last count shown, then the bar disappears
            bar.refresh()
            bar.close()


def _unbounded(flat: LiveVector, values: Values, budget: int, bar=None) -> OptimumBounds:
    slack = guess_slack(flat)
    base = flat.vector(values)
    first = flat.apply(base)
    lower = flat.values(np.maximum(base, first)).frozen()
    offset = max(2.0 * float(np.max(first - base, initial=0.0)), 1e-9)
    guess = np.minimum(base + offset, 1.0)
    sweeps, since_raise, verified = 1, 0, False
    while sweeps < budget:
        image = flat.apply(guess)
        sweeps += 1
        if bar is not None:
            bar.update(1)
        if not verified and guess_passes(image, guess, slack):
            verified = True  # T*(guess) <= guess exactly: guess lies above V*
        if verified:  # T*(U) + slack >= exact T*(U) >= T*(V*) = V*: still above V*
            guess = np.minimum(guess, np.minimum(image + slack, 1.0))
            continue
        since_raise += 1
        if since_raise == RAISE_EVERY:  # raise the guess where it still fails the check
            offset, since_raise = offset * RAISE_FACTOR, 0
            image = np.where((guess < 1.0) & (image + slack > guess), np.minimum(image + offset, 1.0), image)
        guess = image
    if not verified:
        return OptimumBounds(lower, None, sweeps, f"no guess passed the check within {budget} sweeps")
    return OptimumBounds(lower, flat.values(guess).frozen(), sweeps,
                         largest_gap=float(np.max(guess - base, initial=0.0)))

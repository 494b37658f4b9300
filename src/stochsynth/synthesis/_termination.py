"""When the one fixed-point loop stops: a fixed horizon in steps, or a tolerance."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .._options import DEFAULT_MAX_ITERATIONS, DEFAULT_TOLERANCE
from .._validation import as_int, as_real
from ..errors import InvalidValueError

__all__ = ["FixedHorizon", "Termination", "Tolerance", "check_tolerance"]


@dataclass(frozen=True)
class FixedHorizon:
    """Exactly ``steps`` sweeps: the ``steps``-step bound, attained by a time-varying policy.

    Parameters
    ----------
    steps : int
        Number of time steps (``>= 0``; a numpy integer is held as an int); sweep ``k`` computes
        the values with ``k`` steps to go.
    """

    steps: int

    def __post_init__(self):
        object.__setattr__(self, "steps", as_int("steps", self.steps, minimum=0, expected="an integer >= 0"))

    @property
    def max_sweeps(self) -> int:
        """Sweeps the loop may do."""
        return self.steps


@dataclass(frozen=True)
class Tolerance:
    """Sweep until the sup-norm change of a sweep is ``<= tolerance``, at most ``max_sweeps`` times.

    Parameters
    ----------
    tolerance : float
        ``>= 0``: an int, a float or a numpy real scalar, held as a float.
    max_sweeps : int
        ``>= 1``: an int or a numpy integer, held as an int.  Stopping early is sound: every
        iterate from 0 is a lower bound.
    """

    tolerance: float = DEFAULT_TOLERANCE
    max_sweeps: int = DEFAULT_MAX_ITERATIONS

    def __post_init__(self):
        tolerance = as_real("tolerance", self.tolerance, expected="a number >= 0")
        if not tolerance >= 0.0:  # NaN fails too
            raise InvalidValueError(f"tolerance must be a number >= 0, got {self.tolerance!r}")
        object.__setattr__(self, "tolerance", tolerance)
        object.__setattr__(self, "max_sweeps", as_int("max_sweeps", self.max_sweeps, minimum=1,
                                                      expected="an integer >= 1"))

    def reached(self, change: float, sweeps: int) -> bool:
        """Whether the last sweep changed no value by more than the tolerance.

        Parameters
        ----------
        change : float
            Sup-norm change of the last sweep over live states.
        sweeps : int
            Sweeps done (the loop itself stops after :attr:`max_sweeps`).
        """
        return change <= self.tolerance

    def predicted_sweeps(self, sweeps: int, recent) -> int | None:
        """The sweeps the loop will take in all, predicted from the changes of the last sweeps.

        The changes of a contraction fall geometrically: with the rate ``r`` of ``recent`` (the
        changes of sweeps ``sweeps - len(recent) + 1 .. sweeps``), ``log(tolerance / c) / log r``
        sweeps remain after the last change ``c``.  ``None`` while the changes do not fall (the
        first sweeps from 0 rise); at most :attr:`max_sweeps`.  For progress bars only.

        Parameters
        ----------
        sweeps : int
            Sweeps done.
        recent : sequence of float
            The last changes, oldest first (at least 2).
        """
        c = [float(v) for v in recent]
        if len(c) < 2 or not (c[0] > 0.0 and c[-1] > 0.0) or c[-1] >= c[0]:
            return None
        if c[-1] <= self.tolerance:
            return min(sweeps, self.max_sweeps)
        rate = (c[-1] / c[0]) ** (1.0 / (len(c) - 1))
        if self.tolerance <= 0.0:
            return self.max_sweeps
        remaining = math.ceil(math.log(self.tolerance / c[-1]) / math.log(rate))
        return int(min(self.max_sweeps, sweeps + remaining))


Termination = FixedHorizon | Tolerance


def check_tolerance(termination) -> Tolerance:
    """``termination`` if it is a :class:`Tolerance`: the stopping rule of an unbounded loop.

    A horizon is the problem's (``SynthesisProblem(horizon=...)``), so a :class:`FixedHorizon`
    (or anything else) is refused.

    Parameters
    ----------
    termination : Tolerance
    """
    if not isinstance(termination, Tolerance):
        raise InvalidValueError(f"termination must be a Tolerance(tolerance, max_sweeps) (a horizon is the problem's: "
                                f"SynthesisProblem(horizon=...)), got {termination!r}")
    return termination

"""The option objects of the LMI functions: how the LMIs of Lemma A.1 are solved
(:class:`LmiSettings`) and how :func:`~stochsynth.similarity.interface_gain` searches its gain
(:class:`GainSearch`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Real

from .._options import (
    DEFAULT_GAIN_METHOD,
    DEFAULT_INFEASIBLE_SWITCH,
    DEFAULT_LMI_MARGIN,
    DEFAULT_LQR_WEIGHTS,
    GAIN_METHODS,
    INFEASIBLE_SWITCHES,
    GainMethod,
    InfeasibleSwitch,
)
from ..errors import InvalidValueError

__all__ = ["DEFAULT_GAIN_SEARCH", "DEFAULT_LMI", "GainSearch", "LmiSettings", "check_gain_search", "check_lmi"]


@dataclass(frozen=True)
class LmiSettings:
    """How the LMIs of Lemma A.1 are solved: the solvers, their margin, and what an infeasible
    switch gives.

    Parameters
    ----------
    solver : str or sequence of str, optional
        cvxpy solver name(s) to try in turn (a sequence is kept as a tuple; each must be
        installed, which the functions check when they use it); default MOSEK (when installed),
        CLARABEL, SCS.
    margin : float
        Margin ``tau >= 0`` of the LMIs in the solver (whitened, eps-normalised form); a point
        that fails the independent check is solved again with ``10 tau``, then ``100 tau``.
    infeasible_switch : {"raise", "one"}
        What :func:`~stochsynth.similarity.quantify` and
        :func:`~stochsynth.similarity.interface_gain` do with an infeasible switch i -> j
        (i != j): raise, or set its delta to 1 (sound: such a switch is never useful).  An
        infeasible precision (i = i) always raises.  The single-layer functions have no switch,
        and the search of :func:`~stochsynth.similarity.optimize_weighting` always gives an
        infeasible switch delta 1.

    Raises
    ------
    InvalidValueError
        A solver that is not a name or a non-empty sequence of names, a margin that is not a
        finite number ``>= 0``, or an unknown ``infeasible_switch``.
    """

    solver: str | tuple[str, ...] | None = None
    margin: float = DEFAULT_LMI_MARGIN
    infeasible_switch: InfeasibleSwitch = DEFAULT_INFEASIBLE_SWITCH

    def __post_init__(self):
        solver = self.solver
        if solver is not None and not isinstance(solver, str):
            solver = tuple(solver) if isinstance(solver, Sequence) else solver
            if not isinstance(solver, tuple) or not solver or not all(isinstance(s, str) for s in solver):
                raise InvalidValueError(f"solver must be a solver name or a non-empty sequence of them, got {self.solver!r}")
            object.__setattr__(self, "solver", solver)
        margin = self.margin
        if isinstance(margin, bool) or not isinstance(margin, Real) or not math.isfinite(margin) or margin < 0:
            raise InvalidValueError(f"margin must be a finite number >= 0, got {margin!r}")
        object.__setattr__(self, "margin", float(margin))
        if self.infeasible_switch not in INFEASIBLE_SWITCHES:
            raise InvalidValueError(f"infeasible_switch must be 'raise' or 'one', got {self.infeasible_switch!r}")


@dataclass(frozen=True)
class GainSearch:
    """How :func:`~stochsynth.similarity.interface_gain` searches its gain K.

    Parameters
    ----------
    method : {"lmi", "lqr"}
        ``"lmi"``: K is a variable of the SDP (for fixed D the LMIs are linear in
        ``(lambda, K, F)``; with D optimised, ``Y = K P`` with ``P = D^-1``), the exact optimum
        for a fixed D.  ``"lqr"``: the best of the LQR gains for ``Q = D``, ``R = rho I``,
        ``rho`` in ``lqr_weights``, within the budget.
    lqr_weights : sequence of float > 0
        The input weights ``rho`` tried by ``method="lqr"`` (kept as a tuple of floats).

    Raises
    ------
    InvalidValueError
        An unknown method, or weights that are not all numbers > 0.
    """

    method: GainMethod = DEFAULT_GAIN_METHOD
    lqr_weights: tuple[float, ...] = DEFAULT_LQR_WEIGHTS

    def __post_init__(self):
        if self.method not in GAIN_METHODS:
            raise InvalidValueError(f"method must be 'lmi' or 'lqr', got {self.method!r}")
        try:
            weights = tuple(float(w) for w in self.lqr_weights)
        except (TypeError, ValueError):
            weights = ()
        if not weights or not all(w > 0 for w in weights):
            raise InvalidValueError(f"lqr_weights must be numbers > 0, got {self.lqr_weights!r}")
        object.__setattr__(self, "lqr_weights", weights)


#: The settings of a call that gives none.
DEFAULT_LMI = LmiSettings()
#: The gain search of a call that gives none.
DEFAULT_GAIN_SEARCH = GainSearch()


def check_lmi(lmi) -> LmiSettings:
    """``lmi``, or InvalidValueError when it is not an :class:`LmiSettings`."""
    if not isinstance(lmi, LmiSettings):
        raise InvalidValueError(f"lmi must be an LmiSettings, got {lmi!r}")
    return lmi


def check_gain_search(search) -> GainSearch:
    """``search``, or InvalidValueError when it is not a :class:`GainSearch`."""
    if not isinstance(search, GainSearch):
        raise InvalidValueError(f"search must be a GainSearch, got {search!r}")
    return search

"""A certified extrapolation of a policy's sweeps where its operator has one fixed point.

Sweeps ``X_{k+1} = T_pi(X_k)`` from a certified start rise geometrically, at a rate ``rho``: after
an increment ``d`` about ``d rho / (1 - rho)`` is still to come.  A candidate ``W = X + theta rho
/ (1 - rho) d`` is used only after the check ``W <= T_pi(W)`` (computed, where ``W > 0``): where
every step loses mass that places it below ``V_pi`` (docs/theory/synthesis.md section 7).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._operator import Values
from ._warm_start import LiveVector, below_image

__all__ = ["Extrapolation", "extrapolate"]

#: Fractions of the predicted rise a candidate takes, tried in order, and the rounds at most.
THETAS, MAX_ROUNDS = (0.9, 0.5), 8


@dataclass(frozen=True)
class Extrapolation:
    """What :func:`extrapolate` found.

    Attributes
    ----------
    values : Values
        The last certified iterate (``latest`` when no candidate passed).
    sweeps : int
        Applications of ``T_pi`` (checks and rate sweeps).
    rounds : int
        Candidates that passed their check.
    rise : float
        The rise still predicted at the end (``inf`` where the sweeps do not contract).
    """

    values: Values
    sweeps: int
    rounds: int
    rise: float


def extrapolate(part, previous: Values, latest: Values, rho: float, *, target: float,
                max_sweeps: int) -> Extrapolation:
    """Rounds of a candidate, its check and one sweep, from two successive certified sweeps, until
    the predicted rise is at most ``target``, no candidate passes, or another round could exceed
    ``max_sweeps``.

    Parameters
    ----------
    part : FixedPolicyOperator or a component of one
        Whose operator has one fixed point (:func:`~._warm_start.loses_mass_every_step`).
    previous, latest : Values
        Certified iterates with ``latest = T_pi(previous)``.
    rho : float
        The rate of their sweeps (the ratio of the last two changes).
    target : float
        The predicted rise at which to stop.
    max_sweeps : int
        Sweeps at most (a round takes up to ``len(THETAS) + 1``).
    """
    flat = LiveVector(part)
    x = flat.vector(latest)
    d = np.maximum(x - flat.vector(previous), 0.0)
    sweeps = rounds = 0
    while True:
        rise = _rise(d, rho)
        if (rise <= target or not np.isfinite(rise) or rounds == MAX_ROUNDS
                or sweeps + len(THETAS) + 1 > max_sweeps):
            break
        passed = None
        for theta in THETAS:
            W = np.clip(x + (theta * rho / (1.0 - rho)) * d, 0.0, 1.0)
            FW = flat.apply(W)
            sweeps += 1
            if below_image(W, FW):
                passed = W, FW
                break
        if passed is None:
            break
        W, FW = passed
        after = flat.apply(FW)  # the next increment and the rate
        sweeps, rounds = sweeps + 1, rounds + 1
        step = float(np.max(np.abs(FW - W), initial=0.0))
        rho = float(np.max(np.abs(after - FW), initial=0.0)) / step if step > 0.0 else 0.0
        x, d = after, np.maximum(after - FW, 0.0)
    return Extrapolation(flat.values(x), sweeps, rounds, rise)


def _rise(d: np.ndarray, rho: float) -> float:
    """``max(d) rho / (1 - rho)`` (``inf`` at ``rho >= 1``)."""
    if rho >= 1.0:
        return float("inf")
    return float(np.max(d, initial=0.0)) * rho / (1.0 - rho)

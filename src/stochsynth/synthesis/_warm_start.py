"""The certified warm starts of a stationary policy's evaluation (docs/theory/synthesis.md section 7).

A start ``W`` is used only after the computed check ``W <= gamma T_pi(W) - s`` (``s`` the rounding
slack): then ``W`` lies below the fixed point of the contraction ``gamma T_pi``, hence below
``V_pi``.  Candidates: an Anderson-accelerated fixed point of ``gamma T_pi``
(:func:`certified_warm_start`), or a discounted solve's last iterate (:func:`solve_warm_start`).
Where every step of the policy loses mass, ``T_pi`` has one fixed point, and an undiscounted
solve's last iterate is used after the check ``W <= T_pi(W)`` (:func:`unique_fixed_point_start`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._progress import progress_bar
from ._anderson import anderson_fixed_point
from ._grid_backup import ROUNDING_SLACK, value_rounding
from ._operator import FixedPolicyOperator, Values
from ._problem import SynthesisProblem
from ._termination import Tolerance

__all__ = ["LiveVector", "WarmStart", "below_image", "certified_warm_start", "evaluation_window_bytes",
           "is_sub_solution", "loses_mass_every_step", "lowered_sub_solution", "rounding_slack", "solve_warm_start",
           "unique_fixed_point_start", "warm_start_discount", "warm_start_shift"]

#: Differences kept by the Anderson window of the accelerated evaluation (at most).
ANDERSON_MEMORY = 24
#: Bytes the window may take (two arrays of differences); a large problem keeps fewer.
ANDERSON_WINDOW_BYTES = 512 * 2**20
#: Residual ``max |gamma T_pi(V) - V|`` at which the accelerated fixed point stops.
ANDERSON_RESIDUAL = 1e-13
#: The name of the accelerated iteration's progress bar.
_BAR_LABEL = "policy evaluation (warm start)"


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
    return value_rounding(problem.grid.abstraction.kernel_impl.summed_terms)


def warm_start_shift(tolerance: Tolerance, problem: SynthesisProblem | None) -> float:
    """How far :func:`certified_warm_start` lowers a converged candidate: ``(ANDERSON_RESIDUAL + 2 s)
    / (1 - gamma)`` (``s`` :func:`rounding_slack`, ``gamma`` :func:`warm_start_discount`), at least
    how far its start lies below ``V_pi``.

    Parameters
    ----------
    tolerance : Tolerance
    problem : SynthesisProblem or None
    """
    return (ANDERSON_RESIDUAL + 2.0 * rounding_slack(problem)) / (1.0 - warm_start_discount(tolerance.tolerance))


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


class LiveVector:
    """The live values of a problem as one vector (grid layers, then waypoints), and its operator on them
    (a policy's for the warm starts, the optimal one for :mod:`._optimum`)."""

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


def certified_warm_start(operator, tolerance: Tolerance, *, start: Values | None = None,
                         progress: bool = False) -> WarmStart:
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
    progress : bool
        A progress bar of the accelerated iteration's sweeps on stderr.
    """
    flat = LiveVector(operator)
    gamma = warm_start_discount(tolerance.tolerance)
    if flat.size == 0:
        return WarmStart(flat.template, 0, gamma, 0.0, 0.0)
    bar = progress_bar(tolerance.max_sweeps, enabled=progress, desc=_BAR_LABEL, unit="sweep")

    def F(x):
        if bar is not None:
            bar.update(1)
        return gamma * flat.apply(x)

    x0 = np.zeros(flat.size) if start is None else flat.vector(start)
    try:
        run = anderson_fixed_point(F, x0, memory=anderson_memory(flat.size),
                                   residual_target=ANDERSON_RESIDUAL,
                                   max_evaluations=tolerance.max_sweeps)
        W, shift = lowered_sub_solution(F, run.x, run.fx, gamma, slack=rounding_slack(_problem_of(operator)))
    finally:
        if bar is not None:  # the sweeps made are the total: the iteration stops at its residual
            bar.total = bar.n
            bar.refresh()
            bar.close()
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
    W = np.clip(x - shift, 0.0, 1.0)
    return (W if is_sub_solution(F, W, slack=slack) else None), shift


def is_sub_solution(F, W: np.ndarray, *, slack: float = ROUNDING_SLACK) -> bool:
    """``W <= F(W) - s`` wherever ``W > 0`` (``s = slack``), ``W`` finite: then ``W`` lies below the
    fixed point of the contraction ``F`` (one evaluation of ``F``, none when ``W`` is not finite).

    Parameters
    ----------
    F : callable
    W : ndarray
    slack : float
    """
    if not np.all(np.isfinite(W)):  # a NaN is no value (and not > 0: it would escape the check)
        return False
    return below_image(W, F(W), slack=slack)


def below_image(W: np.ndarray, FW: np.ndarray, *, slack: float = 0.0) -> bool:
    """``W <= F(W) - slack`` wherever ``W > 0``, given the computed image ``FW = F(W)``: the check of
    every certified start (with ``slack = 0`` where ``T_pi`` has one fixed point,
    :func:`unique_fixed_point_start`).

    Parameters
    ----------
    W, FW : ndarray
    slack : float
    """
    positive = W > 0.0
    return bool(np.all(W[positive] <= FW[positive] - slack))


def solve_warm_start(operator: FixedPolicyOperator, solved: Values, discount: float) -> tuple[Values | None, int]:
    """The solve's last iterate ``L`` as a start of the policy's sweeps (or ``None``), and the sweeps spent.

    A solve discounted by ``gamma < 1`` ends with ``L = gamma T_pi(L')``, ``L' <= L`` and ``pi``
    the decisions of that sweep, so ``L <= gamma T_pi(L)``: ``L`` is a sub-solution of the
    contraction ``gamma T_pi`` up to rounding.  :func:`lowered_sub_solution` lowers it by
    ``(ANDERSON_RESIDUAL + 2 s) / (1 - gamma)`` (about 3e-8 at ``gamma = 0.99999``) and checks it, so
    nothing is assumed of ``L``; one sweep.  The solve discounts the live waypoint values as the
    grid's, so waypoints pass too.  An iterate that discounted only the grid (controller files
    without ``waypoints_seeded``) may pass the check as well; such files are read as unseeded, so
    their re-evaluation starts from 0 as their synthesis did.

    Parameters
    ----------
    operator : FixedPolicyOperator
        ``T_pi`` of the decisions the solve recorded.
    solved : Values
        The solve's last iterate.
    discount : float
        The solve's discount.
    """
    if not discount < 1.0:
        return None, 0
    flat = LiveVector(operator)
    if flat.size == 0:
        return None, 0

    def F(x):
        return discount * flat.apply(x)

    x = flat.vector(solved)
    W, _ = lowered_sub_solution(F, x, x, discount, slack=rounding_slack(_problem_of(operator)))
    return (None if W is None else flat.values(W)), 1


def loses_mass_every_step(operator: FixedPolicyOperator) -> bool:
    """Every step of ``T_pi`` loses mass, so that ``T_pi`` has one fixed point in [0, 1]
    (docs/theory/synthesis.md section 7) and every ``W`` with ``0 <= W <= T_pi(W)`` lies below
    ``V_pi``.

    A grid step loses mass when its kernel has noise (a per-axis ``sigma > 0``: the stored masses
    are lower bounds of the cells' Gaussian masses, and the grid is bounded, so every row sums to
    less than 1), or else when it subtracts a ``delta > 0`` (of the layer switch the policy makes
    there); a robust layer is not taken.  A waypoint edge loses mass when it continues with a
    probability ``< 1``.

    Parameters
    ----------
    operator : FixedPolicyOperator
    """
    base = operator.base
    if base.grid is not None:
        if base.grid.layers.robust:
            return False
        noisy = bool(np.any(np.asarray(base.grid.abstraction.kernel_impl.noise.sigma) > 0.0))
        if not noisy and not _every_delta_positive(operator):
            return False
    return base.waypoint is None or bool(np.all(base.waypoint.p_edge < 1.0))


def _every_delta_positive(operator: FixedPolicyOperator) -> bool:
    """``delta_ij > 0`` for every layer switch ``i -> j`` the policy makes at a live state."""
    base = operator.base
    assert base.grid is not None and operator.decisions.grid_layer is not None  # a grid policy decides its layers
    layer = np.asarray(operator.decisions.grid_layer)[:, base.live, :]
    return all(bool(np.all(base.grid.delta[i][layer[i]] > 0.0)) for i in range(base.grid.n_layers))


def unique_fixed_point_start(operator: FixedPolicyOperator, solved: Values) -> tuple[Values | None, int]:
    """``T_pi(W)`` for ``W`` the undiscounted solve's last iterate (clipped to [0, 1]) where every
    step loses mass and ``W <= T_pi(W)`` is computed to hold (or ``None``), and the sweeps spent.

    An undiscounted solve from 0 increases, ``L' <= L``, and its last sweep recorded the decisions
    ``pi`` with ``L = T_pi(L')``, so ``L <= T_pi(L)``: a sub-solution of ``T_pi``.  That alone does
    not place it below ``V_pi`` (the least fixed point), but when :func:`loses_mass_every_step`
    holds ``T_pi`` has one fixed point and ``W <= T_pi^k(W) <= T_pi^k(1) -> V_pi``.  The check is
    computed with the sweep's own lowering (every computed value lies below the exact step of what
    it read), so nothing is assumed of ``solved``; the sweep of the check is the start returned
    (below ``T_pi(V_pi) = V_pi`` too).  One sweep.

    Parameters
    ----------
    operator : FixedPolicyOperator
        ``T_pi`` of the decisions the solve recorded.
    solved : Values
        The solve's last iterate.
    """
    flat = LiveVector(operator)
    if flat.size == 0 or not loses_mass_every_step(operator):
        return None, 0
    W = np.clip(flat.vector(solved), 0.0, 1.0)
    if not np.all(np.isfinite(W)):  # a NaN is no value (and clips to NaN)
        return None, 0
    FW = flat.apply(W)
    return (flat.values(FW) if below_image(W, FW) else None), 1


def _problem_of(operator) -> SynthesisProblem | None:
    base = getattr(operator, "base", None)
    return None if base is None else base.problem

"""The certified table of all switches ``i -> j`` for one weighting matrix D (Lemma A.1)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InfeasiblePrecisionError
from ._search import raise_infeasible
from ._solver import PairSolver

__all__ = ["SWITCH_WEIGHT", "Table", "pair_weights", "solve_pairs"]

#: Weight of the switches i != j relative to the stays i -> i in the objectives over D and K:
#: staying in a layer is paid at every step, a switch only when taken.
SWITCH_WEIGHT = 1e-2


def pair_weights(NR: int) -> np.ndarray:
    """1 on the diagonal, :data:`SWITCH_WEIGHT` elsewhere."""
    return np.where(np.eye(NR, dtype=bool), 1.0, SWITCH_WEIGHT)


@dataclass
class Table:
    """Per switch: delta, F, r, lambda, status, solver; and the notes of the solves."""

    delta: np.ndarray
    F: np.ndarray
    r: np.ndarray
    lam: np.ndarray
    status: list[list[str]]
    solver: list[list[str]]
    notes: list[str]

    def weighted_r2(self) -> float:
        r = np.where(np.isfinite(self.r), self.r, 1e6)
        return float(np.sum(pair_weights(r.shape[0]) * r**2))

    def weighted_delta(self) -> float:
        return float(np.sum(pair_weights(self.delta.shape[0]) * self.delta))


def solve_pairs(pair: PairSolver, precisions, *, scalar, infeasible_switch, nw, n, diagnose: bool = True) -> Table:
    """Certify every switch (stays first) with the weighting and deviation of ``pair``; an
    infeasible stay always raises.

    With ``diagnose=False`` the error skips the bisection for the smallest feasible precision
    (its ``smallest_feasible`` is NaN): used inside the optimisation over D.

    Raises
    ------
    InfeasiblePrecisionError
        An infeasible stay, or an infeasible switch with ``infeasible_switch="raise"``.
    SolverError
        No solver certified a switch.
    """
    NR = precisions.shape[0]
    table = Table(
        delta=np.ones((NR, NR)), F=np.zeros((NR, NR, nw, n)), r=np.full((NR, NR), np.inf),
        lam=np.full((NR, NR), np.nan), status=[[""] * NR for _ in range(NR)],
        solver=[[""] * NR for _ in range(NR)], notes=[],
    )
    order = [(i, i) for i in range(NR)] + [(i, j) for i in range(NR) for j in range(NR) if i != j]
    for i, j in order:
        sol = pair.solve(float(precisions[i]), float(precisions[j]))
        if sol is None:
            if i == j or infeasible_switch == "raise":
                if not diagnose:
                    raise InfeasiblePrecisionError(
                        f"switch {precisions[i]:g} -> {precisions[j]:g} infeasible for this D",
                        eps=float(precisions[j]), smallest_feasible=math.nan)
                raise_infeasible(pair, pair.D, pair.deviation, float(precisions[i]), float(precisions[j]),
                                 scalar)
            table.status[i][j] = "infeasible (delta = 1: switch never useful)"
            continue
        table.delta[i, j], table.r[i, j], table.lam[i, j] = sol.delta, sol.r, sol.lam
        table.F[i, j] = sol.F
        table.status[i][j], table.solver[i][j] = sol.status, sol.solver
        table.notes += [f"switch {i}->{j}: {note}" for note in sol.notes]
    return table

"""Anderson acceleration of a fixed point ``x = F(x)`` on a box (the accelerated policy evaluation).

Type-II Anderson mixing with a window of the last ``memory`` differences; the small
least-squares problem is solved on a Gram matrix kept up to date one column at a time, so an
iteration costs one ``F`` and ``O(memory n)``.  Nothing here is a bound: the caller certifies
what it returns (``_warm_start.certified_warm_start``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["AndersonRun", "anderson_fixed_point"]


@dataclass
class AndersonRun:
    """The iterate with the smallest residual, ``F`` of it, and the work done.

    Attributes
    ----------
    x, fx : ndarray, shape (n,)
        The best iterate and ``F(x)``.
    residual : float
        ``max |F(x) - x|``.
    evaluations : int
        Calls of ``F``.
    """

    x: np.ndarray
    fx: np.ndarray
    residual: float
    evaluations: int


def anderson_fixed_point(F: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, *, memory: int,
                         residual_target: float, max_evaluations: int, lower: float = 0.0,
                         upper: float = 1.0, restart_after: int | None = None) -> AndersonRun:
    """Iterate Anderson-accelerated ``x = F(x)`` from ``x0``, every iterate clipped to ``[lower, upper]``.

    Parameters
    ----------
    F : callable
        The map, ``(n,) -> (n,)``.
    x0 : ndarray, shape (n,)
    memory : int
        Differences kept (``>= 1``).
    residual_target : float
        Stop when ``max |F(x) - x| <= residual_target``.
    max_evaluations : int
        Calls of ``F`` at most.
    lower, upper : float
        The box every iterate is clipped into (the map's values lie in it).
    restart_after : int, optional
        Clear the window when the best residual has not improved for this many iterations
        (default ``3 * memory``).

    Returns
    -------
    AndersonRun
    """
    m = int(memory)
    patience = 3 * m if restart_after is None else int(restart_after)
    n = x0.size
    dR = np.empty((m, n))
    dG = np.empty((m, n))
    gram = np.zeros((m, m))
    x = np.clip(np.asarray(x0, dtype=float), lower, upper)
    g = F(x)
    r = g - x
    evaluations, stored, head = 1, 0, 0
    best = AndersonRun(x, g, float(np.max(np.abs(r), initial=0.0)), evaluations)
    since_best = 0
    while best.residual > residual_target and evaluations < max_evaluations:
        if stored:
            rhs = dR[:stored] @ r
            A = gram[:stored, :stored]
            ridge = 1e-12 * max(float(np.trace(A)) / stored, 1e-300)
            gamma = np.linalg.lstsq(A + ridge * np.eye(stored), rhs, rcond=None)[0]
            x_new = g - gamma @ dG[:stored]
        else:
            x_new = g.copy()
        np.clip(x_new, lower, upper, out=x_new)
        g_new = F(x_new)
        evaluations += 1
        r_new = g_new - x_new
        dR[head] = r_new - r
        dG[head] = g_new - g
        stored = min(stored + 1, m)
        column = dR[:stored] @ dR[head]
        gram[head, :stored] = column
        gram[:stored, head] = column
        head = (head + 1) % m
        x, g, r = x_new, g_new, r_new
        residual = float(np.max(np.abs(r), initial=0.0))
        if residual < best.residual:
            best, since_best = AndersonRun(x, g, residual, evaluations), 0
        else:
            since_best += 1
            if since_best >= patience:  # stalled: restart the window from the best iterate
                x, g = best.x, best.fx
                r = g - x
                stored, head, since_best = 0, 0, 0
    best.evaluations = evaluations
    return best

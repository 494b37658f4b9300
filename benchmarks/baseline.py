"""A straightforward value iteration, as a first implementation would write it (issue 9, item 2).

* one ``scipy.sparse`` transition matrix per input, its rows computed cell by cell in a Python
  loop from the Gaussian CDF (``scipy.stats.norm.cdf`` of the cell edges around the mean
  ``A c + B u``, per-axis window of +-L cells with ``P(|w| > L h) <= 1e-12``, product of the
  per-axis masses);
* plain (eps = 0, delta = 0) value iteration over the grid x DFA product, one sparse
  mat-vec per input and live DFA state per sweep, the labels taken at the cell centres.

It uses the same stopping rule as :func:`stochsynth.synthesis.synthesize` (stop when the
sup-norm change is below the tolerance, then one more sweep that records the policy), so its
values agree with ``synthesize(kernel="exact", eps=0, delta=0)`` to rounding.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy import sparse, stats

__all__ = ["naive_transition_matrices", "naive_value_iteration"]


def _axis_window(mean: float, lower: float, h: float, n: int, L: int, sigma: float):
    """Cells ``js`` of one axis within ``L`` of the mean's cell and their Gaussian masses."""
    j0 = int(math.floor((mean - lower) / h))
    js = np.arange(max(0, j0 - L), min(n, j0 + L + 1))
    edges = lower + np.append(js, js[-1] + 1) * h if js.size else np.zeros(1)
    cdf = stats.norm.cdf(edges, loc=mean, scale=sigma)
    return js, np.diff(cdf)


def naive_transition_matrices(system, grid, inputs, *, truncation: float = 1e-12) -> list:
    """One CSR matrix ``P_u (N, N)`` per input, filled row by row (Python loop over cells).

    Parameters
    ----------
    system : LinearStochasticSystem
        Needs a diagonal noise covariance (each row is a product of per-axis masses).
    grid : Grid
    inputs : InputGrid
    truncation : float
        Noise tail dropped per axis (the dropped mass counts as failure, like the sink).

    Returns
    -------
    list of scipy.sparse.csr_matrix
    """
    A, B = np.asarray(system.A), np.asarray(system.B)
    cov = np.asarray(system.Bw) @ np.asarray(system.Bw).T
    if np.any(cov - np.diag(np.diag(cov))):
        raise ValueError("the baseline needs a diagonal noise covariance")
    sigma = np.sqrt(np.diag(cov))
    lower, h, cells = grid.box.lower, grid.h, grid.cells
    z = stats.norm.isf(truncation / 2.0)
    L = [int(math.ceil(z * s / hh)) for s, hh in zip(sigma, h)]
    centres = grid.centers()
    matrices = []
    for u in inputs.points:
        indptr, indices, data = [0], [], []
        for c in centres:  # the cell-by-cell loop of a first implementation
            mean = A @ c + B @ u
            axes = [_axis_window(mean[i], lower[i], h[i], cells[i], L[i], sigma[i]) for i in range(grid.dim)]
            probs = axes[0][1]
            for _, m in axes[1:]:
                probs = np.multiply.outer(probs, m)
            cols = np.ravel_multi_index(np.meshgrid(*[js for js, _ in axes], indexing="ij"), cells).ravel()
            probs = probs.ravel()
            keep = probs > 0.0
            indices.append(cols[keep])
            data.append(probs[keep])
            indptr.append(indptr[-1] + int(keep.sum()))
        matrices.append(sparse.csr_matrix((np.concatenate(data), np.concatenate(indices), np.asarray(indptr)),
                                          shape=(grid.n_cells, grid.n_cells)))
    return matrices


def naive_value_iteration(matrices, dfa, regions, grid, C, *, tolerance: float = 1e-6,
                          max_iterations: int = 1000):
    """Plain value iteration on the product (eps = 0, delta = 0).

    Returns
    -------
    values : ndarray (n_states, N)
    iterations : int
    sweep_seconds : float
        Total time of the sweeps.
    """
    N = grid.n_cells
    letters = regions.label(grid.centers() @ np.asarray(C).T)
    nxt = np.asarray(dfa.table)[:, letters]  # (n_states, N): DFA state after entering cell n
    live = np.flatnonzero(~(np.asarray(dfa.accepting_mask) | np.asarray(dfa.trap_mask)))
    values = np.zeros((len(dfa.states), N))
    values[np.asarray(dfa.accepting_mask)] = 1.0
    cols = np.arange(N)
    t0 = time.perf_counter()
    iterations, last = 0, False
    while iterations < max_iterations:
        new = np.empty((live.size, N))
        for a, q in enumerate(live):
            W = values[nxt[q], cols]
            Q = np.stack([P @ W for P in matrices])  # (M, N)
            new[a] = np.clip(Q.max(axis=0), 0.0, 1.0)
            if last:
                Q.argmax(axis=0)  # the policy (recorded by a real implementation)
        change = float(np.max(np.abs(new - values[live])))
        values[live] = new
        iterations += 1
        if last:
            break
        last = change < tolerance
    return values, iterations, time.perf_counter() - t0

"""``check_similarity``: is a stored (eps, delta) relation a certificate, without solving again?

Every switch ``i -> j`` of a :class:`SimilarityResult` is checked as the quantification checks
its own solution (Lemma A.1): the contraction LMI at every vertex of the deviation box with the
stored ``lambda_ij``, ``F_ij`` and ``alpha_ij = eps_j / eps_i`` (:func:`contraction_holds`),
the stored radius ``r_ij`` at least the certified one of ``F_ij``, and the stored ``delta_ij``
at least ``delta_from_r(r_ij)``; the abstract input box inside ``U`` less the gain's reach on
the largest relation.  (``C^T C <= D`` is checked by :class:`~stochsynth.synthesis.GridLayers`.)
"""

from __future__ import annotations

import numpy as np

from ._checks import abar_of
from ._formulas import delta_from_r, deviation_vertices
from ._interface import abstract_inputs
from ._result import SimilarityResult
from ._verify import certified_radius, contraction_holds

__all__ = ["check_similarity"]


def check_similarity(system, sim: SimilarityResult) -> tuple[str, ...]:  # noqa: C901
    """Why ``sim`` is not a certificate for ``system`` (empty when every number checks).

    Parameters
    ----------
    system : LinearStochasticSystem
    sim : SimilarityResult
        Typically read back from a file.

    Returns
    -------
    tuple of str
    """
    reasons: list[str] = []
    eps = np.asarray(sim.precisions, dtype=float)
    nr = eps.size
    D = np.asarray(sim.D, dtype=float)  # C^T C <= D is checked by GridLayers
    Abar, abar_error = abar_of(system, None if sim.K is None else np.asarray(sim.K, dtype=float))
    vertices = deviation_vertices(np.asarray(sim.deviation, dtype=float))
    F = np.asarray(sim.F, dtype=float).reshape(nr, nr, system.nw, system.n)
    for i in range(nr):
        for j in range(nr):
            r, delta = float(sim.r[i, j]), float(sim.delta_matrix[i, j])
            if not np.isfinite(r):  # a switch marked infeasible: delta must be 1
                if delta < 1.0:
                    reasons.append(f"switch {i} -> {j} has no certified radius but delta {delta:g} < 1")
                continue
            alpha = eps[j] / eps[i]
            if not contraction_holds(Abar, system.Bw, D, F[i, j], float(sim.lam[i, j]), alpha, eps[i], vertices,
                                     abar_error=abar_error):
                reasons.append(f"switch {i} -> {j}: the stored F and lambda do not satisfy the contraction LMI")
                continue
            needed = certified_radius(D, F[i, j], eps[i])
            if needed is None or r < needed:
                reasons.append(f"switch {i} -> {j}: the stored radius {r:g} is below the certified {needed}")
            elif delta < delta_from_r(r):
                reasons.append(f"switch {i} -> {j}: the stored delta {delta:g} is below {delta_from_r(r):g} "
                               "of its radius")
    try:
        _, box = abstract_inputs(system.inputs, sim.K, D, float(np.max(eps)), None)  # U less K's reach
    except ValueError as exc:
        reasons.append(f"the stored gain leaves no abstract inputs: {exc}")
    else:
        if not (np.all(sim.abstract_inputs.lower >= box.lower) and np.all(sim.abstract_inputs.upper <= box.upper)):
            reasons.append("the stored abstract input box is larger than the one the gain leaves")
    return tuple(reasons)

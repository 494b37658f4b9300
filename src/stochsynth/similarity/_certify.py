"""``check_similarity``: is a stored (eps, delta) relation a certificate, without solving again?

Every switch ``i -> j`` of a :class:`SimilarityResult` is checked as the quantification checks
its own solution (Lemma A.1): the contraction LMI at every vertex of the deviation box with the
stored ``lambda_ij``, ``F_ij`` and ``alpha_ij = eps_j / eps_i`` (:func:`contraction_holds`),
the stored radius ``r_ij`` at least the certified one of ``F_ij``, and the stored ``delta_ij``
at least ``delta_from_r(r_ij)``; the abstract input box inside ``U`` less the gain's reach on
the largest relation.  (``C^T C <= D`` is checked by :class:`~stochsynth.synthesis.GridLayers`.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._checks import abar_of
from ._formulas import delta_from_r, deviation_vertices
from ._interface import abstract_inputs
from ._result import SimilarityResult
from ._verify import ContractionData, certified_radius, contraction_holds

__all__ = ["check_similarity"]


def check_similarity(system, sim: SimilarityResult) -> tuple[str, ...]:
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
    D = np.asarray(sim.D, dtype=float)  # C^T C <= D is checked by GridLayers
    stored = _StoredSwitches.of(system, sim, D)
    nr = stored.eps.size
    reasons = [why for i in range(nr) for j in range(nr) if (why := _switch_reason(stored, i, j)) is not None]
    if (why := _input_box_reason(system, sim, stored)) is not None:
        reasons.append(why)
    return tuple(reasons)


@dataclass(frozen=True)
class _StoredSwitches:
    """The stored switches of a relation and what each one is checked against."""

    eps: np.ndarray
    D: np.ndarray
    contraction: ContractionData
    F: np.ndarray
    r: np.ndarray
    lam: np.ndarray
    delta: np.ndarray

    @classmethod
    def of(cls, system, sim: SimilarityResult, D: np.ndarray) -> _StoredSwitches:
        """The switches of ``sim`` with the closed loop of its gain and the vertices of its deviation box."""
        eps = np.asarray(sim.precisions, dtype=float)
        nr = eps.size
        Abar, abar_error = abar_of(system, None if sim.K is None else np.asarray(sim.K, dtype=float))
        vertices = deviation_vertices(np.asarray(sim.deviation, dtype=float))
        F = np.asarray(sim.F, dtype=float).reshape(nr, nr, system.nw, system.n)
        contraction = ContractionData(Abar, system.Bw, D, vertices, abar_error=abar_error)
        return cls(eps, D, contraction, F, sim.r, sim.lam, sim.delta_matrix)


def _switch_reason(stored: _StoredSwitches, i: int, j: int) -> str | None:
    """Why the stored switch ``i -> j`` is not certified (None when it is)."""
    r, delta = float(stored.r[i, j]), float(stored.delta[i, j])
    eps = stored.eps
    if not np.isfinite(r):  # a switch marked infeasible: delta must be 1
        return None if delta >= 1.0 else f"switch {i} -> {j} has no certified radius but delta {delta:g} < 1"
    alpha = eps[j] / eps[i]
    F = stored.F[i, j]
    if not contraction_holds(stored.contraction, F, float(stored.lam[i, j]), alpha, eps[i]):
        return f"switch {i} -> {j}: the stored F and lambda do not satisfy the contraction LMI"
    needed = certified_radius(stored.D, F, eps[i])
    if needed is None or r < needed:
        return f"switch {i} -> {j}: the stored radius {r:g} is below the certified {needed}"
    if delta < delta_from_r(r):
        return f"switch {i} -> {j}: the stored delta {delta:g} is below {delta_from_r(r):g} of its radius"
    return None


def _input_box_reason(system, sim: SimilarityResult, stored: _StoredSwitches) -> str | None:
    """Why the stored abstract input box is not inside ``U`` less the gain's reach on the largest
    relation (None when it is)."""
    try:
        _, box = abstract_inputs(system.inputs, sim.K, stored.D, float(np.max(stored.eps)), None)
    except ValueError as exc:
        return f"the stored gain leaves no abstract inputs: {exc}"
    if not (np.all(sim.abstract_inputs.lower >= box.lower) and np.all(sim.abstract_inputs.upper <= box.upper)):
        return "the stored abstract input box is larger than the one the gain leaves"
    return None

"""stochsynth.similarity: certified (eps, delta) by the LMIs of Lemma A.1; waypoint precision.

* :func:`quantify` -- delta for one precision or the matrix ``delta_ij`` of a set of layers.
* :func:`precision_for_delta` -- the inverse question for a single layer.
* :func:`smallest_feasible_precision` -- below it no delta < 1 exists.
* :func:`optimize_weighting` -- the weighting matrix D (eq:LMI_D) by ``P = D^{-1}``.
* :func:`waypoint_precision` / :func:`waypoint_bound` -- eps_w of the waypoint layer (App. B).
"""

from .lmi import (
    SimilarityResult,
    contraction_matrix,
    delta_from_r,
    deviation_vertices,
    feedback_input_bound,
    input_bound_matrix,
    optimize_weighting,
    precision_for_delta,
    quantify,
    r_from_delta,
    smallest_feasible_precision,
)
from .waypoint import WaypointPrecision, waypoint_bound, waypoint_precision, weighted_norm

__all__ = [
    "SimilarityResult",
    "WaypointPrecision",
    "contraction_matrix",
    "delta_from_r",
    "deviation_vertices",
    "feedback_input_bound",
    "input_bound_matrix",
    "optimize_weighting",
    "precision_for_delta",
    "quantify",
    "r_from_delta",
    "smallest_feasible_precision",
    "waypoint_bound",
    "waypoint_precision",
    "weighted_norm",
]

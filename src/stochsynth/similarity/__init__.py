"""stochsynth.similarity: certified (eps, delta) by the LMIs of Lemma A.1; waypoint precision.

* :func:`quantify` -- delta for one precision or the matrix ``delta_ij`` of a set of layers.
* :func:`precision_for_delta` -- the inverse question for a single layer.
* :func:`smallest_feasible_precision` -- below it no delta < 1 exists.
* :func:`lmi_precisions` -- precisions for several layers chosen by the tool (the fallback of
  ``[grid] relation = "auto"``), with their certified relation (:class:`PrecisionChoice`).
* :func:`optimize_weighting` -- the weighting matrix D (eq:LMI_D) by ``P = D^{-1}``.
* :func:`interface_gain` -- a gain K of ``u = uh + K (x - xh)`` minimising delta (searched as a
  :class:`GainSearch` says).
* :class:`LmiSettings` -- how the LMIs are solved (solvers, margin, infeasible switches), one
  object for every function above.
* :func:`interface_input_box` -- the abstract input box that leaves room for ``K (x - xh)``.
* :func:`reach_relation` -- delta = 0 with per-step bounds of the tracking error, or an invariant
  error set for unbounded specifications; :func:`reach_gain` -- its interface gain, chosen.
* :func:`waypoint_bound` / :func:`waypoint_precision` -- eps_w and the tube radii of the waypoint
  layer (App. B or the exact covariance); :func:`waypoint_gain`, :func:`waypoint_shape` -- K and Dw.

Theory: ``docs/theory/similarity.md``.
"""

from ._certify import check_similarity
from ._formulas import delta_from_r, r_from_delta
from ._gain import interface_gain
from ._interface import interface_input_box
from ._precisions import PrecisionChoice, lmi_precisions
from ._quantify import quantify
from ._reach import InvariantBounds, ReachRelation, reach_relation
from ._reach_gain import GainCandidate, GainChoice, reach_gain
from ._result import SimilarityResult
from ._search import precision_for_delta, smallest_feasible_precision
from ._settings import GainSearch, LmiSettings
from ._tube import WaypointPrecision, appendix_b_slack, waypoint_bound, waypoint_precision
from ._tube_gain import waypoint_gain, waypoint_shape
from ._weighting import optimize_weighting

__all__ = [
    "appendix_b_slack",
    "GainCandidate",
    "GainChoice",
    "GainSearch",
    "InvariantBounds",
    "LmiSettings",
    "PrecisionChoice",
    "ReachRelation",
    "SimilarityResult",
    "WaypointPrecision",
    "check_similarity",
    "delta_from_r",
    "interface_gain",
    "interface_input_box",
    "lmi_precisions",
    "precision_for_delta",
    "optimize_weighting",
    "quantify",
    "r_from_delta",
    "reach_gain",
    "reach_relation",
    "smallest_feasible_precision",
    "waypoint_bound",
    "waypoint_gain",
    "waypoint_precision",
    "waypoint_shape",
]

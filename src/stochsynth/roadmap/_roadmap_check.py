"""``check_roadmap``: is a stored roadmap what its system and regions give (for ``verify``)?

Each edge's nominal path is recomputed from its source waypoint and stored inputs
(``z_{k+1} = A z_k + B v_k + c``) and checked as the edge search checks its candidates: the
inputs in the input boxes its tubes leave, the tube centres inside X, the end within the
roadmap's endpoint slack of the target (Dw-norm), every tube carrying one letter, the letters the
stored ones; each waypoint's ellipsoid carries its stored letter.
"""

from __future__ import annotations

import numpy as np

from ._edges import EdgeTubes, _linear_constraints_hold, _tube_letters, edge_problem, nominal_states
from ._roadmap import WaypointRoadmap
from ._wp_geometry import ellipsoid_letters

__all__ = ["check_roadmap"]

#: Largest relative difference between a stored nominal state and the recomputed one.
NOMINAL_TOLERANCE = 1e-9


def check_roadmap(roadmap: WaypointRoadmap, system, regions) -> tuple[str, ...]:
    """Why ``roadmap`` is not what ``system`` and ``regions`` give (empty when it is).

    Parameters
    ----------
    roadmap : WaypointRoadmap
    system : LinearStochasticSystem
    regions : RegionSet

    Returns
    -------
    tuple of str
    """
    reasons: list[str] = []
    points = np.asarray(roadmap.points, dtype=float)
    letters, ok = ellipsoid_letters(points, float(roadmap.eps_w), roadmap.Dw, system.C, regions)
    bad = np.flatnonzero(~ok | (letters != np.asarray(roadmap.letters)))
    if bad.size:
        reasons.append(f"{bad.size} waypoint(s) do not carry their stored letter (first: waypoint {int(bad[0])})")
    edges = roadmap.edges
    if not len(edges):
        return tuple(reasons)
    tubes = EdgeTubes(roadmap.Dw, roadmap.K, roadmap.tube_radii, int(roadmap.steps), float(roadmap.endpoint_slack))
    prob = edge_problem(system, regions, tubes, False)
    if prob is None:
        return (*reasons, "the roadmap's tubes leave no input, yet it has edges")
    v = np.asarray(edges.inputs, dtype=float).reshape(len(edges), -1)
    z = nominal_states(prob, points[edges.source], v)
    stored = np.asarray(edges.states, dtype=float)
    off = np.abs(z - stored) > NOMINAL_TOLERANCE * (1.0 + np.abs(z))
    if np.any(off):
        reasons.append(f"{int(np.any(off, axis=(1, 2)).sum())} edge(s) whose nominal states are not A z + B v + c")
    miss = np.linalg.norm((z[:, -1] - points[edges.target]) @ prob.Dw_root, axis=1)
    far = miss > prob.end_tolerance
    if np.any(far):
        reasons.append(f"{int(far.sum())} edge(s) end farther than the endpoint slack from their target")
    if not np.all(_linear_constraints_hold(prob, v, z)):
        reasons.append("some edge inputs leave the input box the tubes leave, or a tube centre leaves X")
    tube_letters, one_letter = _tube_letters(prob, z, np.asarray(roadmap.letters)[edges.target])
    if not np.all(one_letter):
        reasons.append(f"{int((~one_letter).sum())} edge(s) with a tube that meets a region's boundary")
    wrong = np.any(tube_letters != np.asarray(edges.letters), axis=1)
    if np.any(wrong):
        reasons.append(f"{int(wrong.sum())} edge(s) whose stored letters are not their tubes' letters")
    return tuple(reasons)

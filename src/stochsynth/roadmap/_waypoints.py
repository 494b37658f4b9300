"""The discretization-free waypoint layer: a roadmap of tubes (section 3.2, Alg. 1, eq:MPRM).

A *waypoint* ``x_w`` carries the ellipsoid (eq:epsSet) ``E(x_w) = {x : ||x - x_w||_Dw <= eps_w}``.
An *edge* ``x_w -> x_w'`` is a nominal path ``z+ = A z + B v + c`` of ``n_s`` steps from ``x_w``
to ``x_w'``, tracked by ``u = v + K (x - z)``, whose tubes ``E_{rho_k}(z_k)`` lie in ``X`` with
one letter each and whose inputs ``v_k`` lie in ``U`` shrunk by ``K E_{rho_k}(0)``.  From every
start in ``E(x_w)`` the tubes ``1..k`` hold with probability at least ``(1 - delta_w)**k``
(``stochsynth.similarity.waypoint_bound``: App. B or the covariance tube); the DFA run along an edge
is fixed by its letters.  Derivations: ``docs/theory/waypoints.md``.

Private modules: ``_wp_geometry`` (well-posedness), ``_edges`` (the LP/QP edge search),
``_roadmap`` (data types), ``_roadmap_sampling`` (Alg. 1 and the goal-directed tree),
``_samplers`` (their options, :class:`UniformSampler` and :class:`GoalSampler`),
``_waypoint_tube`` (the tube's options, :class:`WaypointTube`, and their resolution).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import networkx as nx
import numpy as np

from .._options import SAMPLERS, Sampler
from .._validation import readonly_array as _readonly
from ..errors import InvalidValueError, SpecificationError
from ..model import Box, LinearStochasticSystem, RegionSet
from ..model import check_linear_system as check_system
from ._edges import ENDPOINT_TOLERANCE, EdgeTubes, edge_problem
from ._roadmap import RoadmapStats, WaypointEdges, WaypointRoadmap
from ._roadmap_sampling import (
    RoadmapBuilder,
    coverage_lattice,
    covered_by,
    goal_connected,
    needed_atoms,
    strongly_connected,
)
from ._samplers import GoalSampler, RoadmapSampler, UniformSampler, points_option
from ._waypoint_tube import ResolvedTube, WaypointTube, resolve_tube
from ._wp_geometry import (
    GEOMETRY_TOLERANCE,
    ellipsoid_in_box,
    ellipsoid_letters,
    region_geometries,
    shrunk_input_box,
)

__all__ = [
    "GoalSampler",
    "UniformSampler",
    "WaypointTube",
    "roadmap_graph",
    "ENDPOINT_TOLERANCE",
    "GEOMETRY_TOLERANCE",
    "SAMPLERS",
    "RoadmapStats",
    "WaypointEdges",
    "WaypointRoadmap",
    "build_roadmap",
    "ellipsoid_in_box",
    "ellipsoid_letters",
    "shrunk_input_box",
]

def roadmap_graph(points, letters, source, target) -> nx.DiGraph:
    """The roadmap's directed graph: one node per waypoint (its point and letter), one edge per
    edge index ``e`` (attribute ``edge``).

    Parameters
    ----------
    points : ndarray, shape (W, n)
    letters : ndarray of int, shape (W,)
    source, target : ndarray of int, shape (E,)
    """
    graph = nx.DiGraph()
    graph.add_nodes_from((w, {"point": tuple(points[w]), "letter": int(letters[w])}) for w in range(points.shape[0]))
    graph.add_edges_from((int(s), int(t), {"edge": e}) for e, (s, t) in enumerate(zip(source, target)))
    return graph


def build_roadmap(
    system: LinearStochasticSystem,
    regions: RegionSet,
    dfa=None,
    *,
    tube: WaypointTube,
    rng: np.random.Generator,
    sampler: RoadmapSampler,
) -> WaypointRoadmap:
    """Build a waypoint roadmap: Alg. 1 (:class:`UniformSampler`) or goal-directed (:class:`GoalSampler`).

    Parameters
    ----------
    system : LinearStochasticSystem
    regions : RegionSet
        Output regions (letters are bit masks over ``regions.atoms``).
    dfa : DFA, optional
        Checked for the atom order; with a :class:`GoalSampler` without ``entry_box`` it says
        which regions are goals (those whose letter moves a live DFA state).
    tube : WaypointTube
        The tubes of the edges: tracking gain ``K`` (or ``"auto"``), steps ``n_s`` per edge,
        per-step exit budget ``delta_w``, waypoint radius ``eps_w`` (computed by default), shape
        ``Dw`` and construction (App. B or the covariance tube).
    rng : numpy.random.Generator
    sampler : UniformSampler or GoalSampler
        How the roadmap grows, with its options (candidates per round, rounds, coverage lattice,
        hand-placed waypoints, ...).

    Returns
    -------
    WaypointRoadmap
        Lack of strong connectivity or coverage is reported (``stats``), not raised.

    Raises
    ------
    InvalidValueError
        Bad options, a non-well-posed extra waypoint, or a tube that cannot be computed.
    ShapeError
        Arrays of the wrong shape.
    SpecificationError
        ``dfa.atoms`` differs from ``regions.atoms``.
    """
    t_start = time.perf_counter()
    check_system(system)
    if not isinstance(tube, WaypointTube):
        raise InvalidValueError(f"tube must be a WaypointTube (stochsynth.roadmap), got {type(tube).__name__}")
    if not isinstance(sampler, RoadmapSampler):
        raise InvalidValueError("sampler must be a UniformSampler or a GoalSampler (stochsynth.roadmap), "
                                f"got {type(sampler).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise InvalidValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if dfa is not None and tuple(dfa.atoms) != tuple(regions.atoms):
        raise SpecificationError(
            f"the DFA's atoms {tuple(dfa.atoms)} differ from the regions' atoms {tuple(regions.atoms)}"
        )
    box = sampler.gridded_box(system.n)
    starts = sampler.start_points(system.n)

    resolved = resolve_tube(system, tube)
    Dw = resolved.Dw
    geoms = region_geometries(regions, system.C, Dw)
    prob = edge_problem(system, regions, EdgeTubes(Dw, resolved.K, resolved.radii, tube.steps, resolved.slack),
                        sampler.qp_fallback, geoms=geoms)
    b = RoadmapBuilder(system, regions, prob, geoms, resolved.eps_w, Dw, entry_box=box,
                       needed=needed_atoms(dfa, len(regions.atoms)))
    _add_extra_waypoints(b, points_option("extra_waypoints", sampler.extra_waypoints, system.n))

    lattice = coverage_lattice(system.states, sampler.coverage_points)
    outside = np.ones(lattice.shape[0], bool) if box is None else ~box.contains(lattice)
    rounds, n_seeds, reason = sampler.grow(b, rng, lattice=lattice, outside=outside, n=system.n)
    if prob is None and reason not in ("no_seeds",):
        reason = "no_inputs"
    growth = _Growth(sampler.name, int(rounds), int(n_seeds), reason, lattice, outside, box, starts, t_start)
    return _finish(b, resolved, tube.steps, tube.delta_w, growth)


def _add_extra_waypoints(b: RoadmapBuilder, extra: np.ndarray | None) -> None:
    """Add the hand-placed waypoints (connected by the sampler's first round); each must be well-posed."""
    if extra is None:
        return
    letters, ok = b.well_posed(extra)
    if not np.all(ok):
        i = int(np.flatnonzero(~ok)[0])
        raise InvalidValueError(
            f"extra waypoint {i} at {extra[i].tolist()} is not well-posed: its ellipsoid leaves the "
            "state space or does not carry one letter"
        )
    b.add_points(extra, letters)


@dataclass(frozen=True, eq=False)
class _Growth:
    """How the roadmap grew, for its statistics."""

    sampler: Sampler
    rounds: int
    n_seeds: int
    reason: str
    lattice: np.ndarray
    outside: np.ndarray
    box: Box | None
    starts: np.ndarray | None
    t_start: float


def _finish(b: RoadmapBuilder, tube: ResolvedTube, steps: int, delta_w: float, growth: _Growth) -> WaypointRoadmap:
    """The roadmap of the grown builder ``b`` (its system, regions and shape ``Dw``), its edges sorted."""
    system, regions, Dw = b.system, b.regions, b.Dw
    src, tgt, ins, sts, lets = b.edge_arrays()
    order = np.lexsort((tgt, src))
    m = system.m
    edges = WaypointEdges(
        source=src[order], target=tgt[order], inputs=ins[order].reshape(-1, steps, m),
        states=sts[order], letters=lets[order],
    )
    points, letters = b.points, b.letters
    W = points.shape[0]
    connected, n_components = strongly_connected(W, edges.source, edges.target)
    goal = b.goal_mask() if W else np.zeros(0, bool)
    gc = goal_connected(W, edges.source, edges.target, goal)
    return WaypointRoadmap(
        points=_readonly(points),
        eps_w=float(tube.eps_w),
        Dw=_readonly(Dw),
        K=_readonly(tube.K),
        steps=steps,
        delta_w=float(delta_w),
        letters=_readonly(letters, np.int64),
        atoms=tuple(regions.atoms),
        edges=edges,
        graph=roadmap_graph(points, letters, edges.source, edges.target),
        strongly_connected=bool(connected),
        n_components=int(n_components),
        tube=tube.tube,
        tube_radii=np.asarray(tube.radii, float),
        endpoint_slack=float(tube.slack),
        goal=goal,
        goal_connected=gc,
        stats=_stats(b, growth, points[gc], Dw, tube.eps_w, len(edges), int(goal.sum()), int(gc.sum())),
        system=system,
        regions=regions,
    )


def _stats(b, growth: _Growth, goal_connected_points, Dw, eps_w: float, n_edges: int, n_goal: int,
           n_goal_connected: int) -> RoadmapStats:
    """The roadmap's statistics: its growth, its size, the coverage of the lattice and of the starts."""
    has_goal_set = growth.box is not None or bool(np.any(b.needed))
    covered = covered_by(growth.lattice, goal_connected_points, Dw, eps_w)
    outside = growth.outside
    coverage = float(np.mean(covered)) if has_goal_set else float("nan")
    coverage_out = float(np.mean(covered[outside])) if (growth.box is not None and outside.any()) else float("nan")
    starts_cov = (None if growth.starts is None else
                  tuple(bool(c) for c in covered_by(growth.starts, goal_connected_points, Dw, eps_w)))
    counters = b.prob.counters if b.prob is not None else {"pairs": 0, "least_norm": 0, "lp": 0, "qp": 0}
    return RoadmapStats(
        sampler=growth.sampler, stop_reason=growth.reason, rounds=growth.rounds, n_candidates=int(b.n_candidates),
        n_seeds=growth.n_seeds, n_waypoints=int(b.points.shape[0]), n_edges=n_edges, n_goal=n_goal,
        n_goal_connected=n_goal_connected, pairs_tested=int(counters["pairs"]),
        least_norm_paths=int(counters["least_norm"]), lp_solves=int(counters["lp"]),
        qp_solves=int(counters["qp"]), coverage=coverage, coverage_outside_entry_box=coverage_out,
        lattice_points=int(growth.lattice.shape[0]), start_states_covered=starts_cov,
        build_seconds=time.perf_counter() - growth.t_start,
    )

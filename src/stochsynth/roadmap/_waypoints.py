"""The discretization-free waypoint layer: a roadmap of tubes (section 3.2, Alg. 1, eq:MPRM).

A *waypoint* ``x_w`` carries the ellipsoid (eq:epsSet) ``E(x_w) = {x : ||x - x_w||_Dw <= eps_w}``.
An *edge* ``x_w -> x_w'`` is a nominal path ``z+ = A z + B v + c`` of ``n_s`` steps from ``x_w``
to ``x_w'``, tracked by ``u = v + K (x - z)``, whose tubes ``E_{rho_k}(z_k)`` lie in ``X`` with
one letter each and whose inputs ``v_k`` lie in ``U`` shrunk by ``K E_{rho_k}(0)``.  From every
start in ``E(x_w)`` the tubes ``1..k`` hold with probability at least ``(1 - delta_w)**k``
(``stochsynth.similarity.waypoint_bound``: App. B or the covariance tube); the DFA run along an edge
is fixed by its letters.  Derivations: ``docs/theory/waypoints.md``.

Private modules: ``_wp_geometry`` (well-posedness), ``_edges`` (the LP/QP edge search),
``_roadmap`` (data types), ``_roadmap_sampling`` (Alg. 1 and the goal-directed tree).
"""

from __future__ import annotations

import time

import networkx as nx
import numpy as np

from .._options import DEFAULT_MAX_ROUNDS, DEFAULT_SAMPLER, DEFAULT_TUBE, SAMPLERS, Sampler, Tube
from .._validation import as_int, as_matrix, require_finite
from .._validation import readonly_array as _readonly
from ..errors import InvalidValueError, ShapeError, SpecificationError
from ..model import RegionSet
from ..model._system import LinearStochasticSystem, _as_box
from ..similarity._checks import check_system
from ..similarity._tube import (
    TUBES,
    WaypointPrecision,
    appendix_b_slack,
    waypoint_bound,
    waypoint_gain,
    waypoint_shape,
)
from ._edges import ENDPOINT_TOLERANCE, edge_problem
from ._roadmap import RoadmapStats, WaypointEdges, WaypointRoadmap
from ._roadmap_sampling import (
    RoadmapBuilder,
    coverage_lattice,
    covered_by,
    goal_connected,
    grow_goal,
    grow_uniform,
    needed_atoms,
    strongly_connected,
)
from ._wp_geometry import (
    GEOMETRY_TOLERANCE,
    check_shape_matrix,
    ellipsoid_in_box,
    ellipsoid_letters,
    region_geometries,
    shrunk_input_box,
)

__all__ = [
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

def _positive_int(name, value, minimum=1) -> int:
    return as_int(name, value, minimum=minimum, expected=f"an integer >= {minimum}")


def _check_options(system, samples, steps, delta_w, max_rounds):
    check_system(system)
    if not (0.0 <= delta_w < 1.0):
        raise InvalidValueError(f"delta_w must lie in [0, 1), got {delta_w!r}")
    _positive_int("steps", steps)
    _positive_int("samples", samples, 0)
    _positive_int("max_rounds", max_rounds)


def _resolve_gain_and_shape(system, K, Dw, delta_w, steps, tube, input_reserve):
    if isinstance(K, str):
        if K != "auto":
            raise InvalidValueError(f"K must be an (m, n) matrix or 'auto', got {K!r}")
        K = waypoint_gain(system, delta_w=delta_w, steps=steps, tube=tube,
                          Dw=None if isinstance(Dw, str) else Dw, input_reserve=input_reserve)
    K = as_matrix("K", K, (system.m, system.n))
    if isinstance(Dw, str):
        if Dw != "stationary":
            raise InvalidValueError(f"Dw must be an (n, n) matrix, None or 'stationary', got {Dw!r}")
        Dw = waypoint_shape(system, K)
    return K, check_shape_matrix(Dw, system.n)


def _resolve_tube(system, K, Dw, eps_w, delta_w, steps, tube):
    """``(eps_w, radii (steps+1,), tube, endpoint slack)``."""
    if tube not in TUBES:
        raise InvalidValueError(f"tube must be one of {TUBES}, got {tube!r}")
    if isinstance(eps_w, WaypointPrecision):
        if eps_w.delta_w != delta_w:
            raise InvalidValueError(
                f"eps_w was computed for delta_w = {eps_w.delta_w}, but delta_w = {delta_w} was given"
            )
        return float(eps_w.eps_w), eps_w.radii(steps), eps_w.tube, float(eps_w.endpoint_slack)
    if eps_w is None:
        prec = waypoint_bound(system, K, delta_w, Dw=Dw, tube=tube, steps=steps)
        return prec.eps_w, prec.radii(steps), tube, prec.endpoint_slack
    eps = float(eps_w)
    if not np.isfinite(eps) or eps <= 0:
        raise InvalidValueError(f"eps_w must be finite and > 0, got {eps_w!r}")
    if tube == "covariance":
        prec = waypoint_bound(system, K, delta_w, Dw=Dw, tube=tube, steps=steps, eps_w=eps)
        return prec.eps_w, prec.radii(steps), tube, prec.endpoint_slack
    return eps, np.full(steps + 1, eps), tube, _given_radius_slack(system, K, Dw, eps, delta_w)


def _given_radius_slack(system, K, Dw, eps, delta_w) -> float:
    """App. B's certified endpoint slack of a given radius (``appendix_b_slack``); a radius App. B
    does not back is trusted as given, with a relative endpoint tolerance of 1e-12 (such a
    roadmap is not certified: ``SynthesisProblem`` reports the radius)."""
    slack = 0.0
    if 0.0 < delta_w < 1.0:
        try:
            slack = appendix_b_slack(system, K, Dw, delta_w, eps)
        except InvalidValueError:
            slack = 0.0
    return max(slack, 1e-12 * eps)


def _points_option(name, value, n) -> np.ndarray | None:
    if value is None:
        return None
    pts = np.array(value, dtype=float)
    if pts.ndim == 1 and pts.shape[0] == n:
        pts = pts[None]
    if pts.ndim != 2 or pts.shape[1] != n:
        raise ShapeError(f"{name} must have shape (k, {n}), got shape {pts.shape}")
    require_finite(name, pts)
    return pts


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


def build_roadmap(  # noqa: PLR0913
    system: LinearStochasticSystem,
    regions: RegionSet,
    dfa=None,
    *,
    eps_w=None,
    K,
    samples: int,
    steps: int,
    delta_w: float,
    rng: np.random.Generator,
    Dw=None,
    max_rounds: int = DEFAULT_MAX_ROUNDS,
    require_strongly_connected: bool = True,
    extra_waypoints=None,
    qp_fallback: bool = True,
    tube: Tube = DEFAULT_TUBE,
    sampler: Sampler = DEFAULT_SAMPLER,
    entry_box=None,
    start_states=None,
    include_start_states: bool = True,
    n_entry: int = 12,
    seed_pool: int = 4000,
    coverage_points: int = 2500,
    max_waypoints: int = 400,
    goal_bias: float = 0.8,
    patience: int = 3,
    input_reserve: float = 0.3,
) -> WaypointRoadmap:
    """Build a waypoint roadmap: Alg. 1 (``sampler="uniform"``) or goal-directed (``"goal"``).

    Parameters
    ----------
    system : LinearStochasticSystem
    regions : RegionSet
        Output regions (letters are bit masks over ``regions.atoms``).
    dfa : DFA, optional
        Checked for the atom order; with ``sampler="goal"`` and no ``entry_box`` it says which
        regions are goals (those whose letter moves a live DFA state).
    eps_w : float or WaypointPrecision, optional
        Waypoint radius.  ``None`` (default): computed by
        ``stochsynth.similarity.waypoint_bound`` with ``tube``.  A number with
        ``tube="appendix_b"`` is used for every tube as given (the paper's 2.6825); with
        ``"covariance"`` the intermediate radii are computed for it.  A ``WaypointPrecision``
        brings its own tube radii.  Edges end within ``endpoint_slack`` (Dw-norm) of their
        target, the margin the tube leaves (a given App. B radius below App. B's value is
        trusted as given, with a 1e-12 relative endpoint tolerance).
    K : array_like, shape (m, n), or "auto"
        Tracking gain; ``"auto"``: ``waypoint_gain`` (LQR gain minimising eps_w under the input
        bounds, keeping ``input_reserve`` of each input range for the nominal inputs).
    samples : int
        Candidate points per round (uniform in ``X`` for ``"uniform"``; steered towards uncovered
        space for ``"goal"``).
    steps : int
        ``n_s``, steps per edge.
    delta_w : float
        Per-step exit budget of the tubes.
    rng : numpy.random.Generator
    Dw : array_like, shape (n, n), None or "stationary"
        Ellipsoid shape; identity by default; ``"stationary"``: inverse stationary covariance of
        the tracking error (``waypoint_shape``).
    max_rounds : int
        Bound on sampling rounds.
    require_strongly_connected : bool
        ``"uniform"`` only: resample until strongly connected (``False``: one round).
    extra_waypoints : array_like, shape (k, n), optional
        Waypoints placed by hand (added first; each must be well-posed).
    qp_fallback : bool
        Try the bounded minimum-energy QP when the LP path is not one-letter.
    tube : {"appendix_b", "covariance"}
        Tube construction when ``eps_w`` is not a ``WaypointPrecision``.
    sampler : {"uniform", "goal"}
    entry_box : Box or (lower, upper), optional
        ``"goal"``: the gridded box; goal waypoints are those whose ellipsoid lies inside it
        (the waypoint -> grid switch of Def. 6.1 needs that).  Without it the goals are
        ellipsoids inside a region the DFA needs.  Also defines the coverage statistics.
    start_states : array_like, shape (k, n), optional
        ``"goal"``: grow until these (instead of a lattice of ``X``) are covered.
    include_start_states : bool
        ``"goal"``: offer the uncovered start states themselves as waypoints.
    n_entry : int
        ``"goal"``: goal waypoints placed first, spread over their feasible set.
    seed_pool : int
        ``"goal"``: points drawn in the feasible centre box to choose the goal waypoints from.
    coverage_points : int
        Points of the coverage lattice of ``X`` (about; a per-axis lattice).
    max_waypoints : int
        ``"goal"``: stop growing at this many waypoints.
    goal_bias : float in [0, 1]
        ``"goal"``: share of candidates steered towards uncovered targets (the rest uniform).
    patience : int
        ``"goal"``: stop after this many rounds without an accepted waypoint.
    input_reserve : float in (0, 1)
        With ``K="auto"``: share of each input's half range kept for the nominal inputs.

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
    _check_options(system, samples, steps, delta_w, max_rounds)
    steps, samples, max_rounds = int(steps), int(samples), int(max_rounds)
    delta_w = float(delta_w)
    if sampler not in SAMPLERS:
        raise InvalidValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
    if not isinstance(rng, np.random.Generator):
        raise InvalidValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if dfa is not None and tuple(dfa.atoms) != tuple(regions.atoms):
        raise SpecificationError(
            f"the DFA's atoms {tuple(dfa.atoms)} differ from the regions' atoms {tuple(regions.atoms)}"
        )
    if not (0.0 <= float(goal_bias) <= 1.0):
        raise InvalidValueError(f"goal_bias must lie in [0, 1], got {goal_bias!r}")
    n_entry = _positive_int("n_entry", n_entry)
    seed_pool = _positive_int("seed_pool", seed_pool)
    coverage_points = _positive_int("coverage_points", coverage_points)
    max_waypoints = _positive_int("max_waypoints", max_waypoints)
    patience = _positive_int("patience", patience)
    box = None if entry_box is None else _as_box("entry_box", entry_box, system.n)
    starts = _points_option("start_states", start_states, system.n)

    K, Dw = _resolve_gain_and_shape(system, K, Dw, delta_w, steps, tube, input_reserve)
    eps_w, radii, tube, slack = _resolve_tube(system, K, Dw, eps_w, delta_w, steps, tube)
    geoms = region_geometries(regions, system.C, Dw)
    prob = edge_problem(system, regions, Dw, K, radii, steps, qp_fallback, slack, geoms=geoms)
    needed = needed_atoms(dfa, len(regions.atoms))
    b = RoadmapBuilder(system, regions, prob, geoms, eps_w, Dw, entry_box=box, needed=needed)

    extra = _points_option("extra_waypoints", extra_waypoints, system.n)
    if extra is not None:
        letters, ok = b.well_posed(extra)
        if not np.all(ok):
            i = int(np.flatnonzero(~ok)[0])
            raise InvalidValueError(
                f"extra waypoint {i} at {extra[i].tolist()} is not well-posed: its ellipsoid leaves the "
                "state space or does not carry one letter"
            )
        b.add_points(extra, letters)  # connected by the sampler's first round

    lattice = coverage_lattice(system.states, coverage_points)
    outside = np.ones(lattice.shape[0], bool) if box is None else ~box.contains(lattice)
    n_seeds = 0
    if sampler == "uniform":
        rounds, reason = grow_uniform(b, rng, samples=samples, max_rounds=max_rounds,
                                      require_strongly_connected=require_strongly_connected)
    else:
        targets = starts if starts is not None else lattice[outside]
        rounds, n_seeds, reason = grow_goal(
            b, rng, samples=samples, max_rounds=max_rounds, n_entry=n_entry, seed_pool=seed_pool,
            targets=targets, start_states=starts if include_start_states else None,
            max_waypoints=max_waypoints, goal_bias=float(goal_bias), patience=patience,
        )
    if prob is None and reason not in ("no_seeds",):
        reason = "no_inputs"
    return _finish(b, system, regions, K, Dw, eps_w, radii, tube, slack, steps, delta_w, rounds, reason,
                   sampler, n_seeds, lattice, outside, box, starts, t_start)


def _finish(b, system, regions, K, Dw, eps_w, radii, tube, slack, steps, delta_w, rounds, reason, sampler,  # noqa: PLR0913
            n_seeds, lattice, outside, box, starts, t_start) -> WaypointRoadmap:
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
    has_goal_set = box is not None or bool(np.any(b.needed))
    covered = covered_by(lattice, points[gc], Dw, eps_w)
    coverage = float(np.mean(covered)) if has_goal_set else float("nan")
    coverage_out = float(np.mean(covered[outside])) if (box is not None and outside.any()) else float("nan")
    starts_cov = None if starts is None else tuple(bool(c) for c in covered_by(starts, points[gc], Dw, eps_w))
    counters = b.prob.counters if b.prob is not None else {"pairs": 0, "least_norm": 0, "lp": 0, "qp": 0}
    stats = RoadmapStats(
        sampler=sampler, stop_reason=reason, rounds=int(rounds), n_candidates=int(b.n_candidates),
        n_seeds=int(n_seeds), n_waypoints=int(W), n_edges=len(edges), n_goal=int(goal.sum()),
        n_goal_connected=int(gc.sum()), pairs_tested=int(counters["pairs"]),
        least_norm_paths=int(counters["least_norm"]), lp_solves=int(counters["lp"]),
        qp_solves=int(counters["qp"]), coverage=coverage, coverage_outside_entry_box=coverage_out,
        lattice_points=int(lattice.shape[0]), start_states_covered=starts_cov,
        build_seconds=time.perf_counter() - t_start,
    )
    return WaypointRoadmap(
        points=_readonly(points),
        eps_w=float(eps_w),
        Dw=_readonly(Dw),
        K=_readonly(K),
        steps=steps,
        delta_w=float(delta_w),
        letters=_readonly(letters, np.int64),
        atoms=tuple(regions.atoms),
        edges=edges,
        graph=roadmap_graph(points, letters, edges.source, edges.target),
        strongly_connected=bool(connected),
        n_components=int(n_components),
        tube=tube,
        tube_radii=np.asarray(radii, float),
        endpoint_slack=float(slack),
        goal=goal,
        goal_connected=gc,
        stats=stats,
        system=system,
        regions=regions,
    )

"""Data types of the waypoint layer: edges, roadmap statistics, the roadmap (eq:MPRM)."""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from .._options import Sampler, Tube
from .._validation import readonly_array as _readonly
from ..errors import ShapeError
from ..model import Ellipsoid, LinearStochasticSystem, RegionSet

__all__ = ["RoadmapStats", "WaypointEdges", "WaypointRoadmap"]


@dataclass(frozen=True, eq=False)
class WaypointEdges:
    """Edges of a roadmap, sorted by ``(source, target)``.

    Attributes
    ----------
    source, target : ndarray of int, shape (E,)
    inputs : ndarray, shape (E, steps, m)
        Nominal inputs ``v_0, ..., v_{n_s-1}``.
    states : ndarray, shape (E, steps + 1, n)
        Nominal states ``z_0 = x_w, ..., z_{n_s}`` (``z_{n_s}`` within the roadmap's
        ``endpoint_slack``, in the Dw-norm, of the target waypoint).
    letters : ndarray of int64, shape (E, steps)
        Letters of the tubes ``E(z_1), ..., E(z_{n_s})``, read by the DFA in this order.
    """

    source: np.ndarray
    target: np.ndarray
    inputs: np.ndarray
    states: np.ndarray
    letters: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "source", _readonly(self.source, np.int64))
        object.__setattr__(self, "target", _readonly(self.target, np.int64))
        object.__setattr__(self, "inputs", _readonly(self.inputs))
        object.__setattr__(self, "states", _readonly(self.states))
        object.__setattr__(self, "letters", _readonly(self.letters, np.int64))

    def __len__(self) -> int:
        return int(self.source.shape[0])


@dataclass(frozen=True)
class RoadmapStats:
    """How a roadmap was built and what it covers.

    Attributes
    ----------
    sampler : str
        ``"uniform"`` (Alg. 1) or ``"goal"``.
    stop_reason : str
        ``"strongly_connected"``, ``"covered"``, ``"max_rounds"``, ``"max_waypoints"``,
        ``"stalled"`` (``patience`` rounds without new coverage), ``"no_seeds"`` (no goal
        waypoint is well-posed), ``"no_inputs"`` (the shrunk input box is empty: no edge) or
        ``"one_round"``.
    rounds : int
    n_candidates : int
        Candidate points drawn (before the well-posedness filter).
    n_seeds : int
        Goal waypoints placed first (entry or region waypoints; 0 for ``"uniform"``).
    n_waypoints, n_edges : int
    n_goal, n_goal_connected : int
        Waypoints whose ellipsoid lies in the goal set (``entry_box``, or a region the DFA
        needs), and waypoints with a directed path to one of them.
    pairs_tested : int
        Ordered pairs given to the edge search.
    least_norm_paths : int
        Pairs that passed the reachability tests (closed-form path computed).
    lp_solves, qp_solves : int
        Block-diagonal LPs and single QPs solved.
    coverage : float
        Share of the coverage lattice of ``X`` inside a goal-connected ellipsoid (NaN when no
        goal set is defined).
    coverage_outside_entry_box : float
        The same share among the lattice points outside ``entry_box`` (NaN without one).
    lattice_points : int
    start_states_covered : tuple of bool or None
        Per given start state: inside a goal-connected ellipsoid.
    build_seconds : float
    """

    sampler: Sampler
    stop_reason: str
    rounds: int
    n_candidates: int
    n_seeds: int
    n_waypoints: int
    n_edges: int
    n_goal: int
    n_goal_connected: int
    pairs_tested: int
    least_norm_paths: int
    lp_solves: int
    qp_solves: int
    coverage: float
    coverage_outside_entry_box: float
    lattice_points: int
    start_states_covered: tuple[bool, ...] | None
    build_seconds: float


@dataclass(frozen=True, eq=False)
class WaypointRoadmap:
    """The waypoint model eq:MPRM built by :func:`stochsynth.roadmap.build_roadmap`.

    Attributes
    ----------
    points : ndarray, shape (W, n)
        Waypoints (extra waypoints first, then seeds / accepted samples in order).
    eps_w : float
        Radius of the waypoint ellipsoids ``E(x_w)``.
    Dw : ndarray, shape (n, n)
    K : ndarray, shape (m, n)
        Tracking gain of ``u = v + K (x - z)``.
    steps : int
        ``n_s``, steps per edge.
    delta_w : float
        Per-step exit budget: the tubes ``1..k`` of an edge hold with probability at least
        ``(1 - delta_w)**k`` from every start in ``E(x_w)``.
    letters : ndarray of int64, shape (W,)
        Letter mask of each waypoint's ellipsoid (bits over ``atoms``).
    atoms : tuple of str
        Atom order of the letter masks (``RegionSet.atoms``).
    edges : WaypointEdges
    graph : networkx.DiGraph
        Nodes ``0..W-1`` (attribute ``point``, ``letter``), edges with attribute ``edge`` (index
        into ``edges``).  Treat as read-only.
    rounds : int
        Sampling rounds done.
    strongly_connected : bool
    n_components : int
        Number of strongly connected components.
    n_candidates : int
        Candidate points drawn in all rounds (before the well-posedness filter).
    tube : str
        ``"appendix_b"`` or ``"covariance"`` (``stochsynth.similarity.waypoint_bound``).
    tube_radii : ndarray, shape (steps + 1,)
        Radius of the tube ``E(z_k)`` at step ``k`` of every edge; ``tube_radii[0] =
        tube_radii[-1] = eps_w``.  A run tracking an edge is "in its tube" at step ``k`` when
        ``||x_k - z_k||_Dw <= tube_radii[k]``.
    endpoint_slack : float
        Largest Dw-norm distance between an edge's last nominal state and its target waypoint
        that keeps the end of the tube inside the target's ellipsoid.
    goal : ndarray of bool, shape (W,)
        Waypoints whose ellipsoid lies in the goal set (``entry_box`` or a needed region).
    goal_connected : ndarray of bool, shape (W,)
        Waypoints with a directed path to a goal waypoint.
    stats : RoadmapStats
    system : LinearStochasticSystem or None
        The system the edges were computed for (checked by ``SynthesisProblem``).
    regions : RegionSet or None
        The regions the letters were computed from (checked by ``SynthesisProblem``).
    """

    points: np.ndarray
    eps_w: float
    Dw: np.ndarray
    K: np.ndarray
    steps: int
    delta_w: float
    letters: np.ndarray
    atoms: tuple[str, ...]
    edges: WaypointEdges
    graph: nx.DiGraph = field(repr=False)
    strongly_connected: bool
    n_components: int
    tube: Tube
    tube_radii: np.ndarray
    endpoint_slack: float
    goal: np.ndarray
    goal_connected: np.ndarray
    stats: RoadmapStats
    system: LinearStochasticSystem | None = field(default=None, repr=False)
    regions: RegionSet | None = field(default=None, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "tube_radii", _readonly(self.tube_radii))
        for name in ("goal", "goal_connected"):
            object.__setattr__(self, name, _readonly(getattr(self, name), bool))

    @property
    def rounds(self) -> int:
        """Sampling rounds done (``stats.rounds``)."""
        return self.stats.rounds

    @property
    def n_candidates(self) -> int:
        """Candidate points drawn in all rounds (``stats.n_candidates``)."""
        return self.stats.n_candidates

    @property
    def n_waypoints(self) -> int:
        """Number of waypoints W."""
        return int(self.points.shape[0])

    @property
    def edge_probability(self) -> float:
        """``(1 - delta_w)**steps``: lower bound on following one edge inside its tubes."""
        return float((1.0 - self.delta_w) ** self.steps)

    @property
    def coverage(self) -> float:
        """Share of ``X`` (a lattice) inside a goal-connected ellipsoid (``stats.coverage``)."""
        return self.stats.coverage

    def contains(self, x) -> np.ndarray:
        """Bool array ``(..., W)``: whether ``x`` (last axis = coordinates) lies in ``E(x_w)``.

        Parameters
        ----------
        x : array_like, shape (..., n)
        """
        x = np.asarray(x, dtype=float)
        n = self.points.shape[1]
        if x.ndim == 0 or x.shape[-1] != n:
            raise ShapeError(f"points for the roadmap must have last dimension {n}, got shape {x.shape}")
        return Ellipsoid(self.points, self.Dw, self.eps_w).contains(x)

    def __repr__(self):
        return (
            f"WaypointRoadmap(W={self.n_waypoints}, edges={len(self.edges)}, steps={self.steps}, "
            f"eps_w={self.eps_w:.6g}, tube={self.tube!r}, rounds={self.rounds}, "
            f"strongly_connected={self.strongly_connected}, n_components={self.n_components}, "
            f"coverage={self.coverage:.3g})"
        )

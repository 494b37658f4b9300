"""How a roadmap grows: Alg. 1's uniform rounds or the goal-directed tree, as option objects.

Each sampler owns its options, checked at construction, and grows a :class:`RoadmapBuilder`
(``build_roadmap`` makes the builder and reads the result).  Theory: ``docs/theory/waypoints.md``.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .._options import DEFAULT_MAX_ROUNDS, Sampler
from .._validation import as_int, require_finite
from ..errors import InvalidValueError, ShapeError
from ..model import Box
from ._roadmap_sampling import RoadmapBuilder, grow_goal, grow_uniform

__all__ = ["COVERAGE_POINTS", "GoalSampler", "RoadmapSampler", "UniformSampler"]

#: Points (about) of the lattice of X that a roadmap's coverage statistics count.
COVERAGE_POINTS = 2500


def positive_int(name: str, value, minimum: int = 1) -> int:
    """``value`` as an int ``>= minimum``, else InvalidValueError naming ``name``."""
    return as_int(name, value, minimum=minimum, expected=f"an integer >= {minimum}")


def points_option(name: str, value, n: int) -> np.ndarray | None:
    """``value`` as finite points ``(k, n)`` (one point may be given flat), or ``None``."""
    if value is None:
        return None
    pts = np.array(value, dtype=float)
    if pts.ndim == 1 and pts.shape[0] == n:
        pts = pts[None]
    if pts.ndim != 2 or pts.shape[1] != n:
        raise ShapeError(f"{name} must have shape (k, {n}), got shape {pts.shape}")
    require_finite(name, pts)
    return pts


class RoadmapSampler(abc.ABC):
    """How :func:`~stochsynth.roadmap.build_roadmap` grows a roadmap (an extension point).

    Every sampler has ``samples`` (candidates per round), ``max_rounds``, ``coverage_points``
    (points of the lattice of X that the coverage statistics count), ``extra_waypoints``
    (placed by hand, added first; each must be well-posed) and ``qp_fallback`` (try the bounded
    minimum-energy QP when the LP path is not one-letter).
    """

    name: ClassVar[Sampler]
    samples: int
    max_rounds: int
    coverage_points: int
    extra_waypoints: Any
    qp_fallback: bool

    def _check_common(self) -> None:
        object.__setattr__(self, "samples", positive_int("samples", self.samples, 0))
        object.__setattr__(self, "max_rounds", positive_int("max_rounds", self.max_rounds))
        object.__setattr__(self, "coverage_points", positive_int("coverage_points", self.coverage_points))
        object.__setattr__(self, "qp_fallback", bool(self.qp_fallback))

    def gridded_box(self, n: int) -> Box | None:
        """The box the goal waypoints must lie in (``None``: none), checked for dimension ``n``.

        Parameters
        ----------
        n : int
            State dimension.
        """
        return None

    def start_points(self, n: int) -> np.ndarray | None:
        """The states to cover, ``(k, n)`` (``None``: the coverage lattice).

        Parameters
        ----------
        n : int
            State dimension.
        """
        return None

    @abc.abstractmethod
    def grow(self, builder: RoadmapBuilder, rng: np.random.Generator, *, lattice: np.ndarray,
             outside: np.ndarray, n: int) -> tuple[int, int, str]:
        """Add waypoints and edges to ``builder``: ``(rounds, goal seeds, stop reason)``.

        Parameters
        ----------
        builder : RoadmapBuilder
        rng : numpy.random.Generator
        lattice : ndarray, shape (L, n)
            The coverage lattice of X.
        outside : ndarray of bool, shape (L,)
            Its points outside the entry box (all without one).
        n : int
            State dimension.
        """


@dataclass(frozen=True, eq=False)
class UniformSampler(RoadmapSampler):
    """Alg. 1: rounds of ``samples`` candidates uniform in X.

    Parameters
    ----------
    samples : int
        Candidates per round (``>= 0``).
    max_rounds : int
        Bound on the rounds.
    require_strongly_connected : bool
        Resample until the roadmap is strongly connected (``False``: one round).
    coverage_points : int
        Points of the coverage lattice of X (about; a per-axis lattice).
    extra_waypoints : array_like, shape (k, n), optional
        Waypoints placed by hand, connected by the first round.
    qp_fallback : bool
        Try the bounded minimum-energy QP when the LP path is not one-letter.
    """

    name: ClassVar[Sampler] = "uniform"
    samples: int
    max_rounds: int = DEFAULT_MAX_ROUNDS
    require_strongly_connected: bool = True
    coverage_points: int = COVERAGE_POINTS
    extra_waypoints: Any = None
    qp_fallback: bool = True

    def __post_init__(self):
        self._check_common()

    def grow(self, builder, rng, *, lattice, outside, n) -> tuple[int, int, str]:
        """Alg. 1's rounds; see :meth:`RoadmapSampler.grow`.

        Parameters
        ----------
        builder, rng, lattice, outside, n
            As in :meth:`RoadmapSampler.grow`.
        """
        rounds, reason = grow_uniform(builder, rng, samples=self.samples, max_rounds=self.max_rounds,
                                      require_strongly_connected=bool(self.require_strongly_connected))
        return rounds, 0, reason


@dataclass(frozen=True, eq=False)
class GoalSampler(RoadmapSampler):
    """The goal-directed roadmap: goal waypoints first, then a backward tree towards what is uncovered.

    Parameters
    ----------
    samples : int
        Candidates per round (steered towards uncovered space).
    max_rounds : int
        Bound on the rounds.
    entry_box : Box or (lower, upper), optional
        The gridded box: goal waypoints are those whose ellipsoid lies inside it (the waypoint ->
        grid switch of Def. 6.1 needs that).  Without it the goals are ellipsoids inside a region
        the DFA needs.  Also defines the coverage statistics.
    start_states : array_like, shape (k, n), optional
        Grow until these (instead of the coverage lattice outside ``entry_box``) are covered.
    include_start_states : bool
        Offer the uncovered start states themselves as waypoints.
    n_entry : int
        Goal waypoints placed first, spread over their feasible set.
    seed_pool : int
        Points drawn in the feasible centre box to choose the goal waypoints from.
    coverage_points : int
        Points of the coverage lattice of X (about; a per-axis lattice).
    max_waypoints : int
        Stop growing at this many waypoints.
    goal_bias : float in [0, 1]
        Share of candidates steered towards uncovered targets (the rest uniform).
    patience : int
        Stop after this many rounds without an accepted waypoint.
    extra_waypoints : array_like, shape (k, n), optional
        Waypoints placed by hand, added first.
    qp_fallback : bool
        Try the bounded minimum-energy QP when the LP path is not one-letter.
    """

    name: ClassVar[Sampler] = "goal"
    samples: int
    max_rounds: int = DEFAULT_MAX_ROUNDS
    entry_box: Any = None
    start_states: Any = None
    include_start_states: bool = True
    n_entry: int = 12
    seed_pool: int = 4000
    coverage_points: int = COVERAGE_POINTS
    max_waypoints: int = 400
    goal_bias: float = 0.8
    patience: int = 3
    extra_waypoints: Any = None
    qp_fallback: bool = True

    def __post_init__(self):
        self._check_common()
        if not (0.0 <= float(self.goal_bias) <= 1.0):
            raise InvalidValueError(f"goal_bias must lie in [0, 1], got {self.goal_bias!r}")
        for name in ("n_entry", "seed_pool", "max_waypoints", "patience"):
            object.__setattr__(self, name, positive_int(name, getattr(self, name)))


    def gridded_box(self, n: int) -> Box | None:
        """``entry_box`` as a Box of dimension ``n``.

        Parameters
        ----------
        n : int
            State dimension.
        """
        return None if self.entry_box is None else Box.coerce(self.entry_box, name="entry_box", dim=n)

    def start_points(self, n: int) -> np.ndarray | None:
        """``start_states`` as points ``(k, n)``.

        Parameters
        ----------
        n : int
            State dimension.
        """
        return points_option("start_states", self.start_states, n)

    def grow(self, builder, rng, *, lattice, outside, n) -> tuple[int, int, str]:
        """Goal seeds, then the backward tree; see :meth:`RoadmapSampler.grow`.

        Parameters
        ----------
        builder, rng, lattice, outside, n
            As in :meth:`RoadmapSampler.grow`.
        """
        starts = self.start_points(n)
        targets = starts if starts is not None else lattice[outside]
        return grow_goal(builder, rng, self, targets=targets, start_states=starts if self.include_start_states else None)

"""The frozen configuration of a case: its grid, waypoints, synthesis and simulation sections."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._options import (
    DEFAULT_EVALUATION,
    DEFAULT_INPUT_RESERVE,
    DEFAULT_MAX_ITERATIONS,
    DEFAULT_TOLERANCE,
    Evaluation,
    Kernel,
    Relation,
    Sampler,
    StartMode,
    Switching,
    Tube,
    WaypointOperator,
)
from ..abstraction import Grid, TensorSettings
from ..abstraction.kernels import kernel_deviation
from ..model import Box, LinearStochasticSystem, NonlinearStochasticSystem, RegionSet
from ..roadmap import GoalSampler, RoadmapSampler, UniformSampler, WaypointTube
from ..synthesis import Tolerance

__all__ = ["Case", "GridConfig", "ShippedCase", "SimulateConfig", "SynthesisConfig", "WaypointConfig"]

# --------------------------------------------------------------------------------------------
# Configuration objects
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GridConfig:
    """Discretization-based layers (``[grid]``).

    Attributes
    ----------
    cells : tuple of int
        Grid cells per state axis.
    inputs : tuple of int
        Input grid points per input axis.
    region : Box
        The gridded box (the whole state space unless ``[grid] region`` is given).
    kernel : {"tensor", "exact"}
    relation : {"auto", "lmi", "reach"}
        ``"lmi"``: (eps, delta) relations of Lemma A.1 (the paper; the default when ``eps`` is
        named); ``"reach"``: delta = 0 with per-step error bounds, or an invariant error set for
        unbounded specifications (:func:`stochsynth.reach_relation`); ``"auto"`` (the default):
        the tightest the tool can prove: the reach relation with a chosen gain, and the paper's
        relation with precisions chosen by the tool instead where the reach relation is refused, or
        beside it where its label margins outgrow the narrowest region (the larger bound at x0 kept).
    eps : ndarray, shape (NR,)
        One output precision per homogeneous layer (``[0.0]``, unused, with ``"reach"``).
    delta : ndarray, shape (NR, NR) or None
        Override of the computed probability deviations; ``None``: compute them.
    deviation : ndarray, shape (n,) or None
        Override of the kernel's per-axis deviation bound; ``None``: the kernel's own.  Certified
        only when at least the kernel's own.
    K : ndarray, shape (m, n), "auto" or None
        Interface gain of ``u = uhat + K (x - xhat)``; ``"auto"`` computes one (the default of
        the delta = 0 relations); ``None``: ``u = uhat``.
    optimize_D : bool
        Optimise the weighting matrix D of the relations (default: ``D = C^T C`` or the identity).
    switching : {"optimal", "surrogate"}
    surrogate_cells : tuple of int or None
        Cells of the surrogate grid (required for ``switching = "surrogate"``).
    sublattice : int
        Sub-lattice refinement of the tensor kernel (1 = the paper's kernel).
    start : {"cell", "point"}
        The bound at x0: its grid cell's, or an exact first step from x0 and a grid sub-problem
        from x1 on (delta = 0 relations only; the grid need not contain x0).
    step_loss : float or None
        A nonlinear system's robust abstraction: the interpolation loss per step
        (:func:`stochsynth.build_robust_abstraction`); ``None`` for a linear system.
    """

    cells: tuple[int, ...]
    inputs: tuple[int, ...]
    region: Box
    kernel: Kernel
    relation: Relation
    eps: np.ndarray
    delta: np.ndarray | None
    deviation: np.ndarray | None
    K: np.ndarray | str | None
    optimize_D: bool
    switching: Switching
    surrogate_cells: tuple[int, ...] | None
    sublattice: int
    start: StartMode = "cell"
    step_loss: float | None = None

    @property
    def n_layers(self) -> int:
        """Number of homogeneous grid layers ``NR``."""
        return int(self.eps.shape[0])

    @property
    def n_cells(self) -> int:
        """Total number of grid cells."""
        return int(np.prod(self.cells))

    def tensor_settings(self) -> TensorSettings:
        """The tensor kernel's settings of the case: its ``sublattice`` (a case file does not choose
        the convolution: the default)."""
        return TensorSettings(sublattice=self.sublattice)

    def kernel_deviation(self) -> np.ndarray:
        """The deviation of the kernel this grid names, on its cells (what every relation is computed for)."""
        return kernel_deviation(Grid(self.region, self.cells), self.kernel, self.sublattice)

    def given_gain(self):
        """``K`` as the relations take it: ``"auto"``, a matrix with a nonzero entry, or ``None`` (none
        given, or all zeros: no feedback)."""
        if isinstance(self.K, str):
            return self.K
        return None if self.K is None or not np.any(np.asarray(self.K)) else self.K


@dataclass(frozen=True, eq=False)
class WaypointConfig:
    """The discretization-free waypoint layer (``[waypoints]``).

    Attributes
    ----------
    samples : int
        Candidate waypoints drawn per round.
    steps : int
        Steps ``n_s`` of a nominal path between waypoints.
    delta : float
        ``Delta_w``: per-step probability that a tube is left.
    K : ndarray, shape (m, n), or "auto"
        Tracking gain of ``u = v + K (x - z)``; ``"auto"``: ``waypoint_gain``.
    Dw : ndarray, shape (n, n), "stationary" or None
        Ellipsoid shape (identity by default).
    seed : int
        Seed of the sampler.
    operator : {"multiplicative", "subtractive"}
        Bellman operator of the waypoint layer: ``p V`` or the paper's ``L(V - (1 - p))``.
    eps_w : float or None
        Override of the computed waypoint radius (certified only when at least the tube's own).
    tube : {"appendix_b", "covariance"}
        Tube construction (App. B's triangle bound, or the exact covariance with a worst-case start).
    sampler : {"uniform", "goal"}
        Alg. 1's uniform sampling, or the goal-directed roadmap (default with a ``[grid]``).
    max_rounds : int
        Bound on the sampling rounds.
    start_states : {"x0", "lattice"}
        ``"goal"``: grow until ``x0`` (the case's) or a lattice of X is covered.
    options : tuple of (str, int or float)
        Options of the goal-directed sampler given in the case file (``n_entry``, ``seed_pool``,
        ``coverage_points``, ``max_waypoints``, ``patience``: int; ``goal_bias``,
        ``input_reserve``: float): the sampler's (:meth:`roadmap_sampler`) and :attr:`input_reserve`
        (the tube's, :meth:`roadmap_tube`).
    """

    samples: int
    steps: int
    delta: float
    K: np.ndarray | str
    seed: int
    operator: WaypointOperator
    eps_w: float | None
    max_rounds: int
    Dw: np.ndarray | str | None
    tube: Tube
    sampler: Sampler
    start_states: str
    options: tuple[tuple[str, int | float], ...]

    @property
    def input_reserve(self) -> float:
        """With ``K = "auto"``: the share of each input's half range kept for the nominal inputs."""
        return float(dict(self.options).get("input_reserve", DEFAULT_INPUT_RESERVE))

    def roadmap_tube(self) -> WaypointTube:
        """The tube of the case's roadmap: its gain, steps, ``Delta_w``, radius, shape, construction
        and input reserve."""
        return WaypointTube(K=self.K, steps=self.steps, delta_w=self.delta, eps_w=self.eps_w, Dw=self.Dw,
                            tube=self.tube, input_reserve=self.input_reserve)

    def roadmap_sampler(self, *, entry_box=None, start_states=None) -> RoadmapSampler:
        """The sampler of the case's roadmap, with the options the case file gives.

        Parameters
        ----------
        entry_box : Box, optional
            With ``sampler = "goal"``: the gridded box the goal waypoints must lie in.
        start_states : array_like, shape (k, n), optional
            With ``sampler = "goal"``: the states to cover (default: a lattice of X).
        """
        options: dict[str, Any] = {k: v for k, v in self.options if k != "input_reserve"}
        if self.sampler == "goal":
            return GoalSampler(samples=self.samples, max_rounds=self.max_rounds, entry_box=entry_box,
                               start_states=start_states, **options)
        # the goal sampler's own options do not apply to Alg. 1
        kept = {k: v for k, v in options.items() if k == "coverage_points"}
        return UniformSampler(samples=self.samples, max_rounds=self.max_rounds,
                              require_strongly_connected=self.max_rounds > 1, **kept)


@dataclass(frozen=True)
class SynthesisConfig:
    """Value-iteration options (``[synthesis]``).

    Attributes
    ----------
    tolerance : float
    max_iterations : int
    progress : bool or None
        Progress bars; ``None``: when stderr is a terminal.
    threads : int or None
        BLAS threads of the hot loops; ``None``: the library's choice.
    discount : float or None
        Discount of the sweeps that choose an unbounded problem's policy; ``None``: the
        library's choice (:func:`stochsynth.synthesis.default_discount`).
    evaluation : {"accelerated", "sweeps"}
        How an unbounded problem's stored policy is evaluated (:func:`stochsynth.synthesize`).
    optimum_bound : bool
        Also bound the abstraction's optimum (:func:`stochsynth.synthesis.optimum_bounds`): how
        far the certified bound is from the best this abstraction could certify.
    """

    tolerance: float = DEFAULT_TOLERANCE
    max_iterations: int = DEFAULT_MAX_ITERATIONS
    progress: bool | None = None
    threads: int | None = None
    discount: float | None = None
    evaluation: Evaluation = DEFAULT_EVALUATION
    optimum_bound: bool = False

    @property
    def termination(self) -> Tolerance:
        """``Tolerance(tolerance, max_iterations)``: the stopping rule given to :func:`stochsynth.synthesize`."""
        return Tolerance(float(self.tolerance), int(self.max_iterations))


@dataclass(frozen=True)
class SimulateConfig:
    """Closed-loop Monte-Carlo from ``x0`` (``[simulate]``).

    Attributes
    ----------
    runs : int
        Number of runs.
    horizon : int
        Steps per run (the case's ``[spec] horizon`` takes precedence when given).
    seed : int
        Seed of the simulation's random generator.
    """

    runs: int = 1000
    horizon: int = 200
    seed: int = 0


@dataclass(frozen=True, eq=False)
class Case:
    """A validated case file.

    Attributes
    ----------
    name : str
    path : pathlib.Path or None
        The file read, ``None`` for :func:`parse_case` on an in-memory dict.
    x0 : ndarray, shape (n,) or None
        Initial state for the probability at ``x0`` and the simulation.
    system : LinearStochasticSystem or NonlinearStochasticSystem
    regions : RegionSet
        In the order of the ``[regions]`` table (this order defines the letter bits).
    formula : str
        scLTL specification over the region names.
    horizon : int or None
        Bounded horizon of the probability; ``None``: unbounded (value iteration to convergence).
    grid : GridConfig or None
    waypoints : WaypointConfig or None
    synthesis : SynthesisConfig
    simulate : SimulateConfig or None
    description : str
    """

    name: str
    path: Path | None
    x0: np.ndarray | None
    system: LinearStochasticSystem | NonlinearStochasticSystem
    regions: RegionSet
    formula: str
    horizon: int | None
    grid: GridConfig | None
    waypoints: WaypointConfig | None
    synthesis: SynthesisConfig
    simulate: SimulateConfig | None
    description: str = ""

    def __repr__(self):
        layers = []
        if self.grid is not None:
            layers.append(f"grid {list(self.grid.cells)} eps={self.grid.eps.tolist()}")
        if self.waypoints is not None:
            layers.append(f"waypoints {self.waypoints.samples}")
        return f"Case({self.name!r}, formula={self.formula!r}, layers={layers})"


@dataclass(frozen=True)
class ShippedCase:
    """A case file shipped with stochsynth (see :func:`shipped_cases`).

    Attributes
    ----------
    name : str
        File stem, usable with :func:`load_case`.
    description : str
        The case's ``description``.
    path : pathlib.Path
    """

    name: str
    description: str
    path: Path

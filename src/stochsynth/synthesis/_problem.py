"""The synthesis problem, validated once: system, specification, layers and horizon.

A :class:`SynthesisProblem` says *what* is computed (eq:Tmu-epsdel, eq:Bel_PRM,
eq:overallBell); :func:`stochsynth.synthesis.synthesize` says *how*.  Everything that enters
the bound is checked at construction (the grid layers' relation by :class:`GridLayers`
itself, the roadmap's tubes here), and what could not be verified is recorded in a
:class:`Certification` instead of being silently trusted.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .._options import DEFAULT_WAYPOINT_OPERATOR, WAYPOINT_OPERATORS, WaypointOperator
from .._validation import as_int, readonly_array
from ..errors import InvalidValueError, ShapeError
from ..model import LinearStochasticSystem, NonlinearStochasticSystem
from ..similarity import appendix_b_slack, waypoint_bound
from ..spec import check_same_atoms
from ._certification import Certification
from ._layers import GridLayers

if TYPE_CHECKING:
    from ..model import NonlinearStochasticSystem, RegionSet
    from ..roadmap import WaypointRoadmap
    from ..spec import DFA

__all__ = ["SynthesisProblem"]


def _check_horizon(horizon) -> int | None:
    if horizon is None:
        return None
    return as_int("horizon", horizon, minimum=0, expected="a number of steps (an integer >= 0)")


def _check_reach_problem(reach, horizon: int | None) -> None:
    """A reach relation bounds the error for its steps only (every step when unbounded)."""
    if not reach.covers(horizon):
        if horizon is None:
            raise InvalidValueError(
                f"the reach relation covers {reach.steps} steps, but the problem is unbounded: compute it "
                "with steps=None (an invariant error set), or give a horizon"
            )
        raise InvalidValueError(
            f"the reach relation covers {reach.steps} steps, fewer than the horizon {horizon}; "
            f"compute it with steps={horizon} (or steps=None)"
        )


def _roadmap_certification(system, roadmap) -> tuple[str, ...]:
    """The roadmap's tube radii against those the tool computes for its K, Delta_w, Dw and tube.

    Certified when ``eps_w`` is at least the smallest radius of its tube construction, every
    intermediate tube radius at least the one computed for that ``eps_w`` (covariance tube),
    and the edges' endpoint slack at most what that tube leaves.
    """

    if roadmap.system is None or roadmap.regions is None:
        return ("the roadmap does not record the system and regions it was built for: its edges "
                "(nominal paths, letters) cannot be verified",)
    tube = roadmap.tube
    try:
        ref = waypoint_bound(system, roadmap.K, roadmap.delta_w, Dw=roadmap.Dw, tube=tube, steps=roadmap.steps)
    except InvalidValueError as exc:
        return (f"the waypoint tube could not be verified: {exc}",)
    label = "App. B's" if tube == "appendix_b" else "the covariance tube's"
    if roadmap.eps_w < ref.eps_w:
        return (f"eps_w = {roadmap.eps_w:.6g} is below {label} radius {ref.eps_w:.6g} for Delta_w = {roadmap.delta_w:g}",)
    radii = np.asarray(roadmap.tube_radii, dtype=float)
    slack = float(roadmap.endpoint_slack)
    if tube == "covariance":
        try:
            own = waypoint_bound(system, roadmap.K, roadmap.delta_w, Dw=roadmap.Dw, tube=tube, steps=roadmap.steps,
                                 eps_w=roadmap.eps_w)
        except InvalidValueError as exc:
            return (f"the roadmap's covariance tube could not be verified: {exc}",)
        if np.any(radii < own.radii(roadmap.steps)):
            return ("the roadmap's intermediate tube radii are below those of its covariance tube",)
        allowed = own.endpoint_slack
    else:
        if np.any(radii < roadmap.eps_w):
            return ("the roadmap's tube radii are below its eps_w (App. B uses eps_w for every tube)",)
        # ref's computation succeeded, so the certified bounds exist
        allowed = appendix_b_slack(system, roadmap.K, roadmap.Dw, roadmap.delta_w, roadmap.eps_w)
    if slack > allowed:
        return (f"the edges may miss their targets by {slack:.3g}, more than the tube's margin {allowed:.3g}",)
    return ()


def _check_system_kind(system, grid, roadmap) -> None:
    """A linear system, or a nonlinear one on the grid layer of its robust abstraction alone."""

    if isinstance(system, NonlinearStochasticSystem):
        if grid is None or not getattr(grid, "robust", False) or roadmap is not None:
            raise InvalidValueError("a nonlinear system is solved on the grid layer of its robust abstraction "
                                    "only (GridLayers(build_robust_abstraction(system, grid, inputs))); "
                                    "waypoints need a linear system")
    elif not isinstance(system, LinearStochasticSystem):
        raise InvalidValueError(f"system must be a LinearStochasticSystem or a NonlinearStochasticSystem, "
                                f"got {type(system).__name__}")


def _check_layer_kinds(grid, roadmap) -> None:
    """Grid layers (a :class:`GridLayers`), a roadmap, or both."""
    if grid is None and roadmap is None:
        raise InvalidValueError("a synthesis problem needs grid layers (grid=...), a roadmap (roadmap=...) or both")
    if grid is not None and not isinstance(grid, GridLayers):
        raise InvalidValueError(
            f"grid must be a GridLayers (GridLayers(abstraction, similarity)), got {type(grid).__name__}"
        )


def _grid_reasons(system, grid: GridLayers | None, horizon) -> tuple[str, ...]:
    """Why the grid layers' bound is not certified, once they are checked against the system and horizon."""
    if grid is None:
        return ()
    if not system.same_model(grid.abstraction.system):
        raise InvalidValueError("the grid abstraction was built for a different system")
    if grid.reach is not None:
        _check_reach_problem(grid.reach, _check_horizon(horizon))
    return grid.certification.reasons


def _roadmap_reasons(system, regions, roadmap) -> tuple[str, ...]:
    """Why the roadmap's bound is not certified, once it is checked against the system and regions."""
    if roadmap is None:
        return ()
    built_for = getattr(roadmap, "system", None)
    if built_for is not None and not system.same_model(built_for):
        raise InvalidValueError("the roadmap was built for a different system than the problem's")
    built_on = getattr(roadmap, "regions", None)
    if built_on is not None and not regions.same_regions(built_on):
        raise InvalidValueError("the roadmap was built for other regions than the problem's "
                                "(its edges' letters would not be the problem's)")
    if roadmap.points.shape[1] != system.n:
        raise ShapeError(f"the roadmap's waypoints have dimension {roadmap.points.shape[1]}, the system {system.n}")
    return _roadmap_certification(system, roadmap)


@dataclass(frozen=True, eq=False, init=False)
class SynthesisProblem:
    """A synthesis problem: system, specification, layers and horizon, checked at construction.

    Parameters
    ----------
    system : LinearStochasticSystem
    dfa : DFA
        Built over the regions' atoms (``scltl_to_dfa(formula, atoms=regions.atoms)``).
    regions : RegionSet
    grid : GridLayers, optional
        Grid layers (on the whole state space or a sub-box of it).
    roadmap : WaypointRoadmap, optional
        The waypoint layer.  At least one of ``grid`` and ``roadmap``.
    horizon : int, optional
        Bound the probability to this many *steps* (grid steps and the ``n_s`` steps of a
        waypoint edge share one clock); ``None``: unbounded.
    waypoint_operator : {"multiplicative", "subtractive"}
        Waypoint Bellman operator: ``p_e V`` (tighter, sound) or eq:Bel_PRM's ``L(V - (1 - p_e))``.

    Attributes
    ----------
    certification : Certification
        The reasons, if any, why a bound of this problem is not certified.
    """

    system: LinearStochasticSystem | NonlinearStochasticSystem
    dfa: DFA
    regions: RegionSet
    grid: GridLayers | None
    roadmap: WaypointRoadmap | None
    horizon: int | None
    waypoint_operator: WaypointOperator
    certification: Certification

    def __init__(self, system: LinearStochasticSystem | NonlinearStochasticSystem, dfa: DFA, regions: RegionSet, *,
                 grid: GridLayers | None = None,
                 roadmap: WaypointRoadmap | None = None,
                 horizon: int | None = None, waypoint_operator: WaypointOperator = DEFAULT_WAYPOINT_OPERATOR):
        _check_system_kind(system, grid, roadmap)
        _check_layer_kinds(grid, roadmap)
        check_same_atoms(dfa, regions, what="regions")
        if roadmap is not None:
            check_same_atoms(dfa, roadmap, what="roadmap")
        if waypoint_operator not in WAYPOINT_OPERATORS:
            raise InvalidValueError(
                f"waypoint_operator must be one of {WAYPOINT_OPERATORS}, got {waypoint_operator!r}"
            )
        if regions.n_letters and any(r.dim != system.p for r in regions):
            raise ShapeError(f"the regions must live in the output space of dimension {system.p}")
        reasons = [*_grid_reasons(system, grid, horizon), *_roadmap_reasons(system, regions, roadmap)]
        object.__setattr__(self, "system", system)
        object.__setattr__(self, "dfa", dfa)
        object.__setattr__(self, "regions", regions)
        object.__setattr__(self, "grid", grid)
        object.__setattr__(self, "roadmap", roadmap)
        object.__setattr__(self, "horizon", _check_horizon(horizon))
        object.__setattr__(self, "waypoint_operator", waypoint_operator)
        object.__setattr__(self, "certification", Certification(tuple(reasons)))

    @functools.cached_property
    def states_by_step(self) -> np.ndarray | None:
        """The DFA states whose grid values are computed at each step, or ``None`` for all of them.

        With a horizon and grid layers only, the dynamic programme computes the values at step
        ``t < horizon`` only for the states the DFA can be in at that step
        (:meth:`DFA.states_at_steps`); those equal the whole product's (up to rounding).  The others hold 0, a valid lower bound
        but not their value.  Bounded operators make the DFA count time, so at each step most
        of its states cannot occur (``G<=6 band``: one of 7 live states).

        The last row also holds the states that can occur after the horizon: the decisions
        applied after it (no guarantee) are those of the last step.

        Returns
        -------
        ndarray of bool, shape (horizon, n_states), or None
            ``None`` without a horizon, or with waypoints (an edge of ``n_s`` steps reads one
            letter, so the DFA does not count steps there).
        """
        if self.horizon is None or self.roadmap is not None or self.grid is None:
            return None
        rows = self.dfa.states_at_steps(self.horizon)
        if rows.shape[0]:
            rows[-1] |= self.dfa.states_after(rows[-1])
        return readonly_array(rows, dtype=bool)

    @property
    def states_per_sweep(self) -> int:
        """The most live DFA states one sweep computes (all live ones without :attr:`states_by_step`)."""
        live = self.dfa.live_indices
        by_step = self.states_by_step
        if by_step is None:
            return int(live.size)
        return int(by_step[:, live].sum(axis=1).max(initial=0))

    @property
    def start_states(self) -> np.ndarray:
        """Bool ``(n_states,)``: the DFA states a start may be in (those with computed values).

        Every state, unless :attr:`states_by_step` restricts step 0 to the states the first
        label can produce.
        """
        by_step = self.states_by_step
        if by_step is None or not by_step.shape[0]:
            return np.ones(self.dfa.n_states, dtype=bool)
        return by_step[0] | self.dfa.accepting_mask | self.dfa.trap_mask

    def check_start_state(self, q: int) -> int:
        """``q`` if a start may be in DFA state ``q`` (:attr:`start_states`), else a clear error.

        Parameters
        ----------
        q : int
            A DFA state index.

        Raises
        ------
        InvalidValueError
            ``q`` cannot be the state after the first label, so its values were not computed.
        """
        if not self.start_states[q]:
            names = [self.dfa.states[i] for i in np.flatnonzero(self.start_states)]
            raise InvalidValueError(
                f"DFA state {self.dfa.states[q]!r} cannot be the state after the first label of this "
                f"{self.horizon}-step problem, so its values were not computed (SynthesisProblem."
                f"states_by_step); a start may be in {names}"
            )
        return q

    @property
    def kind(self) -> str:
        """``"grid"``, ``"waypoints"`` or ``"heterogeneous"``."""
        if self.grid is not None and self.roadmap is not None:
            return "heterogeneous"
        return "grid" if self.grid is not None else "waypoints"

    def __repr__(self) -> str:
        parts = [self.kind]
        if self.grid is not None:
            parts.append(f"grid {self.grid.grid.cells} eps={self.grid.eps.tolist()}")
        if self.roadmap is not None:
            parts.append(f"{self.roadmap.n_waypoints} waypoints")
        parts.append("unbounded" if self.horizon is None else f"horizon {self.horizon} steps")
        return f"SynthesisProblem({', '.join(parts)})"

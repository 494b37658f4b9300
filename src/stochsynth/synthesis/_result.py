"""Results of the robust dynamic programme: problem, policy, certified values and statistics."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InvalidValueError, ShapeError
from ..model.geometry import RADIUS_SLACK, Ellipsoid, axis_reach, weighted_norm_sq
from ._certification import Certification
from ._operator import Values
from ._policy import StationaryPolicy, TimeVaryingPolicy
from ._problem import SynthesisProblem
from ._termination import FixedHorizon, Tolerance

if TYPE_CHECKING:
    from ..abstraction import Grid
    from ..controller import RefinedController
    from ..spec import DFA
    from ._switch_sets import SwitchSets

__all__ = ["SolverStats", "Start", "SynthesisResult", "ValueStats"]


@dataclass(frozen=True)
class ValueStats:
    """A bound summarised over grid cells: ``max``, ``mean`` and ``min_nonzero``.

    Attributes
    ----------
    max, mean : float
    min_nonzero : float or None
        ``None`` when the bound is 0 everywhere.
    """

    max: float
    mean: float
    min_nonzero: float | None

    @classmethod
    def of(cls, v: np.ndarray) -> ValueStats:
        """Statistics of an array of bounds (flattened).

        Parameters
        ----------
        v : array_like
        """
        v = np.asarray(v, dtype=float).ravel()
        nz = v[v > 0]
        return cls(float(v.max(initial=0.0)), float(v.mean()) if v.size else 0.0,
                   float(nz.min()) if nz.size else None)

    def as_dict(self) -> dict:
        """``{"max", "mean", "min_nonzero"}``."""
        return {"max": self.max, "mean": self.mean, "min_nonzero": self.min_nonzero}


@dataclass(frozen=True)
class SolverStats:
    """How the values were computed.

    Attributes
    ----------
    termination : FixedHorizon or Tolerance
    sweeps : int
        Sweeps of the optimal operator.
    converged : bool
        The termination criterion was met (tolerance reached / every step of the horizon done).
    final_change : float
        Sup-norm change of the last sweep over live states.
    evaluation_sweeps : int
        Applications of the stored stationary policy's operator in its evaluation, the
        accelerated warm start included (0 when not evaluated).
    evaluation_converged : bool or None
    policy_gap : float or None
        Largest ``fixed point - certified value`` over live states (``None`` if not evaluated,
        or when the fixed point is discounted).
    timings : mapping of str to float
        Seconds per phase.
    discount : float
        The discount of the sweeps that chose the stationary policy (1: none); with a discount
        below 1 :attr:`SynthesisResult.fixed_point_values` are discounted values, no bound.
    evaluation_method : {"accelerated", "sweeps"} or None
        How the stored stationary policy was evaluated: sweeps from a certified warm start, or
        from 0 (``None``: not evaluated).
    evaluation_seeded : bool
        The accelerated evaluation was given the solve's last iterate (:attr:`SynthesisResult.fixed_point_values`):
        its sweeps began there where it passed its check, or it seeded the accelerated iteration
        (docs/theory/synthesis.md section 7).  Re-evaluations give it again, to agree bit for bit.
    unique_fixed_point_start : bool
        An undiscounted solve's last iterate could begin the sweeps where every step of the policy
        loses mass (:func:`~stochsynth.synthesis._warm_start.unique_fixed_point_start`); ``False``
        for controller files written before, whose re-evaluation repeats their synthesis.
    """

    termination: FixedHorizon | Tolerance
    sweeps: int
    converged: bool
    final_change: float
    evaluation_sweeps: int = 0
    evaluation_converged: bool | None = None
    policy_gap: float | None = None
    timings: Mapping[str, float] = field(default_factory=dict)
    discount: float = 1.0
    evaluation_method: str | None = None
    evaluation_seeded: bool = False
    unique_fixed_point_start: bool = False


@dataclass(frozen=True)
class Start:
    """Where the controller starts from ``x0`` (eq:R, eq:R_hetero).

    Attributes
    ----------
    bound : float
        Certified lower bound on the satisfaction probability.
    q : int
        DFA state after reading the first label (``qbar0``) or the given start state.
    mode : {"grid", "waypoint", "none"}
        ``"none"``: decided at time 0 (accepting or trap) or covered by no layer.
    layer : int
        Grid layer (``mode == "grid"``), else -1.
    cell : int
        Grid cell (``mode == "grid"``), else -1.
    waypoint : int
        Waypoint (``mode == "waypoint"``), else -1.
    """

    bound: float
    q: int
    mode: str
    layer: int = -1
    cell: int = -1
    waypoint: int = -1


@dataclass(frozen=True, eq=False)
class SynthesisResult:
    """Policy and certified values of a :class:`SynthesisProblem`.

    Attributes
    ----------
    problem : SynthesisProblem
    policy : StationaryPolicy or TimeVaryingPolicy
    values : Values
        The certified bound of the stored policy: its own evaluation (stationary), or the exact
        ``horizon``-step values (time-varying, ``horizon`` steps to go; 0 at the DFA states
        outside ``problem.start_states``, whose values are not computed).
    fixed_point_values : Values
        The last iterate of the optimal operator (eq:Tmu-epsdel, eq:overallBell); discounted
        when ``stats.discount < 1`` (then no bound).
    stats : SolverStats
    certification : Certification
        Why the values are not a certified bound, if they are not.
    switching : str
        ``"single"``, ``"optimal"``, ``"surrogate"`` (grid layers) or ``"none"``.
    switch_sets : SwitchSets or None
        The switching sets of Def. 6.1 (heterogeneous problems).
    """

    problem: SynthesisProblem
    policy: StationaryPolicy | TimeVaryingPolicy
    values: Values
    fixed_point_values: Values
    stats: SolverStats
    certification: Certification
    switching: str
    switch_sets: SwitchSets | None = None

    # -- shortcuts ---------------------------------------------------------------------------

    @property
    def certified(self) -> bool:
        """Whether :attr:`values` are a certified lower bound."""
        return self.certification.certified

    @property
    def dfa(self) -> DFA:
        """The problem's DFA."""
        return self.problem.dfa

    @property
    def grid(self) -> Grid | None:
        """The grid of the grid layers (``None`` without them)."""
        return None if self.problem.grid is None else self.problem.grid.grid

    @property
    def horizon(self) -> int | None:
        """The problem's horizon in steps (``None``: unbounded)."""
        return self.problem.horizon

    # -- start (eq:R) --------------------------------------------------------------------------

    def _point(self, x0) -> np.ndarray:
        x0 = np.asarray(x0, dtype=float)
        n = self.problem.system.n
        if x0.shape != (n,):
            raise ShapeError(f"x0 must have shape ({n},), got shape {x0.shape}")
        return x0

    def initial_dfa_state(self, x0) -> int:
        """Index of ``qbar0 = tau(q0, L(C x0))`` (docs/notes/method.md section 1): the DFA state after the first label.

        Parameters
        ----------
        x0 : array_like, shape (n,)
        """
        x0 = self._point(x0)
        y0 = x0 @ np.asarray(self.problem.system.C).T
        letter = int(self.problem.regions.label(y0[None, :])[0])
        return int(self.dfa.table[self.dfa.initial_index, letter])

    def related_cells(self, x0, layer: int) -> np.ndarray:
        """Flat indices of the cells ``xhat`` with ``||x0 - xhat||_D <= eps_layer`` (sound: strict side).

        With a reach relation: the cell that contains ``x0`` (its error box starts at the half cell).

        Parameters
        ----------
        x0 : array_like, shape (n,)
        layer : int
            Grid layer.

        Raises
        ------
        InvalidValueError
            When the problem has no grid layers.
        """
        x0 = self._point(x0)
        layers = self.problem.grid
        if layers is None:
            raise InvalidValueError("related_cells needs grid layers; this problem has none")
        grid = layers.grid
        if layers.reach is not None or layers.robust:  # x0's own cell (a reach relation's first error box holds it)
            cell = np.asarray(grid.project(x0[None, :]), dtype=np.int64)
            return cell[cell < grid.n_cells]
        eps = float(layers.eps[layer])
        reach = axis_reach(eps, layers.D)
        lo = np.maximum(np.floor((x0 - reach - grid.lower) / grid.h - 0.5).astype(int), 0)
        hi = np.minimum(np.ceil((x0 + reach - grid.lower) / grid.h - 0.5).astype(int), np.asarray(grid.cells) - 1)
        if np.any(hi < lo):
            return np.zeros(0, dtype=np.int64)
        multi = np.stack(np.meshgrid(*[np.arange(a, b + 1) for a, b in zip(lo, hi)], indexing="ij"),
                         axis=-1).reshape(-1, grid.dim)
        centres = grid.lower + (multi + 0.5) * grid.h
        inside = weighted_norm_sq(centres - x0, layers.D) <= eps**2 * (1.0 - RADIUS_SLACK)
        return grid.to_flat(multi[inside])

    def start(self, x0, *, dfa_state: int | str | None = None) -> Start:
        """The best start from ``x0``: a related cell of some layer, or a containing waypoint.

        Parameters
        ----------
        x0 : array_like, shape (n,)
        dfa_state : int or str, optional
            Start the DFA in this state (after the first label) instead of ``qbar0``; one of
            ``problem.start_states`` (with a horizon and grid layers only, the states that the
            first label can produce).

        Raises
        ------
        InvalidValueError
            ``dfa_state`` is not one of ``problem.start_states``.
        """
        x0 = self._point(x0)
        dfa = self.dfa
        q = self.initial_dfa_state(x0) if dfa_state is None else self.problem.check_start_state(dfa.state_index(dfa_state))
        if dfa.accepting_mask[q]:
            return Start(1.0, q, "none")
        best = Start(0.0, q, "none")
        if dfa.trap_mask[q]:
            return best
        layers = self.problem.grid
        if self.values.grid is not None and layers is not None:
            for i in range(layers.n_layers):
                cells = self.related_cells(x0, i)
                if cells.size:
                    vals = self.values.grid[i, q, cells]
                    k = int(np.argmax(vals))
                    if best.mode == "none" or vals[k] > best.bound:
                        best = Start(float(vals[k]), q, "grid", layer=i, cell=int(cells[k]))
        roadmap = self.problem.roadmap
        if self.values.waypoint is not None and roadmap is not None and roadmap.n_waypoints:
            inside = Ellipsoid(roadmap.points, roadmap.Dw, roadmap.eps_w).contains(x0, slack=-RADIUS_SLACK)
            if inside.any():
                table = np.asarray(dfa.table)
                qw = table[dfa.initial_index, np.asarray(roadmap.letters)] if dfa_state is None else np.full(inside.shape, q)
                accepting = np.asarray(dfa.accepting_mask, float)
                at_w = np.maximum(accepting[qw], self.values.waypoint[qw, np.arange(qw.size)])
                # an ellipsoid carries one letter, so x0's own DFA state is the waypoint's; a
                # waypoint where they disagree is not used (its letter test would be wrong)
                score = np.where(inside & (qw == q), at_w, -1.0)
                w = int(np.argmax(score))
                if best.mode == "none" or score[w] > best.bound:
                    best = Start(float(score[w]), int(qw[w]), "waypoint", waypoint=w)
        return best

    def probability(self, x0, *, dfa_state: int | str | None = None) -> float:
        """Lower bound on the satisfaction probability from ``x0`` (eq:R, eq:R_hetero).

        It is certified when :attr:`certified` is True; otherwise see :attr:`certification`.

        Parameters
        ----------
        x0 : array_like, shape (n,)
        dfa_state : int or str, optional
            As in :meth:`start`.
        """
        return self.start(x0, dfa_state=dfa_state).bound

    # -- summaries ----------------------------------------------------------------------------

    def value_stats(self, q: int | None = None, layer: int | None = None) -> ValueStats:
        """The certified bound over cells (or waypoints) for DFA state ``q``.

        By default each cell is taken from its own ``qbar0 = tau(q0, L(y))`` (the DFA read the
        label of the cell's centre first, as from a start there), counting 1 where that state
        accepts.

        Parameters
        ----------
        q : int, optional
            A fixed DFA state instead of each cell's ``qbar0`` (one of ``problem.start_states``).
        layer : int, optional
            One layer; default the best layer per cell.
        """
        dfa = self.dfa
        table = np.asarray(dfa.table)
        accepting = np.asarray(dfa.accepting_mask, float)
        if self.values.grid is None:
            assert self.values.waypoint is not None  # a problem has grid layers, a roadmap or both
            roadmap = self.problem.roadmap
            assert roadmap is not None
            if q is not None:
                return ValueStats.of(self.values.waypoint[q])
            qw = table[dfa.initial_index, np.asarray(roadmap.letters)]
            return ValueStats.of(np.maximum(accepting[qw], self.values.waypoint[qw, np.arange(qw.size)]))
        V = self.values.grid
        best = V.max(axis=0) if layer is None else V[layer]
        if q is not None:
            return ValueStats.of(best[self.problem.check_start_state(self.dfa.state_index(q))])
        assert self.grid is not None
        y = self.grid.centers() @ np.asarray(self.problem.system.C, dtype=float).T
        qbar = table[dfa.initial_index, self.problem.regions.label(y)]
        cells = np.arange(best.shape[1])
        return ValueStats.of(np.maximum(accepting[qbar], best[qbar, cells]))

    def controller(self, **options) -> RefinedController:
        """The refined controller of this result (:class:`stochsynth.RefinedController`).

        Parameters
        ----------
        **options
            Keyword options of :class:`~stochsynth.controller.RefinedController`.
        """
        from ..controller import RefinedController

        return RefinedController(self, **options)

    def save(self, path):
        """Write this result and its controller to one file (:func:`stochsynth.controller.save_controller`).

        Parameters
        ----------
        path : path-like
        """
        from ..controller import save_controller

        return save_controller(self, path)

    def summary(self) -> str:
        """A few lines: problem, termination, certification, bound over cells and timings."""
        p, s = self.problem, self.stats
        horizon = "unbounded" if p.horizon is None else f"{p.horizon} steps"
        lines = [f"robust value iteration ({p.kind}, {self.switching} switching, horizon {horizon})"]
        if p.grid is not None:
            lines.append(f"  eps   = {np.array2string(p.grid.eps, precision=4)}")
            lines.append(f"  delta = {np.array2string(p.grid.delta, precision=4)}")
        if p.roadmap is not None:
            lines.append(f"  waypoints {p.roadmap.n_waypoints}, edges {len(p.roadmap.edges)}, eps_w = {p.roadmap.eps_w:.4f}")
        lines.append(f"  sweeps = {s.sweeps}, converged = {s.converged} ({_criterion(s.termination)}, "
                     f"last change {s.final_change:.2e})")
        if s.discount != 1.0:
            lines.append(f"  the stationary policy was chosen with discount {s.discount:g} (it prefers early success)"
                         + ("; the bound is its undiscounted evaluation" if s.evaluation_sweeps else ""))
        if s.evaluation_sweeps:
            gap = "" if s.policy_gap is None else f"; largest gap to the fixed point {s.policy_gap:.2e}"
            accelerated = s.evaluation_method == "accelerated"
            within = "" if accelerated else ": a bound within that many steps"
            stop = "" if s.evaluation_converged else f" (stopped at max_sweeps {s.termination.max_sweeps}{within})"
            how = " from a certified accelerated warm start" if accelerated else ""
            lines.append(f"  stored policy evaluated in {s.evaluation_sweeps} sweeps{how}{stop}{gap}")
        st = self.value_stats()
        mn = "none" if st.min_nonzero is None else f"{st.min_nonzero:.6g}"
        lines.append(f"  bound from each {'cell' if self.values.grid is not None else 'waypoint'} (its own first label): "
                     f"max {st.max:.4f}, mean {st.mean:.4f}, min nonzero {mn}")
        lines.append(f"  {self.certification}")
        lines.append("  timings: " + ", ".join(f"{k} {v:.3f} s" for k, v in s.timings.items()))
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


def _criterion(termination: FixedHorizon | Tolerance) -> str:
    """The stopping rule in the words of its object: ``horizon 5`` or ``tolerance 1.0e-06, max_sweeps 1000``."""
    if isinstance(termination, FixedHorizon):
        return f"horizon {termination.steps}"
    return f"tolerance {termination.tolerance:.1e}, max_sweeps {termination.max_sweeps}"


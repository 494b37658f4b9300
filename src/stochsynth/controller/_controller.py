"""The refined controller ``C`` on the real model (section 5.4, Theorem 5.6), vectorised over runs."""

from __future__ import annotations

from dataclasses import asdict
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InvalidValueError, ShapeError
from ..synthesis import PointStart, SynthesisResult
from ._grid_mode import RELATION_TOLERANCE, GridMode
from ._grid_run import GridRun
from ._online import OnlineStepping
from ._state import GRID_MODE, WAYPOINT_MODE, LoopState
from ._switching import HeterogeneousSwitching
from ._waypoint_mode import WaypointMode

if TYPE_CHECKING:
    from ..synthesis import Certification

__all__ = ["RefinedController"]


class RefinedController(OnlineStepping):
    """Refined controller of a :class:`~stochsynth.synthesis.SynthesisResult`.

    Grid layers are refined by maximal coupling of the noises (:class:`GridMode`), waypoints by
    tracking their nominal paths (:class:`WaypointMode`), and a heterogeneous result switches
    between the two as its policy says.  Runs start per eq:R / eq:R_hetero
    (:meth:`SynthesisResult.start`).

    Parameters
    ----------
    result : SynthesisResult
    dfa_state : int or str, optional
        Start the DFA in this state instead of ``qbar0 = tau(q0, L(C x0))``.
    relation_tolerance : float
        Relative slack of the relation and tube tests when counting losses (reporting only).

    Notes
    -----
    Use it with :func:`stochsynth.simulate`, or on the real system one measured state at a
    time: ``c.reset(x0)``, then ``u = c.step(x)`` per step (:class:`OnlineStepping`), or step
    many runs by hand: ``state = c.start(x0)``; per step ``u = c.control(state, idx, t, x)``,
    apply ``u``, then ``c.observe(state, idx, t, x, u, x_next, rng=rng)``.
    """

    def __init__(self, result: SynthesisResult, *, dfa_state: int | str | None = None,
                 relation_tolerance: float = RELATION_TOLERANCE):
        if isinstance(result, PointStart):
            raise InvalidValueError("RefinedController(result) got a point start, whose controller applies an exact "
                                    "first input before the sub-problem's: use result.controller()")
        if not isinstance(result, SynthesisResult):
            raise InvalidValueError(f"RefinedController needs a SynthesisResult, got {type(result).__name__}")
        problem = result.problem
        self.result = result
        self.system = problem.system
        self.dfa = problem.dfa
        self.regions = problem.regions
        self.dfa_state = None if dfa_state is None else self.dfa.state_index(dfa_state)
        self.grid_mode = None if problem.grid is None else GridMode(result, relation_tolerance=relation_tolerance)
        self.waypoint_mode = (None if problem.roadmap is None
                              else WaypointMode(result, relation_tolerance=relation_tolerance))
        self.switching = (HeterogeneousSwitching(result.policy, self.grid_mode, self.waypoint_mode)
                          if self.grid_mode is not None and self.waypoint_mode is not None else None)
        self._modes = {GRID_MODE: self.grid_mode, WAYPOINT_MODE: self.waypoint_mode}
        self._C = np.asarray(self.system.C, dtype=float)

    @property
    def certification(self) -> Certification:
        """The result's :class:`~stochsynth.synthesis.Certification`: whether the bounds of
        :meth:`start` are certified (reported by :func:`stochsynth.simulate`)."""
        return self.result.certification

    def _bound(self, x: np.ndarray) -> float:
        return self.result.probability(x, dfa_state=self.dfa_state)

    def _single_run(self, x0: np.ndarray, rng: np.random.Generator):
        if self.grid_mode is not None and self.waypoint_mode is None and not self.grid_mode.robust:
            return GridRun(self, x0, rng)
        return super()._single_run(x0, rng)

    @property
    def modes(self) -> tuple:
        """The modes present (grid first)."""
        return tuple(m for m in (self.grid_mode, self.waypoint_mode) if m is not None)

    def start(self, x0, *, rng: np.random.Generator | None = None) -> LoopState:
        """Controller memory for runs starting at ``x0`` (shape ``(runs, n)`` or ``(n,)``).

        Parameters
        ----------
        x0 : array_like
        rng : numpy.random.Generator, optional
            Unused (the start is deterministic); accepted for the simulation protocol.
        """
        x0 = np.atleast_2d(np.asarray(x0, dtype=float))
        n = self.system.n
        if x0.ndim != 2 or x0.shape[1] != n:
            raise ShapeError(f"x0 must have shape (runs, {n}) or ({n},), got shape {x0.shape}")
        state = LoopState.empty(x0.shape[0])
        for part in self.modes + ((self.switching,) if self.switching is not None else ()):
            part.allocate(state)
        default = GRID_MODE if self.grid_mode is not None else WAYPOINT_MODE
        unique, inverse, counts = np.unique(x0, axis=0, return_inverse=True, return_counts=True)
        # the runs of each distinct start, in increasing order (a stable sort groups them)
        groups = np.split(np.argsort(np.asarray(inverse).reshape(-1), kind="stable"), np.cumsum(counts)[:-1])
        accepting = np.asarray(self.dfa.accepting_mask, bool)
        for point, runs in zip(unique, groups, strict=True):
            s = self.result.start(point, dfa_state=self.dfa_state)
            state.q[runs] = s.q
            state.bound[runs] = s.bound
            mode = {"grid": GRID_MODE, "waypoint": WAYPOINT_MODE}.get(s.mode, default)
            state.mode[runs] = mode
            self._modes[mode].begin(state, runs, x0[runs], 0, start=s)
            if s.mode == "none":
                # Decided at time 0, or covered by no layer: nothing beyond the bound (1 or 0).
                state.guaranteed[runs] = bool(accepting[s.q])
        return state

    def _by_mode(self, state: LoopState, idx: np.ndarray):
        if self.switching is None:  # one mode: every run is in it
            mode = self.modes[0]
            yield mode, np.arange(idx.size)
            return
        modes = state.mode[idx]
        for key, mode in self._modes.items():
            if mode is None:
                continue
            sel = np.flatnonzero(modes == key)
            if sel.size:
                yield mode, sel

    def control(self, state: LoopState, idx, t: int, x) -> np.ndarray:
        """Inputs ``(len(idx), m)`` for the runs ``idx`` at time ``t`` in states ``x``.

        Parameters
        ----------
        state : LoopState
        idx : array_like of int
        t : int
        x : ndarray, shape (len(idx), n)
        """
        idx = np.asarray(idx, dtype=np.int64)
        x = np.asarray(x, dtype=float)
        if self.switching is not None:
            self.switching.before_control(state, idx, t, x)
        u = np.empty((idx.size, self.system.m))
        for mode, sel in self._by_mode(state, idx):
            u[sel] = mode.control(state, idx[sel], t, x[sel])
        return u

    def observe(self, state: LoopState, idx, t: int, x, u, x_next, *, rng: np.random.Generator) -> None:
        """Advance the memory after the step ``x -> x_next`` under input ``u``.

        Parameters
        ----------
        state : LoopState
        idx : array_like of int
        t : int
        x, u, x_next : ndarray
        rng : numpy.random.Generator
            Draws of the coupling kernel.
        """
        if not isinstance(rng, np.random.Generator):
            raise InvalidValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        idx = np.asarray(idx, dtype=np.int64)
        letters = self.regions.label(np.asarray(x_next) @ self._C.T)
        q_next = np.asarray(self.dfa.table)[state.q[idx], letters]
        state.q[idx] = q_next
        for mode, sel in self._by_mode(state, idx):
            mode.advance(state, idx[sel], t, x[sel], u[sel], x_next[sel], q_next[sel], rng=rng)
        if self.switching is not None:
            self.switching.after_step(state, idx)

    def diagnostics(self, state: LoopState) -> dict:
        """Counters over all runs and steps.

        Per switch ``(i, j)`` of the grid layers, over steps that start from a related pair:
        ``transitions``, ``coupled``, ``relation_losses`` (frequency ``loss_frequency`` to compare
        with ``delta_ij``), ``sink_exits``; ``losses_while_coupled`` (0 when the LMIs hold),
        ``max_shift_ratio`` (``max ||g|| / r_ij``), ``inputs_outside_U``.  Waypoints:
        ``tube_steps``, ``tube_exits``, ``tube_exit_frequency`` (to compare with ``delta_w``).
        Switching: ``switches_to_waypoint``, ``switches_to_grid``, ``switch_relation_failures``.
        Always ``guaranteed_runs``.

        Parameters
        ----------
        state : LoopState
        """
        out: dict = {}
        for stats in (state.grid_stats, state.waypoint_stats, state.switch_stats):
            if stats is not None:
                out.update({k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in asdict(stats).items()})
        with np.errstate(invalid="ignore", divide="ignore"):
            if "transitions" in out:
                out["loss_frequency"] = out["relation_losses"] / out["transitions"]
                out["coupling_frequency"] = out["coupled"] / out["transitions"]
            if "tube_steps" in out:
                out["tube_exit_frequency"] = out["tube_exits"] / max(out["tube_steps"], 1)
        out["guaranteed_runs"] = int(np.count_nonzero(state.guaranteed))
        return out

"""Heterogeneous layers: grid layers and a waypoint roadmap in one robust programme (section 6).

Switching conditions (Def. 6.1), for grid layer ``i`` with relation
``R_i = {(xhat, x) : ||x - xhat||_D <= eps_i}`` and waypoint ellipsoids
``E(x_w) = {x : ||x - x_w||_Dw <= eps_w}``:

1. grid -> waypoint at ``xhat`` to ``x_w`` when ``R_i(xhat)`` lies inside ``E(x_w)``.  Checked
   by the sufficient condition ``||xhat - x_w||_Dw + eps_i kappa <= eps_w`` with
   ``kappa = ||Dw^{1/2} D^{-1/2}||_2`` (triangle inequality);
2. waypoint -> grid at ``x_w`` onto ``A_i(x_w)``, the cells that may relate to some
   ``x in E(x_w)``.  ``A_i`` is over-approximated by ``||xhat - x_w||_Dw <= eps_w + eps_i kappa``
   (a superset, so the minimum over it is conservative).  The switch is allowed only when
   every ``x in E(x_w)`` has its own cell ``Pi(x)`` in the grid and related to it: ``E(x_w)``
   lies in the gridded box and the half cell diagonal in the D-norm is at most ``eps_i``.

Switches take no time and do not move the DFA.  After one sweep of each layer
(eq:V_switch1, eq:V_switch2)::

    V_w(x_w, q)      = max( V_w_next(x_w, q), max_i min_{xhat in A_i(x_w)} V_i_next(xhat, q) )
    V_i(xhat, q)     = max( V_i_next(xhat, q), max_{w : R_i(xhat) in E(x_w)} V_w_next(x_w, q) )

Each switch is followed by a real step of the target layer (the ``next`` values are those of a
step in the target layer), so the controller never chains switches.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InvalidValueError, ShapeError
from .result import SynthesisResult
from .value_iteration import (
    GridLayerProgram,
    SuccessorTables,
    _as_eps_delta,
    _initial_values,
    _input_dtype,
    _live_states,
    _progress_bar,
    worst_case_successor_values,
)
from .waypoint_vi import (
    WaypointValues,
    _best_edges,
    _check_dfa,
    _edge_values,
    _max_over_sources,
    edge_outcomes,
    fixed_edge_sweep,
    roadmap_probability,
)

__all__ = ["HeterogeneousResult", "SwitchSets", "evaluate_heterogeneous_policy", "synthesize_heterogeneous"]


def _sqrtm_psd(M: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(M)
    return (V * np.sqrt(np.maximum(w, 0.0))) @ V.T


def norm_ratio(D: np.ndarray, Dw: np.ndarray) -> float:
    """``kappa = max_{e != 0} ||e||_Dw / ||e||_D = ||Dw^{1/2} D^{-1/2}||_2``."""
    D_inv_half = np.linalg.inv(_sqrtm_psd(D))
    return float(np.linalg.norm(_sqrtm_psd(Dw) @ D_inv_half, 2))


def _dw_distances(points: np.ndarray, centres: np.ndarray, Dw: np.ndarray) -> np.ndarray:
    """``||centres_c - points_w||_Dw`` as an array ``(N, W)``."""
    L = np.linalg.cholesky(Dw)  # ||v||_Dw = ||L^T v||_2
    a = centres @ L
    b = points @ L
    diff = a[:, None, :] - b[None, :, :]
    return np.sqrt(np.einsum("cwi,cwi->cw", diff, diff))


def _ellipsoid_in_box(points, eps_w, Dw, lower, upper) -> np.ndarray:
    """Whether each ellipsoid ``||x - p||_Dw <= eps_w`` lies in the box (support function)."""
    reach = eps_w * np.sqrt(np.diag(np.linalg.inv(Dw)))
    return np.all((points - reach >= lower) & (points + reach <= upper), axis=1)


@dataclass(frozen=True, eq=False)
class SwitchSets:
    """The switching sets of Def. 6.1 for every grid layer.

    Attributes
    ----------
    to_waypoint : tuple of (cells, waypoint) sparse pairs per layer
        ``cells[k]`` may switch to waypoint ``waypoint[k]`` (condition 1).
    to_grid : ndarray of bool, shape (NR, W)
        Waypoint ``w`` may switch into grid layer ``i`` (condition 2).
    related : tuple of (waypoint, cells) pairs per layer
        ``A_i(x_w)`` over-approximated, as flat arrays sorted by waypoint, for the waypoints
        that may switch into layer i (the others never read it).

    The pairs of ``to_waypoint`` are sorted by cell.
    """

    to_waypoint: tuple
    to_grid: np.ndarray
    related: tuple

    @classmethod
    def build(cls, grid, roadmap, eps, D, *, chunk_elements: int = 4_000_000) -> "SwitchSets":
        eps = np.asarray(eps, dtype=float)
        kappa = norm_ratio(D, roadmap.Dw)
        inside_grid = _ellipsoid_in_box(roadmap.points, roadmap.eps_w, roadmap.Dw, grid.box.lower, grid.box.upper)
        # ||x - Pi(x)||_D is at most the largest D-norm of a cell corner offset.
        corners = (((np.arange(2**grid.dim)[:, None] >> np.arange(grid.dim)) & 1) - 0.5) * grid.h
        half_diag = float(np.sqrt(np.max(np.einsum("ki,ij,kj->k", corners, D, corners))))
        to_wp = [([], []) for _ in eps]
        related = [([], []) for _ in eps]
        n_w = max(1, roadmap.n_waypoints)
        step = max(1, chunk_elements // n_w)
        to_grid = np.array([inside_grid & (half_diag <= e) for e in eps], dtype=bool)
        for start in range(0, grid.n_cells, step):
            cells = np.arange(start, min(grid.n_cells, start + step))
            dist = _dw_distances(roadmap.points, grid.lower + (grid.to_multi(cells) + 0.5) * grid.h, roadmap.Dw)  # (chunk, W)
            for k, e in enumerate(eps):
                c, w = np.nonzero(dist + e * kappa <= roadmap.eps_w)  # row-major: sorted by cell
                to_wp[k][0].append(cells[c])
                to_wp[k][1].append(w)
                c, w = np.nonzero((dist <= roadmap.eps_w + e * kappa) & to_grid[k][None, :])
                related[k][0].append(w)
                related[k][1].append(cells[c])

        def _cat(parts):
            return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)

        to_wp = tuple((_cat(c), _cat(w)) for c, w in to_wp)
        rel = []
        for w, c in related:
            w, c = _cat(w), _cat(c)
            order = np.argsort(w, kind="stable")
            rel.append((w[order], c[order]))
        return cls(to_wp, to_grid, tuple(rel))


def _max_waypoint_value(Vw_live, pairs, n_cells):
    """``max_{w in S(c)} Vw[q, w]`` per live q and cell (-1 where no waypoint), with argmax.

    ``pairs = (cells, waypoints)`` sorted by cell (``SwitchSets.to_waypoint``).
    """
    cells, wps = pairs
    n_live = Vw_live.shape[0]
    best = np.full((n_live, n_cells), -1.0)
    arg = np.full((n_live, n_cells), -1, dtype=np.int64)
    if cells.size == 0:
        return best, arg
    starts = np.flatnonzero(np.r_[True, cells[1:] != cells[:-1]])
    counts = np.diff(np.r_[starts, cells.size])
    vals = Vw_live[:, wps]  # (n_live, K)
    group_max = np.maximum.reduceat(vals, starts, axis=1)
    # First position of the maximum inside each group.
    k = np.arange(cells.size)
    hit = vals == np.repeat(group_max, counts, axis=1)
    first = np.minimum.reduceat(np.where(hit, k, cells.size), starts, axis=1)
    best[:, cells[starts]] = group_max
    arg[:, cells[starts]] = wps[first]
    return best, arg


def _min_grid_value(Vg_live_i, related, n_waypoints):
    """``min_{xhat in A_i(x_w)} V_i[q, xhat]`` per live q and waypoint (inf where A is empty)."""
    wps, cells = related
    out = np.full((Vg_live_i.shape[0], n_waypoints), np.inf)
    if wps.size == 0:
        return out
    starts = np.flatnonzero(np.r_[True, wps[1:] != wps[:-1]])
    out[:, wps[starts]] = np.minimum.reduceat(Vg_live_i[:, cells], starts, axis=1)
    return out


@dataclass(frozen=True, eq=False)
class HeterogeneousResult:
    """Grid layers and a waypoint layer synthesised together.

    Attributes
    ----------
    grid : SynthesisResult
        Values and policy of the grid layers (values include the switches to waypoints).  Its
        ``policy_values`` (hence ``certified_values``, ``probability``) are those of the stored
        *combined* policy evaluated by its own operator (see ``synthesize_heterogeneous``).
    roadmap : WaypointRoadmap
    waypoint : WaypointValues
        Values of the waypoint layer (the fixed point, including the switches into the grid) and
        best edges.
    switches : SwitchSets
    grid_to_waypoint : ndarray of int, shape (NR, n_states, N)
        Waypoint to switch to before acting (-1: stay in the grid).
    waypoint_to_grid : ndarray of int, shape (n_states, W)
        Grid layer to switch to at the waypoint (-1: follow ``waypoint.best_edge``).
    iterations, converged, timings
    waypoint_policy_values : ndarray or None, shape (n_states, W)
        The stored combined policy's waypoint values (policy evaluation); ``None`` when not
        evaluated.
    policy_iterations : int
        Sweeps of the policy evaluation.
    """

    grid: SynthesisResult
    roadmap: object
    waypoint: WaypointValues
    switches: SwitchSets
    grid_to_waypoint: np.ndarray
    waypoint_to_grid: np.ndarray
    iterations: int
    converged: bool
    timings: dict = field(default_factory=dict)
    waypoint_policy_values: np.ndarray | None = None
    policy_iterations: int = 0

    @property
    def dfa(self):
        return self.grid.dfa

    @property
    def certified_waypoint(self) -> WaypointValues:
        """Waypoint values certified for the stored controller (same ``best_edge``).

        The policy evaluation when it was done, the fixed point otherwise.
        """
        if self.waypoint_policy_values is None:
            return self.waypoint
        return WaypointValues(
            values=self.waypoint_policy_values, best_edge=self.waypoint.best_edge,
            iterations=self.policy_iterations, converged=self.waypoint.converged,
            operator=self.waypoint.operator,
        )

    def policy_gap(self) -> float:
        """Largest ``fixed point - policy value`` over grid and waypoint live states (0 if not evaluated)."""
        if self.waypoint_policy_values is None or self.grid.policy_values is None:
            return 0.0
        live = _live_states(self.dfa)
        g = self.grid.values[:, live] - self.grid.policy_values[:, live]
        w = self.waypoint.values[live] - self.waypoint_policy_values[live]
        return float(max(np.max(g, initial=0.0), np.max(w, initial=0.0)))

    def waypoint_start(self, x0) -> tuple[float, int]:
        """``(bound, waypoint)`` of the best waypoint whose ellipsoid contains ``x0`` (-1: none)."""
        p, w = roadmap_probability(self.roadmap, self.certified_waypoint, self.dfa, np.asarray(x0, float),
                                   return_waypoint=True)
        return float(p), int(w)

    def probability(self, x0) -> float:
        """Best layer containing ``x0`` (eq:R_hetero): grid layers or waypoints (certified values)."""
        return max(self.grid.probability(x0), self.waypoint_start(x0)[0])

    def summary(self) -> str:
        lines = [
            self.grid.summary(),
            f"  waypoints: {self.roadmap.n_waypoints}, edges: {len(self.roadmap.edges)}, "
            f"eps_w = {self.roadmap.eps_w:.4f}; waypoint bound max "
            f"{float(self.certified_waypoint.values.max(initial=0.0)):.4f}",
        ]
        if self.waypoint_policy_values is not None:
            lines.append(f"  combined policy evaluated in {self.policy_iterations} sweeps; "
                         f"largest gap to the fixed point {self.policy_gap():.2e}")
        return "\n".join(lines)

    def __str__(self):
        return self.summary()


@dataclass(frozen=True, eq=False)
class _CoupledProgram:
    """What one sweep of eq:overallBell needs and does not change between sweeps."""

    grid: GridLayerProgram
    switches: SwitchSets
    outcome: tuple
    source: np.ndarray
    target: np.ndarray
    p_edge: float
    operator: str
    n_waypoints: int

    @property
    def live(self) -> np.ndarray:
        return self.grid.live

    def waypoint_to_grid_values(self, g_step):
        """``max_i min_{A_i(x_w)} g_step[i]`` per live q and waypoint (-1: no switch), and the i."""
        n_live, n_w = self.live.size, self.n_waypoints
        best = np.full((n_live, n_w), -1.0)
        layer = np.full((n_live, n_w), -1, dtype=np.int64)
        for i in range(g_step.shape[0]):
            via = _min_grid_value(g_step[i], self.switches.related[i], n_w)
            via = np.where(self.switches.to_grid[i][None, :] & np.isfinite(via), via, -1.0)
            better = via > best
            best = np.where(better, via, best)
            layer = np.where(better, i, layer)
        return best, layer

    def sweep(self, Vg, Vw, *, return_policy: bool):
        """New grid values of the live states ``(NR, n_live, N)``, new waypoint values ``(n_states, W)``
        and, with ``return_policy``, ``(inputs, layers, grid_to_waypoint, waypoint_to_grid)`` on the
        live states (-1 where no switch)."""
        g_next, chosen_u, choice = self.grid.sweep(Vg, return_policy=return_policy)
        edge_vals = _edge_values(Vw, self.outcome, self.target, self.p_edge, self.operator)
        w_next = _max_over_sources(edge_vals, self.source, self.n_waypoints)
        live = self.live
        # eq:V_switch1: waypoint -> grid layer i (minimum over A_i(x_w)), then a grid step.
        w_from_grid, w_layer = self.waypoint_to_grid_values(g_next)
        w_new = w_next.copy()
        w_new[live] = np.maximum(w_next[live], w_from_grid)
        w_to_g = np.where(w_from_grid > w_next[live], w_layer, -1)
        # eq:V_switch2: grid layer i -> waypoint, then an edge.
        g_new = g_next.copy()
        g_to_wp = np.full(g_next.shape, -1, dtype=np.int64)
        for i in range(g_next.shape[0]):
            via, arg = _max_waypoint_value(w_next[live], self.switches.to_waypoint[i], g_next.shape[2])
            better = via > g_next[i]
            g_new[i] = np.where(better, via, g_next[i])
            g_to_wp[i] = np.where(better, arg, -1)
        policy = (chosen_u, choice, g_to_wp, w_to_g) if return_policy else None
        return g_new, w_new, policy


class _FixedGridStep:
    """One step of the grid layers under a fixed (input, switch) policy: ``(NR, n_live, N)``.

    The operator of ``evaluate_stationary_policy`` (``value_iteration``) for one sweep, without
    the switches to waypoints (those are applied by the caller).
    """

    def __init__(self, program: GridLayerProgram, policy_input, policy_layer):
        live = program.live
        self.program = program
        nr = policy_input.shape[0]
        abstraction = program.abstraction
        self.operators = [abstraction.fixed_input_operator(np.asarray(policy_input[i][live], np.int64))
                          for i in range(nr)]
        self.layers = [np.asarray(policy_layer[i][live], np.int64) for i in range(nr)]

    def __call__(self, values: np.ndarray) -> np.ndarray:
        program, live = self.program, self.program.live
        nr = len(self.operators)
        prepared = [
            self.operators[0].prepare(worst_case_successor_values(values[j], program.succ.per_layer[j], live))
            for j in range(nr)
        ]
        new = np.zeros((nr, live.size, values.shape[2]))
        for i in range(nr):
            for j in np.unique(self.layers[i]):
                np.copyto(new[i], self.operators[i].finish(prepared[j]) - program.delta[i, j],
                          where=self.layers[i] == j)
        return np.clip(new, 0.0, 1.0, out=new)


def _gather_waypoint_values(values_live: np.ndarray, wp: np.ndarray, otherwise: np.ndarray) -> np.ndarray:
    """``values_live[a, wp[a, c]]`` where ``wp >= 0``, ``otherwise[a, c]`` elsewhere."""
    picked = np.take_along_axis(values_live, np.maximum(wp, 0), axis=1) if values_live.shape[1] else otherwise
    return np.where(wp >= 0, picked, otherwise)


def evaluate_heterogeneous_policy(coupled: _CoupledProgram, dfa, policy, best_edge, *, tolerance, max_iterations):
    """Values of the stored combined policy by its own operator, iterated from 0.

    Operator (the policy's: fixed inputs, fixed layer switches, fixed grid <-> waypoint
    switches, fixed edges)::

        G(xhat, q, i) = L(E_{u(i, q, xhat)}[W_j] - delta_ij),   j = s(i, q, xhat)
        E(x_w, q)     = value of edge best_edge[q, w] with the current waypoint values
        Pg(i, q, c)   = E(x_w, q) if w = grid_to_waypoint[i, q, c] >= 0 else G(c, q, i)
        Pw(q, w)      = min_{A_i(x_w)} G(., q, i) if i = waypoint_to_grid[q, w] >= 0 else E(x_w, q)

    Every switch is followed by a real step, so the operator is monotone and every iterate from
    0 is a lower bound on the closed-loop probability of the stored controller; stopping after
    ``max_iterations`` is sound.

    Parameters
    ----------
    coupled : _CoupledProgram
    dfa : DFA
    policy : tuple
        ``(policy_input, policy_layer, grid_to_waypoint, waypoint_to_grid)`` over all DFA states.
    best_edge : ndarray of int, shape (n_states, W)
    tolerance, max_iterations : stopping rule (sup-norm change of a sweep).

    Returns
    -------
    (grid_values (NR, n_states, N), waypoint_values (n_states, W), sweeps)
    """
    policy_input, policy_layer, grid_to_waypoint, waypoint_to_grid = policy
    live = coupled.live
    nr, n_cells = policy_input.shape[0], policy_input.shape[2]
    step = _FixedGridStep(coupled.grid, policy_input, policy_layer)
    g_to_wp = np.asarray(grid_to_waypoint)[:, live, :]
    w_to_g = np.asarray(waypoint_to_grid)[live]
    Pg = _initial_values(dfa, nr, n_cells)
    Pw = np.zeros(best_edge.shape)
    sweeps = 0
    for sweeps in range(1, max_iterations + 1):
        g_step = step(Pg)
        e_step = fixed_edge_sweep(Pw, coupled.outcome, coupled.target, coupled.p_edge, coupled.operator, best_edge)
        g_new = np.stack([_gather_waypoint_values(e_step[live], g_to_wp[i], g_step[i]) for i in range(nr)])
        w_new = e_step.copy()
        for i in range(nr):
            via = _min_grid_value(g_step[i], coupled.switches.related[i], coupled.n_waypoints)
            via = np.where(np.isfinite(via), via, 0.0)
            w_new[live] = np.where(w_to_g == i, via, w_new[live])
        change = max(float(np.max(np.abs(g_new - Pg[:, live]), initial=0.0)),
                     float(np.max(np.abs(w_new - Pw), initial=0.0)))
        Pg[:, live] = g_new
        Pw = w_new
        if change < tolerance:
            break
    return Pg, Pw, sweeps


def synthesize_heterogeneous(
    abstraction,
    roadmap,
    dfa,
    regions,
    *,
    eps,
    delta,
    D=None,
    operator: str = "multiplicative",
    tolerance: float = 1e-6,
    max_iterations: int = 1000,
    progress: bool | None = None,
    evaluate_policy: bool = True,
) -> HeterogeneousResult:
    """Coupled value iteration of grid layers and a waypoint roadmap (eq:overallBell).

    Parameters
    ----------
    abstraction : GridAbstraction
        Grid layers' abstraction (may cover a sub-box of the state space).
    roadmap : WaypointRoadmap
    dfa : DFA
    regions : RegionSet
    eps, delta : precisions and deviation matrix of the grid layers (as in ``synthesize``).
    D : array_like, optional
        Weighting matrix of the grid relations (identity by default).
    operator : {"multiplicative", "subtractive"}
        Waypoint operator (``stochsynth.synthesis.waypoint_vi``).
    tolerance, max_iterations, progress : as in ``synthesize``.
    evaluate_policy : bool
        Evaluate the stored combined policy (grid inputs and layer switches, grid -> waypoint
        switches, best edges, waypoint -> grid switches) by its own operator from 0
        (:func:`evaluate_heterogeneous_policy`).  Undiscounted reachability does not guarantee
        that the greedy policy attains the fixed point (staying in a grid layer with
        ``delta_ii = 0`` is free, so it may circle); the evaluation is the bound certified for
        the stored controller and ``probability`` uses it.

    Returns
    -------
    HeterogeneousResult
    """
    t_start = time.perf_counter()
    eps, delta = _as_eps_delta(eps, delta)
    nr = eps.size
    grid = abstraction.grid
    n = abstraction.system.n
    D = np.eye(n) if D is None else np.asarray(D, dtype=float)
    if D.shape != (n, n):
        raise ShapeError(f"D must have shape ({n}, {n}), got shape {D.shape}")
    if tuple(dfa.atoms) != tuple(regions.atoms):
        raise InvalidValueError(
            f"the DFA's atoms {list(dfa.atoms)} differ from the regions' {list(regions.atoms)}"
        )
    if operator not in ("multiplicative", "subtractive"):
        raise InvalidValueError(f"operator must be 'multiplicative' or 'subtractive', got {operator!r}")
    if max_iterations < 1:
        raise InvalidValueError(f"max_iterations must be >= 1, got {max_iterations}")
    _check_dfa(roadmap, dfa)
    if progress is None:
        progress = sys.stderr.isatty()

    timings = {}
    t0 = time.perf_counter()
    succ = SuccessorTables.build(abstraction, dfa, regions, eps)
    live = _live_states(dfa)
    switches = SwitchSets.build(grid, roadmap, eps, D)
    outcome = edge_outcomes(roadmap, dfa)
    timings["labelling"] = time.perf_counter() - t0

    n_states, n_cells, n_w = len(dfa.states), grid.n_cells, roadmap.n_waypoints
    source, target, p_edge = roadmap.edges.source, roadmap.edges.target, roadmap.edge_probability
    coupled = _CoupledProgram(GridLayerProgram(abstraction, succ, live, delta), switches, outcome,
                              source, target, p_edge, operator, n_w)
    Vg = _initial_values(dfa, nr, n_cells)
    Vw = np.zeros((n_states, n_w))

    t0 = time.perf_counter()
    bar = _progress_bar(max_iterations, progress, "heterogeneous value iteration")
    iterations, change, converged, want_policy, policy = 0, np.inf, False, False, None
    while iterations < max_iterations and live.size:
        g_new, w_new, policy = coupled.sweep(Vg, Vw, return_policy=want_policy)
        change = max(
            float(np.max(np.abs(g_new - Vg[:, live, :]), initial=0.0)),
            float(np.max(np.abs(w_new[live] - Vw[live]), initial=0.0)),
        )
        Vg[:, live, :] = g_new
        Vw = w_new
        iterations += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(change=f"{change:.1e}")
        if want_policy:
            converged = True
            break
        if change < tolerance:
            want_policy = True
    if bar is not None:
        bar.close()
    if policy is None and live.size:
        # Out of sweeps: record the greedy policy of the last values without changing them.
        _, _, policy = coupled.sweep(Vg, Vw, return_policy=True)
        converged = converged or change < tolerance
    timings["sweeps"] = time.perf_counter() - t0

    stored = _store_policy(abstraction, dfa, nr, n_w, live, policy)
    edge_vals = _edge_values(Vw, outcome, target, p_edge, operator)
    best_edge = _best_edges(edge_vals, source, Vw, n_w)
    policy_values = wp_policy_values = None
    policy_sweeps = 0
    if evaluate_policy and live.size:
        t0 = time.perf_counter()
        policy_values, wp_policy_values, policy_sweeps = evaluate_heterogeneous_policy(
            coupled, dfa, stored, best_edge, tolerance=tolerance, max_iterations=max_iterations,
        )
        timings["policy_evaluation"] = time.perf_counter() - t0
    waypoint_values = WaypointValues(
        values=Vw, best_edge=best_edge, iterations=iterations, converged=bool(converged), operator=operator,
    )
    timings["total"] = time.perf_counter() - t_start
    for arr in (Vg, Vw, best_edge, policy_values, wp_policy_values) + stored:
        if arr is not None:
            arr.setflags(write=False)
    policy_input, policy_layer, grid_to_waypoint, waypoint_to_grid = stored
    grid_result = SynthesisResult(
        abstraction=abstraction, dfa=dfa, regions=regions, eps=eps, delta=delta, D=D,
        values=Vg, policy_input=policy_input, policy_layer=policy_layer,
        iterations=iterations, converged=bool(converged),
        final_change=float(change) if np.isfinite(change) else 0.0,
        tolerance=float(tolerance), horizon=None,
        switching="heterogeneous", timings=dict(timings),
        policy_values=policy_values, policy_iterations=policy_sweeps,
    )
    return HeterogeneousResult(
        grid=grid_result, roadmap=roadmap, waypoint=waypoint_values, switches=switches,
        grid_to_waypoint=grid_to_waypoint, waypoint_to_grid=waypoint_to_grid,
        iterations=iterations, converged=bool(converged), timings=timings,
        waypoint_policy_values=wp_policy_values, policy_iterations=policy_sweeps,
    )


def _store_policy(abstraction, dfa, nr, n_w, live, policy):
    """Full-size policy arrays from the live-state policy of a sweep (defaults elsewhere)."""
    n_states, n_cells = len(dfa.states), abstraction.grid.n_cells
    policy_input = np.zeros((nr, n_states, n_cells), dtype=_input_dtype(abstraction.inputs.n_inputs))
    policy_layer = np.repeat(np.arange(nr, dtype=np.uint8)[:, None, None], n_states, 1).repeat(n_cells, 2)
    grid_to_waypoint = np.full((nr, n_states, n_cells), -1, dtype=np.int64)
    waypoint_to_grid = np.full((n_states, n_w), -1, dtype=np.int64)
    if live.size and policy is not None:
        chosen_u, choice, g_to_wp, w_to_g = policy
        policy_input[:, live, :] = chosen_u
        policy_layer[:, live, :] = choice
        grid_to_waypoint[:, live, :] = g_to_wp
        waypoint_to_grid[live] = w_to_g
    return policy_input, policy_layer, grid_to_waypoint, waypoint_to_grid

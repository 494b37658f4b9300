"""Value iteration on a waypoint roadmap (eq:Bel_PRM, section 6).

Semantics (the same as the grid values): ``V(x_w, q)`` is a lower bound, uniform over the
states ``x`` in ``E(x_w)``, on the probability that the DFA reaches acceptance in *future* steps
when the system is at ``x`` and the DFA is in ``q`` (``q`` already obtained from the current
label).  Following edge ``e: x_w -> x_w'`` the DFA reads the fixed letters of the tubes
``E(z_1), ..., E(z_{n_s})`` (well-posedness), so the outcome of an edge from ``q`` is fixed:

* acceptance after ``k <= n_s`` letters: value ``(1 - delta_w)**k`` (the first ``k`` tubes hold
  with at least this probability; ``k = n_s`` gives ``p_e = (1 - delta_w)**n_s``);
* a trap state is entered: value 0 (the edge is useless from ``q``);
* otherwise the DFA is in a non-accepting ``q'`` at ``x_w'`` and the value is
  ``p_e * V(x_w', q')`` (``operator="multiplicative"``) or ``L(V(x_w', q') - (1 - p_e))``
  (``operator="subtractive"``, the paper's eq:Bel_PRM), ``L(v) = min(1, max(0, v))``.

``V(x_w, q)`` is the maximum over the edges leaving ``x_w`` (0 without edges).

Why the multiplicative form is sound
------------------------------------
Let ``T`` be the event that the state stays in the tubes ``E(z_1), ..., E(z_{n_s})``.  Started
anywhere in ``E(x_w)`` and tracking with ``u = v_k + K (x - z_k)``, each step keeps the state in
the next tube with probability at least ``1 - delta_w`` whatever the current state of the tube
(this is what ``eps_w`` is computed for, Appendix B), and the noise is i.i.d.; so
``P(T) >= p_e``.  On ``T`` the DFA reads exactly the edge's letters, ending in ``q'``, and the
state at time ``n_s`` lies in ``E(x_w')``.  By the Markov property at the fixed time ``n_s``,
the conditional probability of later acceptance given that state is at least ``V(x_w', q')``
because ``V`` is a bound *uniform* over the ellipsoid.  Hence
``P(accept) >= P(T) V(x_w', q') >= p_e V(x_w', q')``.  Since ``V <= 1``,
``p V - (V - (1 - p)) = (1 - p)(1 - V) >= 0``: the multiplicative bound is never below the
subtractive one.  It is the default; pick ``"subtractive"`` to reproduce the paper.

The iteration starts from ``V = 0``; every iterate is the bound of a finite-horizon policy, so
the values are sound whether or not the iteration converged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidValueError, ShapeError, SpecificationError
from ..model.system import readonly_array as _readonly

__all__ = [
    "WaypointValues",
    "edge_outcomes",
    "fixed_edge_sweep",
    "roadmap_probability",
    "waypoint_value_iteration",
]

_OPERATORS = ("multiplicative", "subtractive")


@dataclass(frozen=True, eq=False)
class WaypointValues:
    """Result of :func:`waypoint_value_iteration`.

    Attributes
    ----------
    values : ndarray, shape (n_dfa_states, W)
        ``values[q, w]``: the lower bound ``V(x_w, q)``.  For an accepting ``q`` it is the bound
        on reaching acceptance *again* in future steps (as for the grid values); it is never
        used for a satisfaction bound, which takes ``max(1_Qf(q), V)``.
    best_edge : ndarray of int, shape (n_dfa_states, W)
        Index into ``roadmap.edges`` of a maximising edge; -1 where the value is 0.
    iterations : int
    converged : bool
        The last sweep changed no value by more than ``tolerance`` (always ``False`` for a
        fixed ``horizon`` that stopped before that).
    operator : str
    """

    values: np.ndarray
    best_edge: np.ndarray
    iterations: int
    converged: bool
    operator: str


def _check_dfa(roadmap, dfa) -> None:
    if tuple(dfa.atoms) != tuple(roadmap.atoms):
        raise SpecificationError(
            f"the DFA's atoms {tuple(dfa.atoms)} differ from the roadmap's atoms {tuple(roadmap.atoms)}"
        )


def edge_outcomes(roadmap, dfa):
    """What each edge does to each DFA state.

    Returns
    -------
    final_state : ndarray of int, shape (n_dfa_states, E)
        DFA state after reading the edge's letters (meaningful where ``running``).
    running : ndarray of bool, shape (n_dfa_states, E)
        Neither accepted nor trapped along the edge: the value continues at the target.
    constant : ndarray, shape (n_dfa_states, E)
        Value of the edge where not ``running``: ``(1 - delta_w)**k`` when acceptance happens
        after ``k`` letters, 0 when a trap is entered.
    """
    table = np.asarray(dfa.table)
    accepting = np.asarray(dfa.accepting_mask, bool)
    trap = np.asarray(dfa.trap_mask, bool)
    n_q, n_e = table.shape[0], len(roadmap.edges)
    q = np.broadcast_to(np.arange(n_q)[:, None], (n_q, n_e)).copy()
    running = np.ones((n_q, n_e), dtype=bool)
    constant = np.zeros((n_q, n_e))
    keep_prob = 1.0 - roadmap.delta_w
    for k in range(roadmap.steps):
        nxt = table[q, roadmap.edges.letters[None, :, k]]
        q = np.where(running, nxt, q)
        accepted_now = running & accepting[q]
        constant[accepted_now] = keep_prob ** (k + 1)
        running &= ~(accepting[q] | trap[q])
    return q, running, constant


def _edge_values(V, outcome, target, p_edge, operator):
    final_state, running, constant = outcome
    continued = V[final_state, target[None, :]]
    if operator == "multiplicative":
        continued = p_edge * continued
    else:
        continued = np.clip(continued - (1.0 - p_edge), 0.0, 1.0)
    return np.where(running, continued, constant)


def _max_over_sources(edge_values, source, n_waypoints):
    """``out[q, w] = max`` of ``edge_values[q, e]`` over edges with ``source[e] = w`` (0 if none).

    ``source`` is sorted (``WaypointEdges`` are sorted by source)."""
    n_q = edge_values.shape[0]
    out = np.zeros((n_q, n_waypoints))
    if source.size == 0:
        return out
    starts = np.flatnonzero(np.r_[True, source[1:] != source[:-1]])
    out[:, source[starts]] = np.maximum.reduceat(edge_values, starts, axis=1)
    return np.maximum(out, 0.0)


def fixed_edge_sweep(V, outcome, target, p_edge, operator, edges):
    """One sweep of the waypoint operator with the edge fixed per (DFA state, waypoint).

    Parameters
    ----------
    V : ndarray, shape (n_dfa_states, W)
        Current waypoint values.
    outcome : tuple
        :func:`edge_outcomes` of the roadmap and the DFA.
    target : ndarray of int, shape (E,)
        Target waypoint of each edge.
    p_edge : float
        ``(1 - delta_w)**n_s``.
    operator : {"multiplicative", "subtractive"}
    edges : ndarray of int, shape (n_dfa_states, W)
        Edge followed from each ``(q, w)`` (e.g. ``WaypointValues.best_edge``); -1: none (0).

    Returns
    -------
    ndarray, shape (n_dfa_states, W)
        ``T_e V``: the value of following ``edges[q, w]`` once and then ``V`` at its target.
        Monotone in ``V``; iterated from 0 every iterate is a sound lower bound for the
        stationary edge policy.
    """
    edges = np.asarray(edges, dtype=np.int64)
    if edges.shape != V.shape:
        raise ShapeError(f"edges must have shape {V.shape} (n_dfa_states, W), got {edges.shape}")
    if edges.size == 0 or outcome[0].shape[1] == 0:
        return np.zeros(V.shape)
    edge_vals = _edge_values(V, outcome, target, p_edge, operator)
    picked = np.take_along_axis(edge_vals, np.maximum(edges, 0), axis=1)
    return np.where(edges >= 0, np.maximum(picked, 0.0), 0.0)


def _best_edges(edge_values, source, values, n_waypoints):
    best = np.full((edge_values.shape[0], n_waypoints), -1, dtype=np.int64)
    if source.size == 0:
        return best
    starts = np.flatnonzero(np.r_[True, source[1:] != source[:-1]])
    ends = np.r_[starts[1:], source.size]
    for s, e in zip(starts, ends):
        w = source[s]
        arg = s + np.argmax(edge_values[:, s:e], axis=1)
        best[:, w] = np.where(values[:, w] > 0, arg, -1)
    return best


def waypoint_value_iteration(
    roadmap,
    dfa,
    *,
    operator: str = "multiplicative",
    tolerance: float = 1e-6,
    max_iterations: int = 1000,
    horizon: int | None = None,
) -> WaypointValues:
    """Robust value iteration on a waypoint roadmap (module docstring for the operators).

    Parameters
    ----------
    roadmap : WaypointRoadmap
    dfa : DFA
        Built over the same atoms as the roadmap's regions.
    operator : {"multiplicative", "subtractive"}
        ``"multiplicative"`` (default) is tighter and sound; ``"subtractive"`` is eq:Bel_PRM.
    tolerance : float
        Stop when no value changes by more than this in a sweep (ignored with ``horizon``).
    max_iterations : int
        Bound on the sweeps without ``horizon``.
    horizon : int, optional
        Do exactly this many sweeps (edges), i.e. bound acceptance within ``horizon`` edges.

    Returns
    -------
    WaypointValues
    """
    if operator not in _OPERATORS:
        raise InvalidValueError(f"operator must be one of {_OPERATORS}, got {operator!r}")
    if not (tolerance >= 0):
        raise InvalidValueError(f"tolerance must be >= 0, got {tolerance!r}")
    if horizon is not None and (int(horizon) != horizon or horizon < 0):
        raise InvalidValueError(f"horizon must be an integer >= 0, got {horizon!r}")
    if int(max_iterations) != max_iterations or max_iterations < 0:
        raise InvalidValueError(f"max_iterations must be an integer >= 0, got {max_iterations!r}")
    _check_dfa(roadmap, dfa)

    source, target = roadmap.edges.source, roadmap.edges.target
    n_w, p_edge = roadmap.n_waypoints, roadmap.edge_probability
    outcome = edge_outcomes(roadmap, dfa)
    V = np.zeros((np.asarray(dfa.table).shape[0], n_w))
    sweeps = int(horizon) if horizon is not None else int(max_iterations)
    iterations, change = 0, np.inf
    for _ in range(sweeps):
        V_new = _max_over_sources(_edge_values(V, outcome, target, p_edge, operator), source, n_w)
        change = float(np.max(np.abs(V_new - V))) if V.size else 0.0
        V, iterations = V_new, iterations + 1
        if horizon is None and change <= tolerance:
            break
    # A policy greedy with respect to the final V attains at least V when delta_w > 0: the
    # iterates increase, so T_mu V = T V >= V, and T_mu discounts every continuing edge.
    edge_vals = _edge_values(V, outcome, target, p_edge, operator)
    return WaypointValues(
        values=_readonly(V),
        best_edge=_readonly(_best_edges(edge_vals, source, V, n_w), np.int64),
        iterations=iterations,
        converged=bool(change <= tolerance),
        operator=operator,
    )


def roadmap_probability(roadmap, values: WaypointValues, dfa, x0, *, return_waypoint: bool = False):
    """Certified lower bound on satisfying the specification from initial states ``x0``.

    For ``x0`` in ``E(x_w)`` the tracking starts at ``z_0 = x_w``; the letter of ``x0`` is the
    waypoint's letter (its ellipsoid carries one letter), so ``qbar0 = tau(q0, letter_w)`` and
    the bound is ``max(1_Qf(qbar0), V(x_w, qbar0))``, maximised over the waypoints whose
    ellipsoid contains ``x0``.  Points in no ellipsoid get 0 (the roadmap certifies nothing
    there, even when the initial label already accepts).

    Parameters
    ----------
    roadmap : WaypointRoadmap
    values : WaypointValues
    dfa : DFA
    x0 : array_like, shape (..., n)
    return_waypoint : bool
        Also return the maximising waypoint per point (-1 where none contains it).

    Returns
    -------
    probability : ndarray, shape (...)
    waypoint : ndarray of int, shape (...), only with ``return_waypoint``
    """
    _check_dfa(roadmap, dfa)
    V = np.asarray(values.values)
    if V.shape != (np.asarray(dfa.table).shape[0], roadmap.n_waypoints):
        raise ShapeError(
            f"values must have shape (n_dfa_states, W) = "
            f"({np.asarray(dfa.table).shape[0]}, {roadmap.n_waypoints}), got {V.shape}"
        )
    table = np.asarray(dfa.table)
    q0 = table[dfa.initial_index, roadmap.letters]  # (W,)
    at_waypoint = np.maximum(np.asarray(dfa.accepting_mask, float)[q0], V[q0, np.arange(roadmap.n_waypoints)])
    inside = roadmap.contains(x0)  # (..., W)
    candidate = np.where(inside, at_waypoint, -1.0)
    if roadmap.n_waypoints == 0:
        prob = np.zeros(inside.shape[:-1])
        best = np.full(inside.shape[:-1], -1, dtype=np.int64)
    else:
        best = np.argmax(candidate, axis=-1)
        prob = np.maximum(np.take_along_axis(candidate, best[..., None], axis=-1)[..., 0], 0.0)
        best = np.where(np.any(inside, axis=-1), best, -1)
    return (prob, best) if return_waypoint else prob

"""Where the waypoints go: Alg. 1's uniform rounds and the goal-directed backward tree.

* ``uniform`` (Alg. 1): rounds of uniform well-posed samples with every edge among them, until
  the graph is strongly connected.
* ``goal``: goal waypoints first (ellipsoids inside the gridded ``entry_box``, or inside a region
  the DFA needs), spread over their feasible set by farthest-point selection; then a tree grown
  backwards, RRT-style: candidates are steered from the nearest goal-connected waypoint towards
  uncovered lattice points (or start states), and one is accepted when an edge from it to a
  goal-connected waypoint exists and its ellipsoid covers new lattice points (greedy in the new
  coverage).  Accepted waypoints also get the edges to and from every other waypoint.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from ..model import Box, BoxRegion
from ..model.geometry import axis_reach
from ._edges import find_edges, pairs_between, reach_box
from ._wp_geometry import ellipsoid_in_box, letters_from_geometries

if TYPE_CHECKING:
    from ._samplers import GoalSampler

#: Lattice-by-waypoint blocks of the coverage test (elements).
_COVER_BLOCK = 2_000_000


def coverage_lattice(box: Box, total: int) -> np.ndarray:
    """Cell-centred lattice of about ``total`` points in ``box``, shape ``(L, n)``."""
    n = box.dim
    per_axis = max(2, int(round(total ** (1.0 / n))))
    axes = [box.lower[i] + (np.arange(per_axis) + 0.5) * (box.upper[i] - box.lower[i]) / per_axis for i in range(n)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n)


def covered_by(x: np.ndarray, centres: np.ndarray, Dw: np.ndarray, eps: float) -> np.ndarray:
    """``(L,)`` bool: ``x[l]`` lies in some ellipsoid ``||x - c||_Dw <= eps`` (in blocks)."""
    out = np.zeros(x.shape[0], dtype=bool)
    if centres.shape[0] == 0 or x.shape[0] == 0:
        return out
    L = np.linalg.cholesky(Dw)  # ||v||_Dw = ||L^T v||
    xc, cc = x @ L, centres @ L
    step = max(1, _COVER_BLOCK // centres.shape[0])
    for lo in range(0, x.shape[0], step):
        d = xc[lo:lo + step, None, :] - cc[None, :, :]
        out[lo:lo + step] = np.any(np.einsum("lwi,lwi->lw", d, d) <= eps * eps, axis=1)
    return out


def goal_connected(n_points: int, source: np.ndarray, target: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Waypoints with a directed path (possibly empty) to a goal waypoint."""
    reach = np.array(goal, dtype=bool, copy=True)
    if source.size == 0:
        return reach
    while True:
        new = reach.copy()
        np.logical_or.at(new, source, reach[target])
        if np.array_equal(new, reach):
            return reach
        reach = new


def strongly_connected(n_points: int, source: np.ndarray, target: np.ndarray) -> tuple[bool, int]:
    if n_points == 0:
        return False, 0
    adj = csr_matrix((np.ones(source.size), (source, target)), shape=(n_points, n_points))
    count, _ = connected_components(adj, directed=True, connection="strong")
    return count == 1, int(count)


def farthest_points(pool: np.ndarray, k: int, Dw: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``k`` points of ``pool`` spread by farthest-point selection (Dw-metric)."""
    if pool.shape[0] <= k:
        return np.arange(pool.shape[0])
    L = np.linalg.cholesky(Dw)
    p = pool @ L
    chosen = [int(rng.integers(pool.shape[0]))]
    dist = np.sum((p - p[chosen[0]]) ** 2, axis=1)
    for _ in range(k - 1):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.sum((p - p[nxt]) ** 2, axis=1))
    return np.array(chosen, dtype=np.int64)


def needed_atoms(dfa, n_atoms: int) -> np.ndarray:
    """Atoms whose singleton letter moves some live DFA state (to another non-trap state)."""
    if dfa is None:
        return np.ones(n_atoms, dtype=bool)
    table = np.asarray(dfa.table)
    live = ~(np.asarray(dfa.accepting_mask, bool) | np.asarray(dfa.trap_mask, bool))
    trap = np.asarray(dfa.trap_mask, bool)
    out = np.zeros(n_atoms, dtype=bool)
    for i in range(n_atoms):
        q = np.flatnonzero(live)
        nxt = table[q, 1 << i]
        out[i] = bool(np.any((nxt != q) & ~trap[nxt]))
    return out


class RoadmapBuilder:
    """Growing point and edge sets of one roadmap construction."""

    def __init__(self, system, regions, prob, geoms, eps_w, Dw, *, entry_box, needed):
        self.system, self.regions, self.prob, self.geoms = system, regions, prob, geoms
        self.eps_w, self.Dw = float(eps_w), Dw
        self.entry_box, self.needed = entry_box, needed
        n = system.n
        self.points = np.zeros((0, n))
        self.letters = np.zeros(0, dtype=np.int64)
        self.edge_parts: list[tuple] = []
        self.n_candidates = 0
        self.reach = axis_reach(self.eps_w, Dw)

    # -- points ---------------------------------------------------------------------------------

    def well_posed(self, x: np.ndarray):
        letters, one_letter = letters_from_geometries(x, self.geoms, self.system.C, self.eps_w)
        return letters, one_letter & ellipsoid_in_box(x, self.eps_w, self.Dw, self.system.states)

    def add_points(self, x: np.ndarray, letters: np.ndarray) -> np.ndarray:
        start = self.points.shape[0]
        self.points = np.vstack([self.points, x])
        self.letters = np.concatenate([self.letters, letters])
        return np.arange(start, self.points.shape[0])

    def is_goal(self, x: np.ndarray, letters: np.ndarray) -> np.ndarray:
        if self.entry_box is not None:
            return ellipsoid_in_box(x, self.eps_w, self.Dw, self.entry_box)
        mask = sum(1 << int(i) for i in np.flatnonzero(self.needed))
        return (np.asarray(letters, np.int64) & mask) != 0

    # -- edges ----------------------------------------------------------------------------------

    def search(self, si, ti, points=None, letters=None):
        pts = self.points if points is None else points
        lts = self.letters if letters is None else letters
        if self.prob is None or np.size(si) == 0:
            return None
        return find_edges(self.prob, pts, lts, si, ti)

    def add_edges(self, result) -> None:
        if result is not None and result[0].size:
            self.edge_parts.append(result)

    def connect(self, new: np.ndarray, old: np.ndarray) -> None:
        """Edges new -> every and old -> new (old -> old pairs are done)."""
        every = np.arange(self.points.shape[0])
        for sources, targets in ((new, every), (old, new)):
            if sources.size and targets.size:
                self.add_edges(self.search(*pairs_between(sources, targets)))

    def edge_arrays(self):
        n, m, steps = self.system.n, self.system.m, None
        if self.prob is not None:
            steps = self.prob.steps
        if not self.edge_parts:
            steps = steps or 1
            return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, steps * m)),
                    np.zeros((0, steps + 1, n)), np.zeros((0, steps), np.int64))
        return tuple(np.concatenate([p[i] for p in self.edge_parts]) for i in range(5))

    def sources_targets(self):
        if not self.edge_parts:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return (np.concatenate([p[0] for p in self.edge_parts]),
                np.concatenate([p[1] for p in self.edge_parts]))

    def goal_mask(self) -> np.ndarray:
        return self.is_goal(self.points, self.letters)

    def goal_connected(self) -> np.ndarray:
        s, t = self.sources_targets()
        return goal_connected(self.points.shape[0], s, t, self.goal_mask())


# ----------------------------------------------------------------------------------------------
# Alg. 1
# ----------------------------------------------------------------------------------------------


def grow_uniform(b: RoadmapBuilder, rng, *, samples, max_rounds, require_strongly_connected):
    """Alg. 1; returns ``(rounds, stop_reason)``."""
    X = b.system.states
    n_old = 0
    rounds = 0
    pending = b.points.shape[0] > 0 or samples > 0
    reason = "one_round"
    while pending:
        rounds += 1
        cand = rng.uniform(X.lower, X.upper, size=(samples, b.system.n))
        b.n_candidates += samples
        letters, ok = b.well_posed(cand)
        b.add_points(cand[ok], letters[ok])
        W = b.points.shape[0]
        if W > n_old:
            b.connect(np.arange(n_old, W), np.arange(n_old))
        n_old = W
        connected, _ = strongly_connected(W, *b.sources_targets())
        if connected:
            reason = "strongly_connected"
        elif rounds >= max_rounds:
            reason = "max_rounds"
        pending = require_strongly_connected and not connected and rounds < max_rounds and samples > 0
    return rounds, reason


# ----------------------------------------------------------------------------------------------
# Goal-directed growth
# ----------------------------------------------------------------------------------------------


def _seed_pool(b: RoadmapBuilder, rng, count: int) -> np.ndarray:
    """Well-posed goal points: uniform in the box of feasible centres (entry box or regions)."""
    X = b.system.states
    lo, hi = X.lower + b.reach, X.upper - b.reach
    boxes = []
    if b.entry_box is not None:
        boxes.append((np.maximum(lo, b.entry_box.lower + b.reach), np.minimum(hi, b.entry_box.upper - b.reach)))
    else:
        C = np.asarray(b.system.C, float)
        identity_output = C.shape[0] == C.shape[1] and np.allclose(C, np.eye(C.shape[0]))
        if identity_output:
            for region, need in zip(b.regions, b.needed):
                if not need or not isinstance(region, BoxRegion):
                    continue
                boxes.append((np.maximum(lo, region.lower + b.reach), np.minimum(hi, region.upper - b.reach)))
        if not boxes:
            boxes.append((lo, hi))
    pool = []
    for l, h in boxes:
        if np.any(l > h):
            continue
        x = rng.uniform(l, h, size=(count, b.system.n))
        b.n_candidates += count
        letters, ok = b.well_posed(x)
        ok &= b.is_goal(x, letters)
        pool.append(x[ok])
    return np.vstack(pool) if pool else np.zeros((0, b.system.n))


def _proposals(b: RoadmapBuilder, rng, targets, anchors, count, goal_bias, step_length):
    """Candidates steered towards uncovered targets, plus uniform ones.

    A steered candidate is a predecessor of a goal-connected anchor (one of the three nearest
    to a target, drawn at random) under the nominal dynamics,
    ``c = A^{-n_s} (a - c_{n_s} - Gamma v)``, with ``v`` the least-norm input from the target
    to the anchor clipped to the shrunk input box (plus a little noise): the candidate moves
    from the anchor towards the target as far as the inputs allow, and the edge ``c -> a``
    exists up to the tube constraints.  Without an invertible ``A`` the candidate is a step from the anchor towards
    the target instead.
    """
    X = b.system.states
    n = b.system.n
    n_bias = int(round(goal_bias * count)) if targets.shape[0] and anchors.shape[0] else 0
    out = [rng.uniform(X.lower, X.upper, size=(count - n_bias, n))]
    if n_bias == 0:
        return out[0]
    L = np.linalg.cholesky(b.Dw)
    d2 = np.sum(((targets[:, None, :] - anchors[None, :, :]) @ L) ** 2, axis=-1)  # (T, A)
    k_near = min(3, anchors.shape[0])
    near = np.argsort(d2, axis=1)[:, :k_near]
    dist = np.sqrt(d2[np.arange(targets.shape[0]), near[:, 0]])
    weight = np.exp(-(dist - dist.min()) / max(step_length, 1e-12))  # frontier first
    pick = rng.choice(targets.shape[0], size=n_bias, p=weight / weight.sum())
    u = targets[pick]
    a = anchors[near[pick, rng.integers(k_near, size=n_bias)]]
    prob = b.prob
    An = prob.A_pows[-1]
    if np.linalg.cond(An) < 1e8:
        # v reaching a from u (least norm), clipped to the input box, with a little noise
        want = (a - prob.drift[-1] - u @ An.T) @ prob.gamma_pinv.T
        lo, hi = prob.lp_bounds[:2]  # inside the bounds the LP uses
        v = np.clip(want + 0.1 * (hi - lo) * rng.standard_normal(want.shape), lo, hi)
        out.append(np.linalg.solve(An, (a - prob.drift[-1] - v @ prob.gamma.T).T).T)
    else:
        gap = np.linalg.norm(u - a, axis=1, keepdims=True)
        length = step_length * rng.uniform(0.3, 1.2, size=(n_bias, 1))
        out.append(a + np.minimum(1.0, length / np.maximum(gap, 1e-12)) * (u - a))
    margin = 1e-6 * (1.0 + np.abs(X.upper - X.lower))
    lo, hi = X.lower + b.reach + margin, X.upper - b.reach - margin
    return np.clip(np.vstack(out), lo, np.maximum(lo, hi))  # centres whose ellipsoid can fit in X


def grow_goal(b: RoadmapBuilder, rng, sampler: GoalSampler, *, targets, start_states):
    """Goal seeds, then the backward tree; returns ``(rounds, n_seeds, stop_reason)``.

    ``sampler`` gives the options (candidates per round, rounds, goal seeds, seed pool, waypoints,
    goal bias, patience); ``targets`` are the points to cover, ``start_states`` the starts offered
    as waypoints (``None``: none)."""
    samples, max_rounds, max_waypoints = sampler.samples, sampler.max_rounds, sampler.max_waypoints
    goal_bias, patience = float(sampler.goal_bias), sampler.patience
    pool = _seed_pool(b, rng, sampler.seed_pool)
    if pool.shape[0] == 0 and not b.goal_mask().any():
        return 0, 0, "no_seeds"
    seeds = pool[farthest_points(pool, sampler.n_entry, b.Dw, rng)]
    letters, _ = b.well_posed(seeds)
    new = b.add_points(seeds, letters)
    b.connect(np.arange(b.points.shape[0]), np.zeros(0, np.int64))  # extra waypoints and seeds
    if b.prob is None:
        return 0, int(new.size), "no_inputs"
    _, half = reach_box(b.prob)
    step_length = float(np.linalg.norm(half))
    rounds, stalled, reason = 0, 0, "max_rounds"
    while rounds < max_rounds:
        gc = b.goal_connected()
        anchors = b.points[gc]
        uncovered = ~covered_by(targets, anchors, b.Dw, b.eps_w)
        if not uncovered.any():
            reason = "covered"
            break
        if b.points.shape[0] >= max_waypoints:
            reason = "max_waypoints"
            break
        rounds += 1
        cand = _proposals(b, rng, targets[uncovered], anchors, samples, goal_bias, step_length)
        b.n_candidates += cand.shape[0]
        n_priority = 0
        if start_states is not None:
            pending = start_states[~covered_by(start_states, anchors, b.Dw, b.eps_w)]
            _, pending_ok = b.well_posed(pending)
            pending = pending[pending_ok]
            n_priority = pending.shape[0]
            cand = np.vstack([pending, cand])
        c_letters, ok = b.well_posed(cand)
        cand, c_letters = cand[ok], c_letters[ok]
        accepted = _accept(b, cand, c_letters, np.flatnonzero(gc), targets[uncovered],
                           max_waypoints - b.points.shape[0], n_priority)
        if accepted == 0:
            stalled += 1
            if stalled >= patience:
                reason = "stalled"
                break
        else:
            stalled = 0
    else:
        gc = b.goal_connected()
        if not (~covered_by(targets, b.points[gc], b.Dw, b.eps_w)).any():
            reason = "covered"
    return rounds, int(new.size), reason


def _accept(b: RoadmapBuilder, cand, c_letters, gc_idx, uncovered_targets, room, n_priority=0) -> int:
    """Accept candidates with an edge into the goal-connected set: the first ``n_priority``
    (start states) whenever they have one, then greedily by new coverage, then stepping stones."""
    if cand.shape[0] == 0 or room <= 0:
        return 0
    W = b.points.shape[0]
    pts = np.vstack([b.points, cand])
    lts = np.concatenate([b.letters, c_letters])
    cand_idx = np.arange(W, W + cand.shape[0])
    found = b.search(*pairs_between(cand_idx, gc_idx), points=pts, letters=lts)
    if found is None or found[0].size == 0:
        return 0
    has_edge = np.zeros(cand.shape[0], dtype=bool)
    has_edge[found[0] - W] = True
    L = np.linalg.cholesky(b.Dw)
    d = (uncovered_targets[None, :, :] - cand[:, None, :]) @ L
    gain = np.einsum("cti,cti->ct", d, d) <= b.eps_w**2  # (C, T)
    gain &= has_edge[:, None]
    chosen = [int(c) for c in np.flatnonzero(has_edge[:n_priority])][:room]
    remaining = np.ones(uncovered_targets.shape[0], dtype=bool)
    for c in chosen:
        remaining &= ~gain[c]
    while len(chosen) < room:
        score = (gain & remaining[None, :]).sum(axis=1)
        best = int(np.argmax(score))
        if score[best] == 0:
            break
        chosen.append(best)
        remaining &= ~gain[best]
    # stepping stones: for a target still uncovered, the candidate that comes closest to it,
    # if it gets closer than every goal-connected waypoint by a quarter of the radius
    if remaining.any() and len(chosen) < room:
        anchors = b.points[gc_idx]
        offsets = (uncovered_targets[remaining][:, None] - anchors[None]) @ L
        gap_now = np.sqrt(np.min(np.sum(offsets**2, axis=-1), axis=1))
        d_cand = np.sqrt(np.einsum("cti,cti->ct", d[:, remaining], d[:, remaining]))
        d_cand[~has_edge] = np.inf
        d_cand[chosen] = np.inf
        best = np.argmin(d_cand, axis=0)
        closer = d_cand[best, np.arange(best.size)] < gap_now - 0.25 * b.eps_w
        for c in np.unique(best[closer]):
            if len(chosen) >= room:
                break
            chosen.append(int(c))
    if not chosen:
        return 0
    chosen = np.array(sorted(set(chosen)), dtype=np.int64)
    new = b.add_points(cand[chosen], c_letters[chosen])
    # keep the edges found for the chosen candidates, renumbered
    renumber = np.full(cand.shape[0], -1, dtype=np.int64)
    renumber[chosen] = new
    keep = renumber[found[0] - W] >= 0
    src = renumber[found[0][keep] - W]
    b.add_edges((src, found[1][keep]) + tuple(part[keep] for part in found[2:]))
    # the other pairs with the new waypoints: new -> (everything but gc_idx), old -> new
    others = np.setdiff1d(np.arange(new[0]), gc_idx)
    si, ti = pairs_between(new, np.concatenate([others, new]))
    b.add_edges(b.search(si, ti))
    b.add_edges(b.search(*pairs_between(np.arange(new[0]), new)))
    return int(chosen.size)

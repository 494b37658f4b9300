"""Edge search of the waypoint roadmap: nominal paths with well-posed tubes (section 3.2).

An edge ``x_w -> x_w'`` is a nominal path ``z_{k+1} = A z_k + B v_k + c`` of ``n_s`` steps whose
inputs lie in ``U`` shrunk by ``K E_{rho_k}(0)`` and whose tubes ``E_{rho_k}(z_k)`` lie in ``X``
with one letter; pairs are tried by a bounding-box test, the least-norm path, a block-diagonal
LP (HiGHS) and a QP (SLSQP).  Derivation: ``docs/theory/waypoints.md``, section 5.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..errors import SolverError
from ..model.geometry import axis_reach
from ._wp_geometry import (
    GEOMETRY_TOLERANCE,
    RegionGeometry,
    letters_from_geometries,
    region_geometries,
    shrunk_input_box,
)

#: Relative residual of ``Gamma v = rhs`` below which a pair counts as reachable (a filter only;
#: accepted paths are polished and must end within the roadmap's endpoint slack).
ENDPOINT_TOLERANCE = 1e-7
#: Relative margin by which the LP/QP bounds are tightened, so that polishing the endpoint
#: (a correction of the order of the solver tolerance) keeps the true bounds.
SOLVER_MARGIN = 1e-5
#: Pairs handled per vectorised block (bounds the memory of the pair arrays).
PAIR_BLOCK = 20_000
#: Pairs per block-diagonal LP.
LP_CHUNK = 256


@dataclass
class EdgeProblem:
    """Everything the pair search needs, precomputed once per roadmap."""

    A_pows: np.ndarray  # (steps+1, n, n): A^k
    G: np.ndarray  # (steps+1, n, steps*m): z_k = A^k x + G[k] v + drift[k]
    drift: np.ndarray  # (steps+1, n): c_k = sum_{j<k} A^j c
    gamma_pinv: np.ndarray  # (steps*m, n)
    v_lower: np.ndarray  # (steps*m,)
    v_upper: np.ndarray
    x_lower: np.ndarray  # (steps-1, n): tube centres z_1..z_{steps-1} must lie in [x_lower, x_upper]
    x_upper: np.ndarray
    lp_bounds: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # v_lower, v_upper, x_lower, x_upper tightened
    Dw_root: np.ndarray  # L with ||e||_Dw = ||L^T e||
    end_tolerance: float  # Dw-norm distance an edge may miss its target by
    radii: np.ndarray  # (steps+1,) tube radii rho_0..rho_steps
    geoms: tuple[RegionGeometry, ...]
    C: np.ndarray
    steps: int
    m: int
    qp_fallback: bool
    counters: dict[str, int] = field(default_factory=lambda: {"pairs": 0, "least_norm": 0, "lp": 0, "qp": 0})

    @property
    def gamma(self) -> np.ndarray:
        return self.G[self.steps]


@dataclass(frozen=True, eq=False)
class EdgeTubes:
    """The tubes of the roadmap's edges: their shape, the tracking gain, the radii and the endpoint slack.

    Attributes
    ----------
    Dw : ndarray, shape (n, n)
        Shape of the ellipsoids.
    K : ndarray, shape (m, n)
        Tracking gain.
    radii : array_like, shape (steps + 1,)
        Tube radii ``rho_0 .. rho_steps``.
    steps : int
        ``n_s``, steps per edge.
    end_tolerance : float
        Dw-norm distance an edge may miss its target by.
    """

    Dw: np.ndarray
    K: np.ndarray
    radii: np.ndarray
    steps: int
    end_tolerance: float


def edge_problem(system, regions, tubes: EdgeTubes, qp_fallback, *, geoms=None) -> EdgeProblem | None:
    """The edge problem, or ``None`` when some shrunk input box is empty (no edge exists).

    ``geoms``: the ``region_geometries(regions, system.C, tubes.Dw)`` when the caller has them."""
    n, m = system.n, system.m
    Dw, K, steps = tubes.Dw, tubes.K, tubes.steps
    radii = np.asarray(tubes.radii, dtype=float)
    shrunk = [shrunk_input_box(system.inputs, K, float(radii[k]), Dw) for k in range(steps)]
    boxes = [b for b in shrunk if b is not None]
    if len(boxes) < len(shrunk):
        return None
    A_pows = np.stack([np.linalg.matrix_power(system.A, k) for k in range(steps + 1)])
    G = np.zeros((steps + 1, n, steps * m))
    drift = np.zeros((steps + 1, n))
    for k in range(1, steps + 1):
        drift[k] = system.A @ drift[k - 1] + system.offset
        for j in range(k):
            G[k, :, j * m : (j + 1) * m] = A_pows[k - 1 - j] @ system.B
    reach = np.array([axis_reach(radii[k], Dw) + GEOMETRY_TOLERANCE for k in range(1, steps)]).reshape(-1, n)
    v_lower = np.concatenate([b.lower for b in boxes])
    v_upper = np.concatenate([b.upper for b in boxes])
    x_lower, x_upper = system.states.lower + reach, system.states.upper - reach
    dv = SOLVER_MARGIN * (1.0 + (v_upper - v_lower))
    dx = SOLVER_MARGIN * (1.0 + (system.states.upper - system.states.lower))
    lp_bounds = (v_lower + dv, np.maximum(v_lower + dv, v_upper - dv), x_lower + dx, x_upper - dx)
    return EdgeProblem(
        A_pows=A_pows,
        G=G,
        drift=drift,
        gamma_pinv=np.linalg.pinv(G[steps]),
        v_lower=v_lower,
        v_upper=v_upper,
        x_lower=x_lower,
        x_upper=x_upper,
        lp_bounds=lp_bounds,
        Dw_root=np.linalg.cholesky(Dw),
        end_tolerance=float(tubes.end_tolerance),
        radii=radii,
        geoms=region_geometries(regions, system.C, Dw) if geoms is None else geoms,
        C=np.asarray(system.C, float),
        steps=steps,
        m=m,
        qp_fallback=qp_fallback,
    )


def reach_box(prob: EdgeProblem) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half-widths of the bounding box of ``Gamma V`` (the rhs of reachable pairs)."""
    centre = 0.5 * (prob.v_lower + prob.v_upper)
    half = 0.5 * (prob.v_upper - prob.v_lower)
    return prob.gamma @ centre, np.abs(prob.gamma) @ half


def _rhs(prob: EdgeProblem, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    return x1 - x0 @ prob.A_pows[-1].T - prob.drift[-1]


def _passes_zonotope_box_test(prob: EdgeProblem, rhs: np.ndarray) -> np.ndarray:
    """Necessary condition: ``rhs`` in the bounding box of ``Gamma [v_lower, v_upper]``."""
    centre, reach_half = reach_box(prob)
    gap = np.abs(rhs - centre)
    return np.all(gap <= reach_half + 1e-9 * (1.0 + np.abs(rhs)), axis=-1)


def nominal_states(prob: EdgeProblem, x0: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``z_k`` for k = 0..steps; x0 (P, n), v (P, steps*m) -> (P, steps+1, n)."""
    return (np.einsum("kij,pj->pki", prob.A_pows, x0) + np.einsum("kij,pj->pki", prob.G, v)
            + prob.drift[None])


def _linear_constraints_hold(prob: EdgeProblem, v: np.ndarray, z: np.ndarray) -> np.ndarray:
    inputs_ok = np.all((v >= prob.v_lower) & (v <= prob.v_upper), axis=-1)
    mid = z[:, 1:-1]
    tubes_in_x = np.all((mid >= prob.x_lower) & (mid <= prob.x_upper), axis=(-1, -2))
    return inputs_ok & tubes_in_x


def _tube_letters(prob: EdgeProblem, z: np.ndarray, target_letters: np.ndarray):
    """Letters of ``E(z_1..z_steps)`` (P, steps) and whether all intermediate tubes are one-letter."""
    mid_letters, mid_ok = letters_from_geometries(z[:, 1:-1], prob.geoms, prob.C, prob.radii[1:-1])
    letters = np.concatenate([mid_letters, target_letters[:, None]], axis=1)
    return letters, np.all(mid_ok, axis=1)


def _lp_data(prob: EdgeProblem, x0: np.ndarray, rhs: np.ndarray):
    """One pair's *elastic* LP, the same matrices for every pair.

    Variables ``[v, t, s_plus, s_minus, s_tube]``: ``|v| <= t``, ``Gamma v + s_plus - s_minus =
    rhs``, the tube-in-X rows relaxed by ``s_tube >= 0``; cost ``sum t + M sum s``.  The LP is
    always feasible, so one block-diagonal LP per chunk decides every pair of the chunk: a pair
    is feasible (up to ``M``) where the slacks vanish, and :func:`_check_candidates` verifies
    every accepted path exactly.  ``x0 (P, n)``, ``rhs (P, n)`` give ``b_ub (P, rows)`` and
    ``b_eq (P, n)``."""
    nv = prob.v_lower.shape[0]
    n = prob.gamma.shape[0]
    n_tube = 2 * n * (prob.steps - 1)
    v_lo, v_hi, x_lo, x_hi = prob.lp_bounds
    eye = np.eye(nv)
    zeros = lambda r, c: np.zeros((r, c))  # noqa: E731
    rows = [np.hstack([eye, -eye, zeros(nv, 2 * n + n_tube)]),
            np.hstack([-eye, -eye, zeros(nv, 2 * n + n_tube)])]
    b_ub = [np.zeros((x0.shape[0], nv)), np.zeros((x0.shape[0], nv))]
    tube_rows = []
    for k in range(1, prob.steps):
        free = x0 @ prob.A_pows[k].T + prob.drift[k]
        tube_rows += [prob.G[k], -prob.G[k]]
        b_ub += [x_hi[k - 1] - free, free - x_lo[k - 1]]
    if tube_rows:
        T = np.vstack(tube_rows)
        rows.append(np.hstack([T, zeros(n_tube, nv + 2 * n), -np.eye(n_tube)]))
    A_eq = np.hstack([prob.gamma, zeros(n, nv), np.eye(n), -np.eye(n), zeros(n, n_tube)])
    big = 1e4 * (1.0 + float(np.abs(prob.gamma_pinv).sum()))
    cost = np.concatenate([np.zeros(nv), np.ones(nv), np.full(2 * n + n_tube, big)])
    lower = np.concatenate([v_lo, np.zeros(nv + 2 * n + n_tube)])
    upper = np.concatenate([v_hi, np.full(nv + 2 * n + n_tube, np.inf)])
    return cost, np.vstack(rows), np.hstack(b_ub), A_eq, rhs, lower, upper


def _run_linprog(cost, A_ub, b_ub, A_eq, b_eq, lower, upper):
    from scipy.optimize import linprog  # lazy: scipy.optimize, ~55 ms of every start-up (docs/architecture.md)

    return linprog(
        cost, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq,
        bounds=np.column_stack([lower, upper]), method="highs",
    )


def _solve_lp_batch(prob: EdgeProblem, x0: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """The pairs' elastic LPs solved together as block-diagonal LPs of ``LP_CHUNK`` pairs (the
    objective separates, so the blocks of an optimum are optima of the pairs).  Returns
    ``v (P, nv)``, NaN rows where a slack stays positive (no path found)."""
    nv = prob.v_lower.shape[0]
    out = np.full((x0.shape[0], nv), np.nan)
    cost, A_ub, b_ub, A_eq, b_eq, lower, upper = _lp_data(prob, x0, rhs)
    A_ub, A_eq = sp.csr_matrix(A_ub), sp.csr_matrix(A_eq)
    width = cost.shape[0]
    for lo in range(0, x0.shape[0], LP_CHUNK):
        sl = slice(lo, min(lo + LP_CHUNK, x0.shape[0]))
        P = sl.stop - sl.start
        eye = sp.identity(P, format="csr")
        prob.counters["lp"] += 1
        res = _run_linprog(
            np.tile(cost, P), sp.kron(eye, A_ub, format="csr"), b_ub[sl].ravel(),
            sp.kron(eye, A_eq, format="csr"), b_eq[sl].ravel(), np.tile(lower, P), np.tile(upper, P),
        )
        if res.status != 0:
            raise SolverError(f"edge LP (elastic, always feasible) failed with status {res.status}: {res.message}")
        sol = res.x.reshape(P, width)
        slack = np.max(np.abs(sol[:, 2 * nv:]), axis=1, initial=0.0)
        feasible = slack <= 1e-9 * (1.0 + np.max(np.abs(rhs[sl]), axis=1))
        out[np.arange(sl.start, sl.stop)[feasible]] = np.clip(sol[feasible, :nv], *prob.lp_bounds[:2])
    return out


def _solve_qp(prob: EdgeProblem, x0: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """Bounded minimum-energy path: ``min ||v||^2`` with ``Gamma v = rhs``, ``v`` in its box and the
    tube centres in theirs (SLSQP from the clipped least-norm path; a candidate only, checked
    exactly by :func:`_check_candidates`).  ``None`` when the solver does not succeed."""
    from scipy.optimize import minimize  # lazy: scipy.optimize, ~55 ms of every start-up (docs/architecture.md)

    v_lo, v_hi, x_lo, x_hi = prob.lp_bounds
    constraints = [{"type": "eq", "fun": lambda v: prob.gamma @ v - rhs, "jac": lambda v: prob.gamma}]
    if prob.steps > 1:
        rows = np.vstack([prob.G[k] for k in range(1, prob.steps)])
        free = np.concatenate([prob.A_pows[k] @ x0 + prob.drift[k] for k in range(1, prob.steps)])
        lower, upper = np.ravel(x_lo) - free, np.ravel(x_hi) - free
        has_lo, has_hi = np.isfinite(lower), np.isfinite(upper)
        jac = np.vstack([rows[has_lo], -rows[has_hi]])
        constraints.append({"type": "ineq", "jac": lambda v: jac,
                            "fun": lambda v: np.concatenate([(rows @ v - lower)[has_lo], (upper - rows @ v)[has_hi]])})
    start = np.clip(rhs @ prob.gamma_pinv.T, v_lo, v_hi)
    prob.counters["qp"] += 1
    res = minimize(lambda v: v @ v, start, jac=lambda v: 2.0 * v, bounds=list(zip(v_lo, v_hi, strict=True)),
                   constraints=constraints, method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
    return np.clip(res.x, v_lo, v_hi) if res.success else None


def _check_candidates(prob, x0, x1, rhs, target_letters, v):
    """Which candidate inputs ``v (P, nv)`` (NaN rows: none) give edges; their states, letters.

    Each candidate is first polished, ``v += Gamma^+ (rhs - Gamma v)`` (the solvers' endpoint
    residual, of the order of their tolerance, removed); then the endpoint must lie within
    ``end_tolerance`` of the target in the Dw-norm and every bound must hold exactly."""
    have = np.all(np.isfinite(v), axis=1)
    v = np.where(have[:, None], v, 0.0)
    v = v + (rhs - v @ prob.gamma.T) @ prob.gamma_pinv.T
    z = nominal_states(prob, x0, v)
    miss = np.linalg.norm((z[:, -1] - x1) @ prob.Dw_root, axis=1)
    linear_ok = have & (miss <= prob.end_tolerance) & _linear_constraints_hold(prob, v, z)
    letters, tubes_ok = _tube_letters(prob, z, target_letters)
    return linear_ok & tubes_ok, linear_ok, v, z, letters


def _take(result, rows, accepted, v, z, letters):
    """Store the accepted candidates of ``result`` (for pairs ``rows``) in place."""
    ok, _, v_new, z_new, letters_new = result
    hit = rows[ok]
    accepted[hit] = True
    v[hit], z[hit], letters[hit] = v_new[ok], z_new[ok], letters_new[ok]


def _find_edges_block(prob: EdgeProblem, points, point_letters, si, ti):
    rhs = _rhs(prob, points[si], points[ti])
    keep = np.flatnonzero(_passes_zonotope_box_test(prob, rhs))
    least_norm = rhs[keep] @ prob.gamma_pinv.T
    residual = np.linalg.norm(least_norm @ prob.gamma.T - rhs[keep], axis=1)
    reachable = residual <= ENDPOINT_TOLERANCE * (1.0 + np.linalg.norm(points[ti[keep]], axis=1))
    keep = keep[reachable]  # Gamma v = rhs is solvable (else no path at all)
    si, ti, rhs, least_norm = si[keep], ti[keep], rhs[keep], least_norm[reachable]
    x0, x1, tl = points[si], points[ti], point_letters[ti]
    prob.counters["least_norm"] += int(si.size)

    accepted, linear_ok, v, z, letters = _check_candidates(prob, x0, x1, rhs, tl, least_norm)
    todo = np.flatnonzero(~accepted)
    if todo.size:
        res = _check_candidates(prob, x0[todo], x1[todo], rhs[todo], tl[todo],
                                _solve_lp_batch(prob, x0[todo], rhs[todo]))
        _take(res, todo, accepted, v, z, letters)
    todo = np.flatnonzero(~accepted & ~linear_ok) if prob.qp_fallback else np.zeros(0, int)
    if todo.size:
        v_qp = np.full((todo.size, v.shape[1]), np.nan)
        for i, p in enumerate(todo):
            sol = _solve_qp(prob, x0[p], rhs[p])
            if sol is not None:
                v_qp[i] = sol
        _take(_check_candidates(prob, x0[todo], x1[todo], rhs[todo], tl[todo], v_qp), todo, accepted, v, z, letters)
    return si[accepted], ti[accepted], v[accepted], z[accepted], letters[accepted]


def find_edges(prob: EdgeProblem, points, point_letters, si, ti):
    """Edges for the pairs ``(si[p], ti[p])`` (index arrays into ``points``), in blocks.

    Returns ``(source, target, inputs (E, steps*m), states (E, steps+1, n), letters (E, steps))``.
    """
    si = np.asarray(si, dtype=np.int64).ravel()
    ti = np.asarray(ti, dtype=np.int64).ravel()
    prob.counters["pairs"] += int(si.size)
    parts = [
        _find_edges_block(prob, points, point_letters, si[lo:lo + PAIR_BLOCK], ti[lo:lo + PAIR_BLOCK])
        for lo in range(0, si.size, PAIR_BLOCK)
    ]
    if not parts:
        n = points.shape[1]
        nv = prob.v_lower.shape[0]
        return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, nv)),
                np.zeros((0, prob.steps + 1, n)), np.zeros((0, prob.steps), np.int64))
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(5))


def pairs_between(sources: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All pairs ``sources x targets`` as two flat index arrays."""
    si, ti = np.meshgrid(np.asarray(sources, np.int64), np.asarray(targets, np.int64), indexing="ij")
    return si.ravel(), ti.ravel()

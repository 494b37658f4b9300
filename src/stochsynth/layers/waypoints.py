"""The discretization-free waypoint layer: a roadmap of tubes (section 3.2, Alg. 1).

A *waypoint* ``x_w`` carries the ellipsoid (eq:epsSet)

    E(x_w) = {x : (x - x_w)^T Dw (x - x_w) <= eps_w^2}.

With the tracking interface ``u = v + K (x - z)`` the deviation ``x - z`` from a nominal state
``z`` stays in ``E(0)`` for one more step with probability at least ``1 - delta_w`` (this is what
``eps_w`` is computed for, Appendix B; ``stochsynth.similarity.waypoint_precision``).  An *edge*
``x_w -> x_w'`` is a nominal path of ``n_s = steps`` steps ``z+ = A z + B v`` from ``z_0 = x_w``
to ``z_{n_s} = x_w'`` whose inputs ``v`` lie in ``U`` shrunk by ``K E(0)`` (so that the tracking
input stays in ``U`` for every state of the tube) and whose tubes ``E(z_k)`` lie in ``X`` and
carry one letter each.  The DFA run along an edge is then fixed (the letters of
``z_1, ..., z_{n_s}``), and the edge is followed with probability at least
``(1 - delta_w)**n_s`` (the noise is i.i.d., the per-step bound holds for every state of a tube).

Well-posedness of a tube (one letter)
-------------------------------------
For every region ``{y : H y <= h}`` (boxes are turned into their ``2 d`` face half-spaces) and
``y = C x``, the image ``C E(c)`` is

* *inside* iff ``H_i C c + eps ||Dw^{-1/2} C^T H_i^T|| <= h_i`` for every row (exact: the left
  side is the support function of ``C E(c)`` along ``H_i``);
* *disjoint* if some row separates, ``H_i C c - eps ||Dw^{-1/2} C^T H_i^T|| > h_i``.  This is a
  sound sufficient condition; for a box it only tries the face normals, so an ellipsoid near a
  corner of a box may be declared "not provably disjoint" although it is.  When the image
  ellipsoid is a Euclidean ball (``C Dw^{-1} C^T = s I``) and the region is a box the exact
  test ``dist(C c, box) > eps sqrt(s)`` is used instead.

A tube carries one letter iff, for every region, it is inside or provably disjoint.  All tests
keep a margin of ``GEOMETRY_TOLERANCE`` on the safe side.

Edge search
-----------
For a pair ``(x_w, x_w')`` the reachability equation is ``Gamma v = x_w' - A^{n_s} x_w`` with
``Gamma = [A^{n_s-1} B, ..., B]``.  Pairs are processed in this order (vectorised over pairs
where possible):

1. a cheap necessary test: ``x_w' - A^{n_s} x_w`` must lie in the bounding box of the zonotope
   ``Gamma V^{n_s}`` (``V`` the shrunk input box);
2. the least-norm (minimum-energy) solution ``v = Gamma^+ r`` in closed form, exact reachability
   checked by its residual; if it satisfies the input bounds and keeps the intermediate tubes in
   ``X``, its tubes are checked for one letter;
3. otherwise a linear programme (``scipy.optimize.linprog``, HiGHS) with the input bounds and the
   tube-in-``X`` constraints (both linear in ``v``), minimising ``sum |v|``; the pairs' LPs are
   stacked into block-diagonal LPs of 256 pairs (the objective separates), a chunk that is
   infeasible as a whole is re-solved pair by pair;
4. if the least-norm solution violated a linear constraint and the LP solution's tubes are not
   well-posed, the bounded minimum-energy QP (cvxpy + Clarabel, one parametrised problem) is
   tried as a third candidate (``qp_fallback=True``).

The letter constraints are not convex, so the search is a heuristic: a rejected pair may still
have a well-posed path.  This costs completeness only, never soundness.

Resampling (Alg. 1): every round draws ``samples`` candidate points uniformly in ``X`` (the
paper's "initial waypoints"; candidates that are not well-posed are dropped), adds them and the
new edges, and stops when the graph is strongly connected or after ``max_rounds`` rounds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from ..errors import InvalidValueError, ShapeError, SolverError, SpecificationError, require_finite
from ..model.regions import BoxRegion, RegionSet
from ..model.system import Box, LinearStochasticSystem, as_matrix, as_positive_definite
from ..model.system import readonly_array as _readonly

__all__ = [
    "GEOMETRY_TOLERANCE",
    "WaypointEdges",
    "WaypointRoadmap",
    "build_roadmap",
    "ellipsoid_in_box",
    "ellipsoid_letters",
    "shrunk_input_box",
]

#: Safety margin (absolute) of every geometric containment / disjointness test.
GEOMETRY_TOLERANCE = 1e-9
#: A nominal path must end within this distance of the target waypoint.
ENDPOINT_TOLERANCE = 1e-7


# ----------------------------------------------------------------------------------------------
# Geometry of ellipsoids
# ----------------------------------------------------------------------------------------------


def _check_shape_matrix(Dw, n: int) -> np.ndarray:
    return _readonly(np.eye(n)) if Dw is None else as_positive_definite("Dw", Dw, n)


def _support_radius(directions: np.ndarray, Dw_inv: np.ndarray, eps: float) -> np.ndarray:
    """``eps ||Dw^{-1/2} a||`` for each row ``a`` of ``directions`` (support of ``E(0)``)."""
    quad = np.einsum("ij,jk,ik->i", directions, Dw_inv, directions)
    return eps * np.sqrt(np.maximum(quad, 0.0))


def ellipsoid_in_box(centers, eps: float, Dw: np.ndarray, box: Box) -> np.ndarray:
    """Whether each ellipsoid ``{x : (x - c)^T Dw (x - c) <= eps^2}`` lies in ``box`` (exact).

    Parameters
    ----------
    centers : array_like, shape (..., n)
    eps : float
    Dw : ndarray, shape (n, n), symmetric positive definite
    box : Box

    Returns
    -------
    ndarray of bool, shape (...)
    """
    c = np.asarray(centers, dtype=float)
    half = eps * np.sqrt(np.diag(np.linalg.inv(Dw)))
    return np.all(
        (c - half >= box.lower + GEOMETRY_TOLERANCE) & (c + half <= box.upper - GEOMETRY_TOLERANCE),
        axis=-1,
    )


def shrunk_input_box(inputs: Box, K: np.ndarray, eps: float, Dw: np.ndarray) -> Box | None:
    """``U`` shrunk by ``K E(0)`` per input axis: ``v`` in it gives ``v + K d`` in ``U`` for all
    ``d`` in ``E(0)``.  ``None`` when the shrunk box is empty."""
    margin = _support_radius(K, np.linalg.inv(Dw), eps)  # support of K E along each axis
    lower, upper = inputs.lower + margin, inputs.upper - margin
    if np.any(lower > upper):
        return None
    return Box(lower, upper, name="shrunk inputs")


@dataclass(frozen=True)
class _RegionGeometry:
    """Half-space form of one region together with its support radii in state coordinates."""

    slope: np.ndarray  # H C, shape (rows, n)
    offset: np.ndarray  # h, shape (rows,)
    radius: np.ndarray  # eps ||Dw^{-1/2} C^T H_i^T||, shape (rows,)
    exact_box: BoxRegion | None  # region for the exact ball/box distance test
    ball_radius: float  # eps sqrt(s) when C Dw^{-1} C^T = s I


def _region_geometries(regions: RegionSet, C: np.ndarray, eps: float, Dw: np.ndarray):
    Dw_inv = np.linalg.inv(Dw)
    out_shape = C @ Dw_inv @ C.T
    s = float(np.mean(np.diag(out_shape)))
    isotropic = np.allclose(out_shape, s * np.eye(C.shape[0]), rtol=1e-12, atol=1e-14)
    geoms = []
    for region in regions:
        if region.dim != C.shape[0]:
            raise ShapeError(
                f"region {region.name!r} has dimension {region.dim}, but the output y = C x has "
                f"dimension {C.shape[0]}"
            )
        poly = region.as_polytope() if isinstance(region, BoxRegion) else region
        slope = poly.H @ C
        geoms.append(
            _RegionGeometry(
                slope=slope,
                offset=np.asarray(poly.h, float),
                radius=_support_radius(slope, Dw_inv, eps),
                exact_box=region if (isotropic and isinstance(region, BoxRegion)) else None,
                ball_radius=eps * np.sqrt(s) if isotropic else np.nan,
            )
        )
    return geoms


def _letters_from_geometries(centers: np.ndarray, geoms, C: np.ndarray):
    c = np.asarray(centers, dtype=float)
    letters = np.zeros(c.shape[:-1], dtype=np.int64)
    well_posed = np.ones(c.shape[:-1], dtype=bool)
    for bit, g in enumerate(geoms):
        slack = c @ g.slope.T - g.offset  # <= 0 inside each half-space
        inside = np.all(slack + g.radius <= -GEOMETRY_TOLERANCE, axis=-1)
        if g.exact_box is not None:
            disjoint = g.exact_box.distance(c @ C.T) > g.ball_radius + GEOMETRY_TOLERANCE
        else:
            disjoint = np.any(slack - g.radius > GEOMETRY_TOLERANCE, axis=-1)
        letters |= inside.astype(np.int64) << bit
        well_posed &= inside | disjoint
    return letters, well_posed


def ellipsoid_letters(centers, eps: float, Dw, C, regions: RegionSet):
    """Letter of each ellipsoid ``E(c)`` and whether it carries one letter (module docstring).

    Parameters
    ----------
    centers : array_like, shape (..., n)
    eps : float
    Dw : array_like, shape (n, n)
    C : array_like, shape (p, n)
        Output matrix; the regions live in ``y = C x``.
    regions : RegionSet

    Returns
    -------
    letters : ndarray of int64, shape (...)
        Bit ``i`` set iff the ellipsoid's image lies in region ``i`` (meaningful where
        ``well_posed``).
    well_posed : ndarray of bool, shape (...)
        Every region contains the image or is provably disjoint from it.
    """
    C = as_matrix("C", C)
    Dw = _check_shape_matrix(Dw, C.shape[1])
    return _letters_from_geometries(centers, _region_geometries(regions, C, eps, Dw), C)


# ----------------------------------------------------------------------------------------------
# Data types
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class WaypointEdges:
    """Edges of a roadmap, sorted by ``(source, target)``.

    Attributes
    ----------
    source, target : ndarray of int, shape (E,)
    inputs : ndarray, shape (E, steps, m)
        Nominal inputs ``v_0, ..., v_{n_s-1}``.
    states : ndarray, shape (E, steps + 1, n)
        Nominal states ``z_0 = x_w, ..., z_{n_s}`` (``z_{n_s}`` within ``ENDPOINT_TOLERANCE`` of
        the target waypoint).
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


@dataclass(frozen=True, eq=False)
class WaypointRoadmap:
    """The waypoint model eq:MPRM built by :func:`build_roadmap`.

    Attributes
    ----------
    points : ndarray, shape (W, n)
        Waypoints (extra waypoints first, then accepted samples in drawing order).
    eps_w : float
    Dw : ndarray, shape (n, n)
    K : ndarray, shape (m, n)
        Tracking gain of ``u = v + K (x - z)``.
    steps : int
        ``n_s``, steps per edge.
    delta_w : float
        Per-step probability of leaving the tube.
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
    """

    points: np.ndarray
    eps_w: float
    Dw: np.ndarray
    K: np.ndarray
    steps: int
    delta_w: float
    letters: np.ndarray
    atoms: tuple
    edges: WaypointEdges
    graph: nx.DiGraph = field(repr=False)
    rounds: int
    strongly_connected: bool
    n_components: int
    n_candidates: int

    @property
    def n_waypoints(self) -> int:
        return int(self.points.shape[0])

    @property
    def edge_probability(self) -> float:
        """``(1 - delta_w)**steps``: lower bound on following one edge inside its tube."""
        return float((1.0 - self.delta_w) ** self.steps)

    def contains(self, x) -> np.ndarray:
        """Bool array ``(..., W)``: whether ``x`` (last axis = coordinates) lies in ``E(x_w)``."""
        x = np.asarray(x, dtype=float)
        n = self.points.shape[1]
        if x.ndim == 0 or x.shape[-1] != n:
            raise ShapeError(f"points for the roadmap must have last dimension {n}, got shape {x.shape}")
        d = x[..., None, :] - self.points
        return np.einsum("...wi,ij,...wj->...w", d, self.Dw, d) <= self.eps_w**2

    def __repr__(self):
        return (
            f"WaypointRoadmap(W={self.n_waypoints}, edges={len(self.edges)}, steps={self.steps}, "
            f"eps_w={self.eps_w:.6g}, rounds={self.rounds}, "
            f"strongly_connected={self.strongly_connected}, n_components={self.n_components})"
        )


# ----------------------------------------------------------------------------------------------
# Edge search
# ----------------------------------------------------------------------------------------------


@dataclass
class _EdgeProblem:
    """Everything the pair search needs, precomputed once per roadmap."""

    A_pows: np.ndarray  # (steps+1, n, n): A^k
    G: np.ndarray  # (steps+1, n, steps*m): z_k = A^k x + G[k] v
    gamma_pinv: np.ndarray  # (steps*m, n)
    v_lower: np.ndarray  # (steps*m,)
    v_upper: np.ndarray
    x_lower: np.ndarray  # tube centres must lie in [x_lower, x_upper]
    x_upper: np.ndarray
    geoms: list
    C: np.ndarray
    steps: int
    m: int
    qp_fallback: bool
    _qp: object = None

    @property
    def gamma(self) -> np.ndarray:
        return self.G[self.steps]


def _edge_problem(system, regions, Dw, K, eps_w, steps, vbox, qp_fallback) -> _EdgeProblem:
    n, m = system.n, system.m
    A_pows = np.stack([np.linalg.matrix_power(system.A, k) for k in range(steps + 1)])
    G = np.zeros((steps + 1, n, steps * m))
    for k in range(1, steps + 1):
        for j in range(k):
            G[k, :, j * m : (j + 1) * m] = A_pows[k - 1 - j] @ system.B
    half = eps_w * np.sqrt(np.diag(np.linalg.inv(Dw))) + GEOMETRY_TOLERANCE
    return _EdgeProblem(
        A_pows=A_pows,
        G=G,
        gamma_pinv=np.linalg.pinv(G[steps]),
        v_lower=np.tile(vbox.lower, steps),
        v_upper=np.tile(vbox.upper, steps),
        x_lower=system.states.lower + half,
        x_upper=system.states.upper - half,
        geoms=_region_geometries(regions, system.C, eps_w, Dw),
        C=system.C,
        steps=steps,
        m=m,
        qp_fallback=qp_fallback,
    )


def _passes_zonotope_box_test(prob: _EdgeProblem, rhs: np.ndarray) -> np.ndarray:
    """Necessary condition: ``rhs`` in the bounding box of ``Gamma [v_lower, v_upper]``."""
    centre = 0.5 * (prob.v_lower + prob.v_upper)
    half = 0.5 * (prob.v_upper - prob.v_lower)
    reach_half = np.abs(prob.gamma) @ half
    gap = np.abs(rhs - prob.gamma @ centre)
    return np.all(gap <= reach_half + 1e-9 * (1.0 + np.abs(rhs)), axis=-1)


def _nominal_states(prob: _EdgeProblem, x0: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``z_k`` for k = 0..steps; x0 (P, n), v (P, steps*m) -> (P, steps+1, n)."""
    return np.einsum("kij,pj->pki", prob.A_pows, x0) + np.einsum("kij,pj->pki", prob.G, v)


def _linear_constraints_hold(prob: _EdgeProblem, v: np.ndarray, z: np.ndarray) -> np.ndarray:
    inputs_ok = np.all((v >= prob.v_lower - 1e-12) & (v <= prob.v_upper + 1e-12), axis=-1)
    mid = z[:, 1:-1]
    tubes_in_x = np.all((mid >= prob.x_lower) & (mid <= prob.x_upper), axis=(-1, -2))
    return inputs_ok & tubes_in_x


def _tube_letters(prob: _EdgeProblem, z: np.ndarray, target_letters: np.ndarray):
    """Letters of ``E(z_1..z_steps)`` (P, steps) and whether all intermediate tubes are one-letter."""
    mid_letters, mid_ok = _letters_from_geometries(z[:, 1:-1], prob.geoms, prob.C)
    letters = np.concatenate([mid_letters, target_letters[:, None]], axis=1)
    return letters, np.all(mid_ok, axis=1)


def _lp_data(prob: _EdgeProblem, x0: np.ndarray, rhs: np.ndarray):
    """One pair's LP in the variables ``[v, t]`` (``|v| <= t``), minimising ``sum t``.

    The matrices do not depend on the pair; ``x0 (P, n)``, ``rhs (P, n)`` give the right-hand
    sides ``b_ub (P, rows)`` and ``b_eq (P, n)``."""
    nv = prob.v_lower.shape[0]
    eye = np.eye(nv)
    rows = [np.hstack([eye, -eye]), np.hstack([-eye, -eye])]
    b_ub = [np.zeros((x0.shape[0], nv)), np.zeros((x0.shape[0], nv))]
    for k in range(1, prob.steps):
        Gk = np.hstack([prob.G[k], np.zeros_like(prob.G[k])])
        free = x0 @ prob.A_pows[k].T
        rows += [Gk, -Gk]
        b_ub += [prob.x_upper - free, free - prob.x_lower]
    A_eq = np.hstack([prob.gamma, np.zeros_like(prob.gamma)])
    cost = np.concatenate([np.zeros(nv), np.ones(nv)])
    lower = np.concatenate([prob.v_lower, np.zeros(nv)])
    upper = np.concatenate([prob.v_upper, np.full(nv, np.inf)])
    return cost, np.vstack(rows), np.hstack(b_ub), A_eq, rhs, lower, upper


def _run_linprog(cost, A_ub, b_ub, A_eq, b_eq, lower, upper):
    from scipy.optimize import linprog

    return linprog(
        cost, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq,
        bounds=np.column_stack([lower, upper]), method="highs",
    )


def _solve_lp(prob: _EdgeProblem, x0: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """Feasible ``v`` minimising ``sum |v|`` under inputs bounds and tube-in-X constraints
    (one pair), or None when infeasible."""
    cost, A_ub, b_ub, A_eq, b_eq, lower, upper = _lp_data(prob, x0[None], rhs[None])
    res = _run_linprog(cost, A_ub, b_ub[0], A_eq, b_eq[0], lower, upper)
    if res.status == 2:  # infeasible
        return None
    if res.status != 0:
        raise SolverError(f"edge LP failed with status {res.status}: {res.message}")
    nv = prob.v_lower.shape[0]
    return np.clip(res.x[:nv], prob.v_lower, prob.v_upper)


def _solve_lp_batch(prob: _EdgeProblem, x0: np.ndarray, rhs: np.ndarray, *, chunk: int = 256):
    """The pairs' LPs solved together as block-diagonal LPs (the objective separates, so the
    blocks of an optimum are optima of the pairs).  A chunk that is infeasible as a whole is
    solved pair by pair.  Returns ``v (P, nv)`` with NaN rows for infeasible pairs."""
    import scipy.sparse as sp

    nv = prob.v_lower.shape[0]
    out = np.full((x0.shape[0], nv), np.nan)
    cost, A_ub, b_ub, A_eq, b_eq, lower, upper = _lp_data(prob, x0, rhs)
    for lo in range(0, x0.shape[0], chunk):
        sl = slice(lo, min(lo + chunk, x0.shape[0]))
        P = sl.stop - sl.start
        eye = sp.identity(P, format="csr")
        res = _run_linprog(
            np.tile(cost, P), sp.kron(eye, A_ub, format="csr"), b_ub[sl].ravel(),
            sp.kron(eye, A_eq, format="csr"), b_eq[sl].ravel(), np.tile(lower, P), np.tile(upper, P),
        )
        if res.status == 0:
            v = res.x.reshape(P, 2 * nv)[:, :nv]
            out[sl] = np.clip(v, prob.v_lower, prob.v_upper)
            continue
        for p in range(sl.start, sl.stop):
            v = _solve_lp(prob, x0[p], rhs[p])
            if v is not None:
                out[p] = v
    return out


def _solve_qp(prob: _EdgeProblem, x0: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """Bounded minimum-energy path (one parametrised cvxpy problem, reused for every pair)."""
    import cvxpy as cp

    if prob._qp is None:
        nv = prob.v_lower.shape[0]
        v = cp.Variable(nv)
        target = cp.Parameter(rhs.shape[0])
        frees = [cp.Parameter(x0.shape[0]) for _ in range(1, prob.steps)]
        cons = [prob.gamma @ v == target, v >= prob.v_lower, v <= prob.v_upper]
        for k, free in zip(range(1, prob.steps), frees):
            zk = prob.G[k] @ v + free
            cons += [zk >= prob.x_lower, zk <= prob.x_upper]
        prob._qp = (cp.Problem(cp.Minimize(cp.sum_squares(v)), cons), v, target, frees)
    problem, v, target, frees = prob._qp
    target.value = rhs
    for k, free in zip(range(1, prob.steps), frees):
        free.value = prob.A_pows[k] @ x0
    try:
        problem.solve(solver="CLARABEL")
    except cp.error.SolverError as exc:
        raise SolverError(f"edge QP (Clarabel) failed: {exc}") from exc
    if problem.status not in ("optimal", "optimal_inaccurate") or v.value is None:
        return None
    return np.clip(np.asarray(v.value, float), prob.v_lower, prob.v_upper)


def _check_candidates(prob, x0, x1, target_letters, v):
    """Which candidate inputs ``v (P, nv)`` (NaN rows: none) give edges; their states, letters."""
    have = np.all(np.isfinite(v), axis=1)
    v = np.where(have[:, None], v, 0.0)
    z = _nominal_states(prob, x0, v)
    ends = np.linalg.norm(z[:, -1] - x1, axis=1) <= ENDPOINT_TOLERANCE * (1.0 + np.linalg.norm(x1, axis=1))
    linear_ok = have & ends & _linear_constraints_hold(prob, v, z)
    letters, tubes_ok = _tube_letters(prob, z, target_letters)
    return linear_ok & tubes_ok, linear_ok, v, z, letters


def _find_edges(prob: _EdgeProblem, points, point_letters, sources, targets):
    """Edges for all pairs in ``sources x targets`` (index arrays into ``points``)."""
    si, ti = np.meshgrid(sources, targets, indexing="ij")
    si, ti = si.ravel(), ti.ravel()
    rhs = points[ti] - points[si] @ prob.A_pows[-1].T
    keep = _passes_zonotope_box_test(prob, rhs)
    least_norm = rhs[keep] @ prob.gamma_pinv.T
    residual = np.linalg.norm(least_norm @ prob.gamma.T - rhs[keep], axis=1)
    reachable = residual <= ENDPOINT_TOLERANCE * (1.0 + np.linalg.norm(points[ti[keep]], axis=1))
    keep = np.flatnonzero(keep)[reachable]  # Gamma v = rhs is solvable (else no path at all)
    si, ti, rhs, least_norm = si[keep], ti[keep], rhs[keep], least_norm[reachable]
    x0, x1, tl = points[si], points[ti], point_letters[ti]

    # 1. least-norm paths
    accepted, linear_ok, v, z, letters = _check_candidates(prob, x0, x1, tl, least_norm)
    # 2. LP paths for the others
    todo = np.flatnonzero(~accepted)
    if todo.size:
        res = _check_candidates(prob, x0[todo], x1[todo], tl[todo], _solve_lp_batch(prob, x0[todo], rhs[todo]))
        _take(res, todo, accepted, v, z, letters)
    # 3. bounded minimum-energy QP where the least-norm path broke a linear constraint
    todo = np.flatnonzero(~accepted & ~linear_ok) if prob.qp_fallback else np.zeros(0, int)
    if todo.size:
        v_qp = np.full((todo.size, v.shape[1]), np.nan)
        for i, p in enumerate(todo):
            sol = _solve_qp(prob, x0[p], rhs[p])
            if sol is not None:
                v_qp[i] = sol
        _take(_check_candidates(prob, x0[todo], x1[todo], tl[todo], v_qp), todo, accepted, v, z, letters)
    return si[accepted], ti[accepted], v[accepted], z[accepted], letters[accepted]


def _take(result, rows, accepted, v, z, letters):
    """Store the accepted candidates of ``result`` (for pairs ``rows``) in place."""
    ok, _, v_new, z_new, letters_new = result
    hit = rows[ok]
    accepted[hit] = True
    v[hit], z[hit], letters[hit] = v_new[ok], z_new[ok], letters_new[ok]


# ----------------------------------------------------------------------------------------------
# Construction (Alg. 1)
# ----------------------------------------------------------------------------------------------


def _check_options(system, eps_w, K, samples, steps, delta_w, max_rounds):
    if not np.isfinite(eps_w) or eps_w <= 0:
        raise InvalidValueError(f"eps_w must be finite and > 0, got {eps_w!r}")
    if not (0.0 <= delta_w < 1.0):
        raise InvalidValueError(f"delta_w must lie in [0, 1), got {delta_w!r}")
    if int(steps) != steps or steps < 1:
        raise InvalidValueError(f"steps must be an integer >= 1, got {steps!r}")
    if int(samples) != samples or samples < 0:
        raise InvalidValueError(f"samples must be an integer >= 0, got {samples!r}")
    if int(max_rounds) != max_rounds or max_rounds < 1:
        raise InvalidValueError(f"max_rounds must be an integer >= 1, got {max_rounds!r}")
    return as_matrix("K", K, (system.m, system.n))


def _well_posed_points(points, eps_w, Dw, system, geoms):
    letters, one_letter = _letters_from_geometries(points, geoms, system.C)
    return letters, one_letter & ellipsoid_in_box(points, eps_w, Dw, system.states)


def _extra_points(extra_waypoints, system, eps_w, Dw, geoms):
    if extra_waypoints is None:
        return np.zeros((0, system.n)), np.zeros(0, dtype=np.int64)
    pts = np.array(extra_waypoints, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != system.n:
        raise ShapeError(f"extra_waypoints must have shape (k, {system.n}), got shape {pts.shape}")
    require_finite("extra_waypoints", pts)
    letters, ok = _well_posed_points(pts, eps_w, Dw, system, geoms)
    if not np.all(ok):
        i = int(np.flatnonzero(~ok)[0])
        raise InvalidValueError(
            f"extra waypoint {i} at {pts[i].tolist()} is not well-posed: its ellipsoid leaves the "
            "state space or does not carry one letter"
        )
    return pts, letters


def _build_graph(points, letters, source, target) -> nx.DiGraph:
    graph = nx.DiGraph()
    for w in range(points.shape[0]):
        graph.add_node(w, point=tuple(points[w]), letter=int(letters[w]))
    graph.add_edges_from((int(s), int(t), {"edge": e}) for e, (s, t) in enumerate(zip(source, target)))
    return graph


def build_roadmap(
    system: LinearStochasticSystem,
    regions: RegionSet,
    dfa=None,
    *,
    eps_w: float,
    K,
    samples: int,
    steps: int,
    delta_w: float,
    rng: np.random.Generator,
    Dw=None,
    max_rounds: int = 10,
    require_strongly_connected: bool = True,
    extra_waypoints=None,
    qp_fallback: bool = True,
) -> WaypointRoadmap:
    """Build the waypoint roadmap of Alg. 1.

    Parameters
    ----------
    system : LinearStochasticSystem
    regions : RegionSet
        Output regions (letters are bit masks over ``regions.atoms``).
    dfa : DFA, optional
        Only checked for a consistent atom order (``dfa.atoms == regions.atoms``); the edges do
        not depend on the specification.
    eps_w : float
        Ellipsoid size (``stochsynth.similarity.waypoint_precision``).
    K : array_like, shape (m, n)
        Tracking gain.
    samples : int
        Candidate points drawn uniformly in ``X`` per round (not-well-posed ones are dropped).
    steps : int
        ``n_s``, steps per edge.
    delta_w : float
        Per-step tube-leaving probability that ``eps_w`` was computed for.
    rng : numpy.random.Generator
    Dw : array_like, shape (n, n), optional
        Shape matrix of the ellipsoids; identity by default.
    max_rounds : int
        Bound on sampling rounds (the first included).
    require_strongly_connected : bool
        Resample (up to ``max_rounds``) until the graph is strongly connected; ``False`` does one
        round and only reports connectivity.
    extra_waypoints : array_like, shape (k, n), optional
        Waypoints placed by hand (added first; each must be well-posed).
    qp_fallback : bool
        Try the bounded minimum-energy QP when the LP path is not well-posed.

    Returns
    -------
    WaypointRoadmap
        Not being strongly connected after ``max_rounds`` is reported, not raised.

    Raises
    ------
    InvalidValueError
        Bad options, or a non-well-posed extra waypoint.
    SpecificationError
        ``dfa.atoms`` differs from ``regions.atoms``.
    """
    K = _check_options(system, eps_w, K, samples, steps, delta_w, max_rounds)
    eps_w, steps, samples = float(eps_w), int(steps), int(samples)
    if not isinstance(rng, np.random.Generator):
        raise InvalidValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if dfa is not None and tuple(dfa.atoms) != tuple(regions.atoms):
        raise SpecificationError(
            f"the DFA's atoms {tuple(dfa.atoms)} differ from the regions' atoms {tuple(regions.atoms)}"
        )
    Dw = _check_shape_matrix(Dw, system.n)
    geoms = _region_geometries(regions, system.C, eps_w, Dw)
    points, letters = _extra_points(extra_waypoints, system, eps_w, Dw, geoms)

    vbox = shrunk_input_box(system.inputs, K, eps_w, Dw)
    prob = None if vbox is None else _edge_problem(system, regions, Dw, K, eps_w, steps, vbox, qp_fallback)
    src, tgt, ins, sts, lets = [], [], [], [], []
    n_candidates, rounds = 0, 0
    n_old = 0
    pending = points.shape[0] > 0 or samples > 0
    while pending:
        rounds += 1
        cand = rng.uniform(system.states.lower, system.states.upper, size=(samples, system.n))
        n_candidates += samples
        cand_letters, ok = _well_posed_points(cand, eps_w, Dw, system, geoms)
        points = np.vstack([points, cand[ok]])
        letters = np.concatenate([letters, cand_letters[ok]])
        if prob is not None:
            _add_new_edges(prob, points, letters, n_old, (src, tgt, ins, sts, lets))
        n_old = points.shape[0]
        graph = _build_graph(points, letters, _cat_int(src), _cat_int(tgt))
        connected = graph.number_of_nodes() > 0 and nx.is_strongly_connected(graph)
        pending = (
            require_strongly_connected and not connected and rounds < max_rounds and samples > 0
        )
    if rounds == 0:
        graph, connected = nx.DiGraph(), False

    order = np.lexsort((_cat_int(tgt), _cat_int(src)))
    m, n = system.m, system.n
    edges = WaypointEdges(
        source=_cat_int(src)[order],
        target=_cat_int(tgt)[order],
        inputs=_cat(ins, (0, steps * m))[order].reshape(-1, steps, m),
        states=_cat(sts, (0, steps + 1, n))[order],
        letters=_cat(lets, (0, steps), np.int64)[order],
    )
    graph = _build_graph(points, letters, edges.source, edges.target)
    return WaypointRoadmap(
        points=_readonly(points),
        eps_w=eps_w,
        Dw=Dw,
        K=K,
        steps=steps,
        delta_w=float(delta_w),
        letters=_readonly(letters, np.int64),
        atoms=tuple(regions.atoms),
        edges=edges,
        graph=graph,
        rounds=rounds,
        strongly_connected=bool(connected),
        n_components=nx.number_strongly_connected_components(graph) if graph.number_of_nodes() else 0,
        n_candidates=n_candidates,
    )


def _add_new_edges(prob, points, letters, n_old, store):
    """Edges among new points and between old and new points (old-old pairs are done)."""
    W = points.shape[0]
    if W == n_old:
        return
    old, new, every = np.arange(n_old), np.arange(n_old, W), np.arange(W)
    for sources, targets in ((new, every), (old, new)):
        if sources.size and targets.size:
            result = _find_edges(prob, points, letters, sources, targets)
            for bucket, values in zip(store, result):
                bucket.extend(list(values))


def _cat_int(items) -> np.ndarray:
    return np.asarray(items, dtype=np.int64).reshape(-1)


def _cat(items, empty_shape, dtype=float) -> np.ndarray:
    if not items:
        return np.zeros(empty_shape, dtype=dtype)
    return np.asarray(np.stack(items), dtype=dtype)

"""The point start: an exact first step from a known ``x0``, then a grid result from ``x1`` on.

With ``x0`` known exactly, the first step needs no abstraction.  For an abstract input ``u``,

    bound(x0) = max_u  sum_j  P(A x0 + B u + c + Bw w in cell_j) W_j,
    W_j       = min over the letters possible in cell j of V'(j, tau(q0', letter)),

where ``q0' = tau(q0, L(C x0))`` and ``V'`` are the certified values of the *sub-problem*: the
same system, regions and abstraction, the DFA re-rooted at ``q0'``, horizon ``N - 1`` and a reach
relation starting from the half cell (its step-0 output bounds give the letters of a point of
cell ``j``).  Mass outside the grid counts as failure.  Sound because the sub-problem's bound at
any ``x1`` of cell ``j`` is at least ``W_j``.  The grid then need not contain ``x0``.  Theory:
``docs/theory/reach_relation.md``, section 5.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .._numerics import UNIT_ROUNDOFF
from .._validation import as_int, as_vector
from ..abstraction import GridAbstraction, NoiseModel, normal_interval_mass
from ..errors import InvalidValueError
from ..model import LinearStochasticSystem
from ..similarity import reach_relation
from ._certification import Certification
from ._grid_backup import GridBackup, worst_case_successor_values
from ._layers import GridLayers, coordinate_rounding
from ._problem import SynthesisProblem
from ._result import SynthesisResult

if TYPE_CHECKING:
    from ..model import LinearStochasticSystem, RegionSet
    from ..spec import DFA

__all__ = ["PointStart", "first_label_state", "point_start", "point_start_problem"]



@dataclass(frozen=True, eq=False)
class PointStart:
    """The result of a point start: an exact first step from ``x0``, then a sub-problem's result.

    Built by :func:`point_start`.  This *is* the result of the whole problem: :meth:`probability`
    answers the bound of the stated specification and :meth:`controller` builds the controller
    that attains it.  The per-cell values of :attr:`sub_result` are the sub-problem's (from
    ``x1``, the DFA re-rooted at :attr:`q`, ``horizon - 1`` steps or unbounded), not bounds of the
    stated specification from a cell.

    Attributes
    ----------
    bound : float
        Lower bound on the probability of satisfying the specification from ``x0`` within the
        horizon; certified when :attr:`certification` is.
    q : int
        ``q0' = tau(q0, L(C x0))``: the DFA state after ``x0``'s own label.
    u : ndarray, shape (m,), or None
        The input applied at ``t = 0`` (``None`` when ``q`` is accepting or a trap).
    u_index : int
        Its index among the abstraction's input points (-1 with ``u = None``).
    first_masses_total : float
        Lower bound on ``P(x1 in the grid)`` under ``u`` (0 with ``u = None``).
    x0 : ndarray, shape (n,)
    horizon : int or None
        Steps of the whole problem (the sub-problem has ``horizon - 1``); ``None``: unbounded
        (so is the sub-problem).
    sub_result : SynthesisResult
        The sub-problem's result (from ``x1`` on).
    dfa : DFA
        The automaton of the whole problem (initial state ``q0``).
    certification : Certification
        The sub-problem's certification: whether :attr:`bound` is certified.
    """

    bound: float
    q: int
    u: np.ndarray | None
    u_index: int
    first_masses_total: float
    x0: np.ndarray
    horizon: int | None
    sub_result: SynthesisResult
    dfa: DFA
    certification: Certification

    @property
    def x1_mean(self) -> np.ndarray | None:
        """``A x0 + B u + c``: the mean of ``x1`` under :attr:`u` (``None`` with ``u = None``)."""
        return None if self.u is None else _first_mean(self.sub_result.problem.system, self.x0, self.u)

    @property
    def certified(self) -> bool:
        """Whether :attr:`bound` is a certified lower bound."""
        return self.certification.certified

    @property
    def sub_steps(self) -> str:
        """The sub-problem's horizon in words: ``"N - 1 steps"`` or ``"unbounded"``."""
        return "unbounded" if self.horizon is None else f"{self.horizon - 1} steps"

    @property
    def regions(self) -> RegionSet:
        """The regions of the problem."""
        return self.sub_result.problem.regions

    def at(self, x0) -> PointStart:
        """The point start from another ``x0`` on the same sub-problem (this one for the same ``x0``).

        Parameters
        ----------
        x0 : array_like, shape (n,)
            A state whose first label leads to :attr:`q` (the sub-problem's initial DFA state).

        Raises
        ------
        InvalidValueError
            ``x0``'s first label leads to another DFA state: the sub-problem does not apply.
        """
        x = as_vector("x0", x0, self.x0.size)
        if np.array_equal(x, self.x0):
            return self
        return point_start(self.sub_result, x, dfa=self.dfa, horizon=self.horizon)

    def probability(self, x0=None) -> float:
        """Lower bound on the probability of the stated specification from ``x0`` (default :attr:`x0`).

        Certified when :attr:`certified` is.

        Parameters
        ----------
        x0 : array_like, shape (n,), optional
            A state whose first label leads to :attr:`q` (see :meth:`at`).
        """
        return self.bound if x0 is None else self.at(x0).bound

    def controller(self, **options):
        """The controller that attains :attr:`bound` (:class:`stochsynth.controller.PointStartController`).

        Parameters
        ----------
        **options
            Keyword options of :class:`~stochsynth.controller.PointStartController`.
        """
        from ..controller import PointStartController

        return PointStartController(self, **options)

    def save(self, path):
        """Write this point start, its sub-problem and its controller to one file
        (:func:`stochsynth.controller.save_controller`).

        Parameters
        ----------
        path : path-like
        """
        from ..controller import save_controller

        return save_controller(self, path)

    def value_stats(self, *args, **kwargs):
        """Refused: a point start has no per-cell bound of the stated specification.

        Parameters
        ----------
        *args, **kwargs
            Ignored.

        Raises
        ------
        InvalidValueError
            Always; the sub-problem's per-cell values are ``sub_result.value_stats()``.
        """
        raise InvalidValueError(
            "a point start bounds the specification from x0 only: its cells' values are the sub-problem's "
            f"(from x1, DFA re-rooted at {self.dfa.states[self.q]!r}, {self.sub_steps}), "
            "in sub_result.value_stats()"
        )

    def explain(self) -> str:
        """A few lines: the first DFA state, the input, the mass kept in the grid and the bound."""
        dfa = self.dfa
        steps = "unbounded" if self.horizon is None else f"{self.horizon} steps"
        lines = [f"point start from x0 = {np.array2string(self.x0, precision=6)} ({steps})",
                 f"  DFA state after x0's label: {dfa.states[self.q]!r}"]
        if self.u is None:
            why = "accepting" if dfa.accepting_mask[self.q] else "a trap"
            lines.append(f"  that state is {why}: the bound is {self.bound:g} without a step")
        else:
            lines.append(f"  first input u = {np.array2string(self.u, precision=6)} (input point {self.u_index})")
            lines.append(f"  P(x1 in the grid) >= {self.first_masses_total:.6f}; the rest counts as failure")
            lines.append(f"  then the sub-problem's controller from x1 ({self.sub_steps})")
        lines.append(f"  bound {self.bound:.6f}: {self.certification}")
        return "\n".join(lines)

    def summary(self) -> str:
        """:meth:`explain`, then the sub-problem's summary (its values labelled as the sub-problem's)."""
        sub = self.sub_result.summary().replace("\n", "\n  ")
        return f"{self.explain()}\n  sub-problem from x1 (not bounds of the stated specification):\n  {sub}"

    def __str__(self) -> str:
        return self.explain()


def first_label_state(dfa: DFA, regions: RegionSet, system: LinearStochasticSystem, x0) -> int:
    """``q0' = tau(q0, L(C x0))``: the DFA state after reading ``x0``'s exact label.

    Parameters
    ----------
    dfa : DFA
        The automaton of the whole problem (initial state ``q0``).
    regions : RegionSet
    system : LinearStochasticSystem
    x0 : array_like, shape (n,)
    """
    x = as_vector("x0", x0, system.n)
    letter = int(regions.label((x @ np.asarray(system.C, dtype=float).T)[None, :])[0])
    return int(dfa.table[dfa.initial_index, letter])


def _check_steps(horizon) -> int | None:
    if horizon is None:
        return None
    return as_int("horizon", horizon, minimum=1, expected="a number of steps (an integer >= 1) or None")


def point_start_problem(abstraction: GridAbstraction, dfa: DFA, regions: RegionSet, x0, *, horizon: int | None,
                        K=None) -> SynthesisProblem:
    """The sub-problem of a point start: ``dfa`` re-rooted at ``q0'``, ``horizon - 1`` steps.

    Its grid layer carries a reach relation of ``horizon - 1`` steps from the half cell, which
    is the error box of a point ``x1`` in its own cell (unbounded: an invariant error set).

    Parameters
    ----------
    abstraction : GridAbstraction
        The grid (it need not contain ``x0``, only where the state goes from ``t = 1`` on).
    dfa : DFA
        The automaton of the whole problem.
    regions : RegionSet
    x0 : array_like, shape (n,)
    horizon : int or None
        Steps of the whole problem (at least 1); ``None``: unbounded.
    K : array_like, shape (m, n), optional
        Interface gain of the reach relation.

    Returns
    -------
    SynthesisProblem

    Raises
    ------
    InvalidValueError
        A horizon below 1.
    ShapeError
        An ``x0`` of the wrong shape.
    """

    horizon = _check_steps(horizon)
    system = abstraction.system
    q = first_label_state(dfa, regions, system, x0)
    sub = None if horizon is None else horizon - 1
    rel = reach_relation(system, abstraction.deviation, 0.5 * np.asarray(abstraction.grid.h, dtype=float),
                         steps=sub, K=K)
    return SynthesisProblem(system, dfa.rerooted(q), regions, grid=GridLayers(abstraction, rel), horizon=sub)


def _check_result(result, dfa: DFA, regions, horizon: int | None, q: int) -> None:
    problem = result.problem
    if problem.grid is None or result.values.grid is None:
        raise InvalidValueError("a point start needs a result with grid layers; this one has none")
    if problem.grid.reach is None:
        raise InvalidValueError("a point start needs a result whose grid layer has a reach relation "
                                "(point_start_problem builds one); this one has an (eps, delta) relation")
    if problem.roadmap is not None:
        raise InvalidValueError("a point start needs a grid-only result; this one has waypoints")
    wanted = None if horizon is None else horizon - 1
    if result.horizon != wanted:
        over = "an unbounded problem" if horizon is None else f"{horizon} steps"
        raise InvalidValueError(f"a point start over {over} needs the sub-problem's horizon "
                                f"{wanted}, the result has {result.horizon}")
    if regions is not None and not problem.regions.same_regions(regions):
        raise InvalidValueError("the result was computed for other regions than the given ones")
    sub = result.dfa
    same = (sub.states == dfa.states and sub.atoms == dfa.atoms and sub.accepting == dfa.accepting
            and np.array_equal(sub.table, dfa.table))
    if not same:
        raise InvalidValueError("the result's DFA is not the given DFA re-rooted (other states, atoms or table)")
    if sub.initial_index != q:
        raise InvalidValueError(f"the result's DFA starts in {sub.initial!r}, but x0's label leads to "
                                f"{dfa.states[q]!r}: solve point_start_problem(..., x0) for this x0")


def _noise(system, truncation: float) -> NoiseModel:
    """The noise ``Bw w`` of the first step, split into independent blocks."""
    Bw = np.asarray(system.Bw, dtype=float)
    return NoiseModel.from_noise_matrix(Bw, truncation)


def _first_mean(system, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``A x0 + B u + c``."""
    return np.asarray(system.A, float) @ x0 + np.asarray(system.B, float) @ u + np.asarray(system.offset, float)


def _first_mean_rounding(system, x0: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The computed mean, a per-axis bound on its rounding, and the relative rounding of an edge
    relative to the mean and of its standardisation (the relative error of ``sigma`` included)."""
    A, B, c = (np.asarray(v, dtype=float) for v in (system.A, system.B, system.offset))
    n, m = A.shape[0], B.shape[1]
    scale = np.abs(A) @ np.abs(x0) + np.abs(B) @ np.abs(u) + np.abs(c)
    mean_error = np.nextafter(2.0 * (n + m + 2) * UNIT_ROUNDOFF * scale, np.inf)
    relative = 2.0 * (int(np.asarray(system.Bw).shape[1]) + 6) * UNIT_ROUNDOFF  # sigma's sqrt(sum of squares), a - m, a / sigma
    return _first_mean(system, x0, u), mean_error, relative


def _first_step_masses(system, grid, x0: np.ndarray, u: np.ndarray, sigma: np.ndarray) -> list[np.ndarray]:
    """Independent axes: per axis, lower bounds on ``P(x1_i in [edge_k, edge_k+1))`` under ``u``.

    Each cell's interval is shrunk by the rounding of the grid's coordinates (so every point
    left is projected to that cell), of the mean ``A x0 + B u + c`` and of the standardisation;
    :func:`normal_interval_mass` rounds down.
    """
    mean, mean_error, relative = _first_mean_rounding(system, x0, u)
    lower, h = np.asarray(grid.lower, dtype=float), np.asarray(grid.h, dtype=float)
    eta = coordinate_rounding(grid)
    out = []
    for i in range(mean.size):
        edges = lower[i] + h[i] * np.arange(int(grid.cells[i]) + 1)
        a = (edges[:-1] + eta[i]) - mean[i]
        b = (edges[1:] - eta[i]) - mean[i]
        a = a + mean_error[i] + relative * np.abs(a)
        b = b - mean_error[i] - relative * np.abs(b)
        mass = np.where(a < b, normal_interval_mass(a, np.maximum(a, b), float(sigma[i])), 0.0)
        out.append(mass)
    return out


def _round_down_sum(value: float, terms: int) -> float:
    """A lower bound on an exact sum of ``terms`` non-negative products computed as ``value``:
    within a factor ``1 +- k u / (1 - k u)`` of it, ``k <= terms``."""
    return max(float(np.nextafter(float(value) * (1.0 - 2.0 * terms * UNIT_ROUNDOFF), 0.0)), 0.0)


def _contract(W: np.ndarray, masses: list[np.ndarray]) -> float:
    """``sum_j W_j prod_i masses_i[j_i]``, axis by axis, rounded down (``k <= d + 1 + sum(cells)``
    products and sums on the path of every term)."""
    v = W
    for mass in reversed(masses):
        v = v @ mass
    return _round_down_sum(float(v), len(masses) + 1 + sum(int(mv.size) for mv in masses))


def _independent_first_step(system, grid, x0, u, W, sigma) -> tuple[float, float]:
    """Independent axes: the bound of ``u`` (every cell of the grid) and ``P(x1 in the grid)``."""
    masses = _first_step_masses(system, grid, x0, u, sigma)
    total = 1.0
    for mass in masses:
        total *= float(mass.sum())
    return _contract(W, masses), _round_down_sum(total, len(masses) + sum(int(mv.size) for mv in masses))


def _correlated_first_step(system, grid, x0, u, W, noise: NoiseModel) -> tuple[float, float]:
    """Correlated noise: the bound of ``u`` and ``P(x1 in the grid)``, both rounded down.

    The sound rectangle masses of the noise model (docs/theory/correlated_noise.md) on the
    cells of a window of ``L_i + 1`` cells either side of the mean's cell (the mass outside it
    counts as failure), with the computed edges relative to the computed mean.  Those edges are
    within ``d_i`` (coordinates, mean, subtraction) of the exact ones, so the cell a point is
    located in can differ from its computed rectangle only in slabs of width ``2 d_i`` around
    the window's edges; with ``W <= 1`` their mass (:func:`_slab_mass`) is taken off once.
    """
    mean, mean_error, relative = _first_mean_rounding(system, x0, u)
    lower, h = np.asarray(grid.lower, dtype=float), np.asarray(grid.h, dtype=float)
    cells = np.asarray(grid.cells, dtype=np.int64)
    eta = coordinate_rounding(grid)
    L = np.asarray(noise.halfwidths(h), dtype=np.int64) + 1
    position = np.clip(np.floor((mean - lower) / h), -2.0 - L, cells + 1.0 + L)  # clipped before the cast
    centre = position.astype(np.int64)
    lo, hi = np.maximum(centre - L, 0), np.minimum(centre + L, cells - 1)
    if np.any(lo > hi):  # the window misses the grid: every x1 leaves it
        return 0.0, 0.0
    edges = [lower[i] + h[i] * np.arange(lo[i], hi[i] + 2) - mean[i] for i in range(mean.size)]
    slack = [eta[i] + mean_error[i] + relative * float(np.max(np.abs(e))) for i, e in enumerate(edges)]
    slabs = _slab_mass(edges, slack, np.asarray(noise.sigma, dtype=float))
    masses = noise.window_masses([e[None, :] for e in edges])[0]
    window = W[tuple(slice(int(a), int(b) + 1) for a, b in zip(lo, hi))]
    terms = int(masses.size) + mean.size + 1  # a dot product of products of d block masses
    value = _round_down_sum(float(np.dot(window.ravel(), masses.ravel())), terms) - slabs
    total = _round_down_sum(float(masses.sum()), terms) - slabs
    return max(float(np.nextafter(value, -np.inf)), 0.0), max(float(np.nextafter(total, -np.inf)), 0.0)


def _slab_mass(edges: list[np.ndarray], slack: list[float], sigma: np.ndarray) -> float:
    """An upper bound on ``P(x1_i within slack_i of an edge, for some axis i)``.

    Per edge ``e`` (relative to the mean) the slab ``[e - d, e + d]`` holds at most ``2 d`` times
    the largest marginal density on it, ``phi(max(|e| - d, 0) / sigma) / sigma`` (the marginal of
    a correlated block is still ``N(0, sigma_i^2)``); a noiseless axis puts its point mass in the
    slab exactly when ``|e| <= d``.  Rounded up.
    """
    total = 0.0
    for e, d, s in zip(edges, slack, sigma):
        distance = np.maximum(np.abs(e) - d, 0.0) * (1.0 - 1e-12)
        if s == 0.0:
            total += float(np.count_nonzero(distance == 0.0))
            continue
        density = np.exp(-0.5 * (distance / s) ** 2) * (1.0 + 1e-12) / (s * (1.0 - 1e-12) * np.sqrt(2.0 * np.pi))
        total += min(1.0, float(np.sum(2.0 * d * density)) * (1.0 + 1e-12))
    return float(np.nextafter(total, np.inf))


def point_start(result: SynthesisResult, x0, *, dfa: DFA, horizon: int | None,
                regions: RegionSet | None = None) -> PointStart:
    """The certified bound of an exact first step from ``x0``, then ``result``'s controller.

    Parameters
    ----------
    result : SynthesisResult
        Of the sub-problem (:func:`point_start_problem`): the DFA re-rooted at ``q0'``, a reach
        relation, horizon ``horizon - 1``.
    x0 : array_like, shape (n,)
        The known initial state (it need not lie in the grid).
    dfa : DFA
        The automaton of the whole problem (initial state ``q0``).
    horizon : int or None
        Steps of the whole problem (at least 1); ``None``: unbounded.
    regions : RegionSet, optional
        The regions of the whole problem; checked against the result's when given.

    Returns
    -------
    PointStart

    Raises
    ------
    ShapeError
        ``x0`` of the wrong shape.
    InvalidValueError
        A result without grid layers or a reach relation, with another horizon, DFA or regions,
        or no abstract input inside U.
    """
    if not isinstance(result, SynthesisResult):
        raise InvalidValueError(f"result must be a SynthesisResult, got {type(result).__name__}")
    horizon = _check_steps(horizon)
    problem = result.problem
    system = problem.system
    if not isinstance(system, LinearStochasticSystem):
        raise InvalidValueError("a point start takes the exact first step of a linear system; a nonlinear system "
                                "starts in x0's cell (start = 'cell')")
    x = as_vector("x0", x0, system.n)
    q = first_label_state(dfa, problem.regions, system, x)
    _check_result(result, dfa, regions, horizon, q)
    sub = result.dfa
    def outcome(bound: float, u: np.ndarray | None, u_index: int, total: float) -> PointStart:
        return PointStart(bound=bound, q=q, u=u, u_index=u_index, first_masses_total=total, x0=x,
                          horizon=horizon, sub_result=result, dfa=dfa, certification=result.certification)

    if sub.accepting_mask[q] or sub.trap_mask[q]:
        return outcome(1.0 if sub.accepting_mask[q] else 0.0, None, -1, 0.0)
    bound, k, u, total = _best_first_input(result, x, q)
    return outcome(bound, u, k, total)


def _best_first_input(result: SynthesisResult, x: np.ndarray, q: int) -> tuple[float, int, np.ndarray, float]:
    """The bound of the best abstract input inside U from ``x`` (DFA state ``q`` after its label),
    its index, the input and its ``P(x1 in the grid)``."""
    problem = result.problem
    system, layers = problem.system, problem.grid
    assert layers is not None and result.values.grid is not None  # checked in _check_result
    grid = layers.grid
    states = np.array([q], dtype=np.int64)
    succ = GridBackup(layers, result.dfa, problem.regions).successors_at(0, states)[0]
    W = worst_case_successor_values(np.asarray(result.values.grid[0]), succ, states)[0]
    W = W.reshape(tuple(int(c) for c in grid.cells))
    points = np.asarray(layers.abstraction.inputs.points, dtype=float)
    allowed = np.flatnonzero(system.inputs.contains(points))
    if allowed.size == 0:
        raise InvalidValueError("a point start needs an abstract input inside U; every input point lies outside")
    abstraction = layers.abstraction
    assert isinstance(abstraction, GridAbstraction)  # a linear system's (checked by point_start)
    noise = _noise(system, abstraction.truncation)

    def first_step(u):
        if noise.is_diagonal:
            return _independent_first_step(system, grid, x, u, W, noise.sigma)
        return _correlated_first_step(system, grid, x, u, W, noise)

    best, best_k, total = -1.0, -1, 0.0
    for k in allowed:
        value, mass = first_step(points[k])
        if value > best:
            best, best_k, total = value, int(k), mass
    return best, best_k, points[best_k].copy(), total

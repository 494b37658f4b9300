"""What the correlated exact kernel computes, and what it no longer recomputes (issue 25;
docs/theory/correlated_noise.md section 7): the cells inside the grid only, one inner window per
distinct (inner edges, node), the normal CDF once per edge.

References: the full-window conditioning bound as it was computed before (every node of every
row, one ``bivariate_normal_cdf`` value per corner, the rounding loss of the chunk's maxima:
:func:`_full_window_masses`, built here from the unchanged primitives), scipy's Genz trivariate
CDF (``multivariate_normal.cdf``, quasi-Monte Carlo with a tight tolerance), and Storm on the
exported model.
"""

import math

import numpy as np
import pytest
from scipy import integrate, stats

from stochsynth import Box, LinearStochasticSystem, RegionSet
from stochsynth._numerics import UNIT_ROUNDOFF
from stochsynth.abstraction import Grid, InputGrid, _bivariate, _noise, build_abstraction
from stochsynth.abstraction._bivariate import (
    BIVARIATE_MARGIN,
    _inside_ellipse,
    bivariate_normal_cdf,
    correlation_error,
)
from stochsynth.abstraction._conditioning import (
    _TERM_ERROR,
    CONDITIONING_TOLERANCE,
    _chord_terms,
    _conditional_position,
    _conditioning_nodes,
    _conditioning_plan,
    _sum_down,
    gaussian_tv_bound,
)
from stochsynth.abstraction._noise import NoiseModel
from stochsynth.abstraction._normal import normal_interval_mass
from stochsynth.errors import AbstractionSizeError

_TINY = 2.0**-1074  # the smallest subnormal


# --------------------------------------------------------------------------- the full-window path
def _full_window_pair(cov, e0, e1, radius):
    s0, s1 = math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1])
    rho = (float(cov[0, 1]) / s0) / s1
    h, k = e0 / s0, e1 / s1
    F = bivariate_normal_cdf(h[..., :, None], k[..., None, :], rho)  # every corner, two ndtr each
    masses = np.maximum(np.diff(np.diff(F, axis=-1), axis=-2) - BIVARIATE_MARGIN - 4.0 * correlation_error(rho), 0.0)
    return masses * _inside_ellipse(h, k, rho, radius)


def _chunk_wide_loss(cov, j, Sc, c, edges, nodes):
    """The conditioning rounding loss as computed before issue 25 (``git show
    1a0a400:src/stochsynth/abstraction/_conditioning.py``): one number for the whole chunk, from the
    largest ``|e_i|`` of all its edges and the largest ``|v|`` of all its nodes (section 6's bound
    with the chunk's maxima), not the per-window :func:`conditioning_rounding_loss`."""
    rest = [i for i in range(cov.shape[0]) if i != j]
    a = np.abs(cov[rest, j])
    error = 4.0 * UNIT_ROUNDOFF * (np.abs(cov[np.ix_(rest, rest)]) + np.outer(a / float(cov[j, j]), a)) + 3.0 * _TINY
    v_max = float(np.max(np.abs(nodes), initial=0.0))
    faces = 0.0
    for k, i in enumerate(rest):
        eps = UNIT_ROUNDOFF * (float(np.max(np.abs(edges[i]), initial=0.0)) + 3.01 * abs(float(c[k])) * v_max) + _TINY
        faces += 2.0 * eps / math.sqrt(2.0 * math.pi * (float(Sc[k, k]) - float(error[k, k])))
    return (gaussian_tv_bound(Sc, error) + faces) * (1.0 + 8.0 * UNIT_ROUNDOFF) + 4.0 * UNIT_ROUNDOFF


def _full_window_masses(cov, edges, plan, radius):
    """The conditioning bound of every cell of every row's window as computed before issue 25, the
    rows given as one chunk: every node of every row, one ``bivariate_normal_cdf`` value per corner,
    every sub-interval counted in its cell's sum, the rounding loss of the chunk's maxima
    (:func:`_chunk_wide_loss`)."""
    n = cov.shape[0]
    if n == 2:
        return _full_window_pair(cov, edges[0], edges[1], radius)
    j, extra = plan[0]
    rest = [i for i in range(n) if i != j]
    sig = math.sqrt(float(cov[j, j]))
    c = cov[rest, j] / float(cov[j, j])
    Sc = cov[np.ix_(rest, rest)] - np.outer(c, cov[j, rest])
    R, E = edges[j].shape
    nodes, cell = _conditioning_nodes(edges[j], sig, extra)
    N = nodes.shape[1]
    inner_edges = [(edges[i][:, None, :] - ci * nodes[:, :, None]).reshape(R * N, -1) for i, ci in zip(rest, c)]
    inner = _full_window_masses(Sc, inner_edges, plan[1:], radius)
    inner = np.fmax(inner - _chunk_wide_loss(cov, j, Sc, c, edges, nodes), 0.0).reshape((R, N) + inner.shape[1:])
    lo, hi = nodes[:, :-1], nodes[:, 1:]
    part = _chord_terms(inner, normal_interval_mass(lo, hi, sig), *_conditional_position(lo / sig, hi / sig))
    key = (np.arange(R)[:, None] * (E - 1) + cell).ravel()
    summed = _sum_down(part.reshape((R * (N - 1),) + inner.shape[2:]), np.searchsorted(key, np.arange(R * (E - 1))),
                       _TERM_ERROR)
    return np.moveaxis(summed.reshape((R, E - 1) + inner.shape[2:]), 1, 1 + j)


@pytest.mark.parametrize("rho", [-0.97, -0.6, 0.0, 0.2, 0.5, 0.8, 0.93, 0.99])
def test_the_lattice_cdf_is_the_cdf_of_every_corner(rho):
    """The normal CDF of each edge once, gathered per corner: bitwise the values of
    ``bivariate_normal_cdf`` per corner (the same products and sums of the same numbers); on a
    subset of corners, the same values up to the order of the Gauss-Legendre sum."""
    rng = np.random.default_rng(int(100 * (rho + 1)))
    h = np.sort(rng.uniform(-9.0, 9.0, (40, 13)), axis=1)
    k = np.sort(rng.uniform(-9.0, 9.0, (40, 11)), axis=1)
    h[0, 3], k[1, 2], h[2, 0] = 0.0, -0.0, 45.0  # zeros, a clipped argument
    full = _bivariate.lattice_cdf(h, k, rho)
    np.testing.assert_array_equal(full, bivariate_normal_cdf(h[..., :, None], k[..., None, :], rho))
    corners = rng.uniform(size=full.shape) < 0.6
    some = _bivariate.lattice_cdf(h, k, rho, corners)
    assert np.all(some[~corners] == 0.0)
    np.testing.assert_allclose(some[corners], full[corners], rtol=0.0, atol=4e-16)


def _random_covariance(rng, d):
    """A random positive-definite covariance of ``d`` axes, largest variance in [1/4, 1) (scale 1)."""
    L = np.tril(rng.normal(size=(d, d))) + np.diag(rng.uniform(0.5, 1.5, d))
    cov = L @ L.T
    return cov * (rng.uniform(0.3, 0.95) / np.max(np.diag(cov)))


def _grid_windows(rng, cov, cells, h_over_sigma, n_inputs=2):
    """Rows of an exact kernel on a small grid: window edges relative to the mean and the window
    cells inside the grid, for a diagonal A (rows share their inner edges) and a few inputs."""
    d = cov.shape[0]
    sig = np.sqrt(np.diag(cov))
    h = h_over_sigma * sig
    L = np.ceil(7.13 * sig / h).astype(int)
    idx = np.stack(np.meshgrid(*[np.arange(cells)] * d, indexing="ij"), -1).reshape(-1, d)
    shifts = rng.uniform(-1.0, 1.0, (n_inputs, d)) * h
    centers = (idx + 0.5) * h * rng.uniform(0.7, 1.0, d)  # A = diag, lower corner 0
    means = np.concatenate([centers + s for s in shifts])
    j0 = np.floor(means / h).astype(int) - L
    edges = [(j0[:, a, None] + np.arange(2 * L[a] + 2)[None, :]) * h[a] - means[:, a, None] for a in range(d)]
    used = [((j0[:, a, None] + np.arange(2 * L[a] + 1)) >= 0) & ((j0[:, a, None] + np.arange(2 * L[a] + 1)) < cells)
            for a in range(d)]
    return edges, used, np.concatenate([idx] * n_inputs)


@pytest.mark.parametrize("seed", range(8))
def test_the_wanted_cells_get_the_full_window_masses(seed):
    """The in-grid cells, computed alone (cut windows, shared node windows, 1-D normal tables, the
    rounding loss per window), against the computation before issue 25 (:func:`_full_window_masses`):
    the same masses up to the order of the same roundings (the CDF's Gauss-Legendre sum and the
    cell sums; both bounds hold for any order) and the smaller rounding loss; the others 0."""
    rng = np.random.default_rng(seed)
    d = 4 if seed == 7 else 3
    cov = _random_covariance(rng, d)
    edges, used, idx = _grid_windows(rng, cov, cells=3 if d == 4 else 4, h_over_sigma=rng.uniform(1.3, 2.5) * (d - 1) / 2)
    noise = NoiseModel(cov, 1e-12)
    block = tuple(range(d))
    plan = _conditioning_plan(cov, tuple(e.shape[1] - 1 for e in edges))
    # the full-window reference is large: whole groups of rows that differ along the first conditioning
    # axis only (they share their inner edges), at the grid's boundary and inside it, of both inputs
    others = [a for a in range(d) if a != plan[0][0]]
    rows = np.flatnonzero(np.all(np.isin(idx[:, others], [0, 1 if d == 4 else 2]), axis=1))
    rows = rows[: 6 if d == 4 else 32]
    edges, used = [e[rows] for e in edges], [u[rows] for u in used]
    ours = noise.block_masses(block, edges, used)
    reference = _full_window_masses(cov, edges, plan, noise.radius)
    wanted = used[0][(slice(None),) + (slice(None),) + (None,) * (d - 1)]
    for a in range(1, d):
        wanted = wanted & used[a][(slice(None),) + (None,) * a + (slice(None),) + (None,) * (d - 1 - a)]
    assert np.all(ours[~wanted] == 0.0)
    # never lower (a window's loss is at most the chunk's), but for an ulp of the summation order; in
    # 4-D the second level's axis is cut to the grid, and its nodes outside the cut window, clipped
    # onto its ends, count in a cell's sum (zero-width terms: 2 u each, relative, at most one per node)
    axes, nodes = list(range(d)), 0
    for j, extra in plan:
        nodes += edges[axes.pop(j)].shape[1] + extra
    lower = 0.0 if d == 3 else 2.0 * UNIT_ROUNDOFF * nodes
    assert np.all(ours[wanted] >= reference[wanted] * (1.0 - lower) - 2e-16)
    # higher by the chunk's loss less the window's: measured at most 5.1e-15 (seed 4)
    np.testing.assert_allclose(ours[wanted], reference[wanted], rtol=1e-12, atol=8e-15)
    # and the work: fewer CDF values than one per corner of every node window of every row
    full = noise.cdf_evaluations(edges)
    assert 0 < noise.cdf_evaluations(edges, used) < full


# ----------------------------------------------------------------------- independent references
def _pair_mass(cov2, lo, hi):
    """Genz's bivariate rectangle mass (scipy), about 1e-15 accurate."""
    return float(stats.multivariate_normal.cdf(hi, cov=cov2, lower_limit=lo, abseps=1e-15, releps=1e-15))


def _quadrature_mass(cov, lo, hi, j=0):
    """``int_{lo_j}^{hi_j} p_j(v) P(N(c v, S_c) in the other sides) dv`` by adaptive quadrature, the
    inner mass by Genz's bivariate CDF: independent of the conditioning bound's nodes and chords."""
    rest = [i for i in range(3) if i != j]
    c = cov[rest, j] / cov[j, j]
    Sc = cov[np.ix_(rest, rest)] - np.outer(cov[rest, j], cov[j, rest]) / cov[j, j]
    sd = math.sqrt(cov[j, j])
    val, err = integrate.quad(lambda v: stats.norm.pdf(v, scale=sd) * _pair_mass(Sc, lo[rest] - c * v, hi[rest] - c * v),
                              lo[j], hi[j], epsabs=1e-14, epsrel=1e-11, limit=200)
    return val, err


def _noise_matrix(rng, eta):
    """A random full 3 x 3 noise matrix, or one with nearly collinear rows (``eta``: their distance)."""
    if eta is None:
        return np.tril(rng.normal(size=(3, 3))) * 0.3 + np.diag([0.3, 0.3, 0.3])
    base = rng.normal(size=3)
    return 0.3 * np.array([base] + [base * rng.uniform(0.5, 2.0) + eta * rng.normal(size=3) for _ in range(2)])


@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")
@pytest.mark.parametrize("case, eta", [(0, None), (1, None), (2, None), (3, 1e-2), (4, 1e-2), (5, 1e-3)])
def test_masses_never_exceed_an_independent_reference(case, eta):
    """Wanted cells of grid rows (shared windows, clipped to the grid) against the quadrature
    reference, nearly collinear noise columns included; and the same masses at the scales 2^-300
    and 2^+260 (no underflow or overflow in the bound or its rounding terms)."""
    rng = np.random.default_rng(10 + case)
    Bw = _noise_matrix(rng, eta)
    model = NoiseModel.from_noise_matrix(Bw, 1e-12)
    edges, used, _ = _grid_windows(rng, model.cov, cells=4 if eta is None else 3, h_over_sigma=rng.uniform(1.3, 2.5),
                                   n_inputs=1)
    block = (0, 1, 2)
    ours = model.block_masses(block, edges, used)
    cells = np.argwhere(ours > 1e-6)
    picks = np.concatenate([cells[rng.choice(len(cells), 10, replace=False)],
                            np.argwhere(ours == ours.max())[:1]])
    for r, i, k, m in picks:
        lo = np.array([edges[0][r, i], edges[1][r, k], edges[2][r, m]])
        hi = np.array([edges[0][r, i + 1], edges[1][r, k + 1], edges[2][r, m + 1]])
        ref, err = _quadrature_mass(model.cov, lo, hi)
        assert ours[r, i, k, m] <= ref + err + 2e-15  # the reference's error: quad's estimate, Genz's 1e-15
    # tight where the mass is (the tolerance is per row: a tail cell may lose more, relatively)
    assert ours[r, i, k, m] >= ref * (1 - 5 * CONDITIONING_TOLERANCE) - 1e-9
    for scale in (2.0**-300, 2.0**260):
        scaled = NoiseModel.from_noise_matrix(Bw * scale, 1e-12).block_masses(block, [e * scale for e in edges], used)
        assert np.all(np.isfinite(scaled))
        np.testing.assert_allclose(scaled, ours, rtol=0.0, atol=1e-15)


def test_the_quadrature_reference_agrees_with_genz_trivariate():
    cov = np.array([[0.09, 0.03, 0.02], [0.03, 0.16, -0.04], [0.02, -0.04, 0.1]])
    lo, hi = np.array([-0.1, 0.05, -0.3]), np.array([0.2, 0.4, 0.0])
    ref, err = _quadrature_mass(cov, lo, hi)
    qmc = stats.multivariate_normal.cdf(hi, cov=cov, lower_limit=lo, abseps=1e-12, releps=1e-10, maxpts=4_000_000,
                                        rng=np.random.default_rng(1))
    assert err < 1e-12 and abs(ref - qmc) < 1e-9


# -------------------------------------------------------------------------------- the work count
def test_the_count_is_the_corners_evaluated(monkeypatch):
    """:meth:`NoiseModel.cdf_evaluations` counts the corners of the wanted rectangles of the distinct
    windows: exactly what is evaluated when the ellipse trims nothing, more when it trims."""
    rng = np.random.default_rng(4)
    cov = _random_covariance(rng, 3)
    edges, used, _ = _grid_windows(rng, cov, cells=4, h_over_sigma=1.5)
    evaluated = []
    phi2 = _bivariate._phi2
    monkeypatch.setattr(_bivariate, "_phi2", lambda h, *args: evaluated.append(h.size) or phi2(h, *args))
    noise = NoiseModel(cov, 1e-12)
    noise.block_masses((0, 1, 2), edges, used)
    trimmed = sum(evaluated)
    noise.radius = math.inf
    evaluated.clear()
    noise.block_masses((0, 1, 2), edges, used)
    assert sum(evaluated) == noise.cdf_evaluations(edges, used) > trimmed > 0
    monkeypatch.setattr(_noise, "_ROW_CHUNK_ENTRIES", 20_000)  # chunks keep the rows of a group together
    evaluated.clear()
    noise.block_masses((0, 1, 2), edges, used)
    assert sum(evaluated) == noise.cdf_evaluations(edges, used)


def _issue_system(A):
    """The issue's case: 3-D, a full 3 x 3 noise factor (correlations 0.45, 0.35, 0.55), 2 inputs."""
    Bw = 0.8 * np.array([[0.30, 0.0, 0.0], [0.15, 0.30, 0.0], [0.12, 0.15, 0.28]])
    B = np.array([[0.5, 0.0], [0.0, 0.5], [0.3, 0.3]])
    return LinearStochasticSystem(A, B, Bw=Bw, states=Box([-2.0] * 3, [2.0] * 3), inputs=Box([-1.0] * 2, [1.0] * 2))


class _Counted(Exception):
    """Raised in place of building the rows, once the budget check has passed: the whole count."""


@pytest.mark.parametrize("coupled", [False, True])
def test_a_10x10x10_grid_with_8_inputs_is_within_the_budget(monkeypatch, coupled):
    """Counted before any is computed: 155.5 M CDF values at one per corner of every node window of
    every row; within the 100 M budget now (15.2 M and 87.9 M).  A budget below the count is refused
    with a lower bound of the count, above the budget (the count stops at the first batch beyond it)."""
    import stochsynth.abstraction.kernels._sparse as sparse_kernel

    A = np.diag([0.9, 0.85, 0.8]) + (np.array([[0, 0.05, 0], [0, 0, 0.04], [0.03, 0, 0]]) if coupled else 0.0)
    system = _issue_system(A)
    grid, inputs = Grid(system.states, (10, 10, 10)), InputGrid.from_box(system.inputs, (2, 4))

    def counted(self, u, bar):
        raise _Counted(self.cdf_evaluations())

    monkeypatch.setattr(sparse_kernel.SparseKernel, "_stored_rows", counted)
    bound = 20_000_000 if not coupled else sparse_kernel.EXACT_BIVARIATE_BUDGET
    monkeypatch.setattr(sparse_kernel, "EXACT_BIVARIATE_BUDGET", bound)
    with pytest.raises(_Counted) as info:  # the check passed: the rows would be built now
        build_abstraction(system, grid, inputs, kernel="exact")
    needed = info.value.args[0]
    assert 0 < needed <= bound
    monkeypatch.setattr(sparse_kernel, "EXACT_BIVARIATE_BUDGET", needed - 1)
    with pytest.raises(AbstractionSizeError,
                       match=rf"needs at least (\d+) bivariate CDF evaluations \(budget {needed - 1}\)") as refused:
        build_abstraction(system, grid, inputs, kernel="exact")
    assert int(str(refused.value).split("at least ")[1].split(" ")[0]) == needed  # the last batch took it over
    monkeypatch.setattr(sparse_kernel, "EXACT_BIVARIATE_BUDGET", 0)
    with pytest.raises(AbstractionSizeError, match=r"needs at least (\d+) bivariate CDF evaluations \(budget 0\)") as refused:
        build_abstraction(system, grid, inputs, kernel="exact")
    assert 0 < int(str(refused.value).split("at least ")[1].split(" ")[0]) < needed  # stopped early


def _system_4d():
    """4-D, a full 4 x 4 noise factor, 2 x 2 inputs (the review's case of the budget regression)."""
    d = 4
    A = np.diag([0.9, 0.85, 0.8, 0.7]) + 0.03 * np.eye(d, k=1)
    Bw = 0.25 * (np.tril(np.random.default_rng(0).normal(size=(d, d))) * 0.5 + np.eye(d))
    return LinearStochasticSystem(A, np.eye(d)[:, :2] * 0.5, Bw=Bw, states=Box([-2.0] * d, [2.0] * d),
                                  inputs=Box([-1.0] * 2, [1.0] * 2))


@pytest.mark.parametrize("n, stored", [(6, True), (8, False)])
def test_a_too_large_4d_build_is_refused_before_counting_everything(n, stored):
    """6^4 cells (rows stored) and 8^4 (rows recomputed at every sweep: the count is per sweep) with 4
    inputs need far more than the budget: refused in one line naming a lower bound of the count,
    counted up to the first batch beyond the budget (the whole count took minutes)."""
    import stochsynth.abstraction.kernels._sparse as sparse_kernel

    system = _system_4d()
    grid, inputs = Grid(system.states, (n,) * 4), InputGrid.from_box(system.inputs, (2, 2))
    budget = sparse_kernel.EXACT_BIVARIATE_BUDGET
    assert sparse_kernel.SparseKernel.build_work(grid, inputs, NoiseModel.from_noise_matrix(system.Bw, 1e-12)) == (
        grid.n_cells * inputs.n_inputs if stored else 0)
    per_sweep = "" if stored else " per sweep"
    with pytest.raises(AbstractionSizeError, match=rf"needs at least (\d+) bivariate CDF evaluations{per_sweep} "
                                                   rf"\(budget {budget}{per_sweep}") as refused:
        build_abstraction(system, grid, inputs, kernel="exact")
    message = str(refused.value)
    assert "\n" not in message and ("recomputed at every sweep" in message) != stored
    assert budget < int(message.split("at least ")[1].split(" ")[0]) < 2 * budget


# ------------------------------------------------------------------------------------ end to end
@pytest.mark.slow
@pytest.mark.parametrize("coupled", [False, True])
def test_3d_correlated_values_equal_storm(tmp_path, monkeypatch, coupled):
    """The issue's system on 5 x 5 x 5 cells (windows of 7 cells: the grid clips every row), 2 x 4
    inputs: the rows equal those computed one at a time over the whole window (nothing shared, no
    cell left out) up to the rounding loss, and with eps = delta = 0 the synthesis values equal
    Storm's ``Pmax=? [F "accept"]`` on the exported model."""
    pytest.importorskip("stormpy")

    from stochsynth.abstraction.kernels import SparseKernel
    from stochsynth.spec import scltl_to_dfa
    from stochsynth.synthesis import Tolerance
    from support import solve_grid, storm_pmax

    A = np.diag([0.9, 0.85, 0.8]) + (np.array([[0, 0.05, 0], [0, 0, 0.04], [0.03, 0, 0]]) if coupled else 0.0)
    system = _issue_system(A)
    grid, inputs = Grid(system.states, (5, 5, 5)), InputGrid.from_box(system.inputs, (2, 4))
    abstraction = build_abstraction(system, grid, inputs, kernel="exact")
    assert abstraction.halfwidth == (3, 3, 3)

    def one_row_at_a_time(self, mean):
        j0, edges, _ = self._edges(mean)
        return j0, np.concatenate([self.noise.window_masses([e[r:r + 1] for e in edges]) for r in range(mean.shape[0])])

    monkeypatch.setattr(SparseKernel, "_window_masses", one_row_at_a_time)
    separately = build_abstraction(system, grid, inputs, kernel="exact")
    for u in range(inputs.n_inputs):  # never lower; higher by the smaller rounding loss of the cut windows
        diff = (abstraction.transition_kernel.matrix(u, 0.0) - separately.transition_kernel.matrix(u, 0.0)).toarray()
        assert -2e-16 <= diff.min() and diff.max() <= 4e-15
    monkeypatch.undo()

    regions = RegionSet({"goal": {"lower": [1, 1, -2], "upper": [2, 2, 0]},
                         "bad": {"lower": [-0.5, -0.5, -0.5], "upper": [0.5, 0.5, 2]}})
    dfa = scltl_to_dfa("!bad U goal", atoms=regions.atoms)
    storm, out = storm_pmax(abstraction, dfa, regions, tmp_path / "c3")
    result = solve_grid(abstraction, dfa, regions, eps=0.0, delta=0.0, termination=Tolerance(1e-12, 20000))
    ours = result.fixed_point_values.grid[0].T.ravel()
    np.testing.assert_allclose(storm[: out.sink], ours, atol=1e-6)
    assert 0.5 < ours.max() and np.median(ours) < 0.999  # a non-trivial comparison

"""The transition-kernel protocol (stochsynth.abstraction.kernels): selection, snap, streamed rows,
correlated noise of any dimension (docs/theory/kernels.md, docs/theory/correlated_noise.md)."""

import numpy as np
import pytest
from scipy import stats

from stochsynth import Box, LinearStochasticSystem, RegionSet
from stochsynth.abstraction import Grid, InputGrid, TensorSettings, TransitionKernel, build_abstraction
from stochsynth.abstraction.kernels import KroneckerKernel, SparseKernel, TensorKernel, kernel_deviation, select_kernel
from stochsynth.errors import AbstractionSizeError, InvalidValueError, ShapeError

COV3 = np.array([[0.09, 0.03, 0.02], [0.03, 0.16, -0.04], [0.02, -0.04, 0.1]])


def _system(A, B, *, noise_cov, lo=-2.0, hi=2.0, offset=None):
    n, m = np.shape(B)
    return LinearStochasticSystem(A, B, noise_cov=noise_cov, states=([lo] * n, [hi] * n),
                                  inputs=([-1.0] * m, [1.0] * m), offset=offset)


def test_one_place_chooses_the_kernel():
    assert select_kernel("tensor", diagonal_A=False, diagonal_noise=False) is TensorKernel
    assert select_kernel("exact", diagonal_A=True, diagonal_noise=True) is KroneckerKernel
    assert select_kernel("exact", diagonal_A=False, diagonal_noise=True) is SparseKernel
    assert select_kernel("exact", diagonal_A=True, diagonal_noise=False) is SparseKernel
    cases = [(np.diag([0.9, 0.8]), np.diag([0.1, 0.2]), "exact", "kronecker"),
             (np.array([[0.9, 0.1], [0.0, 0.8]]), np.diag([0.1, 0.2]), "exact", "sparse"),
             (np.diag([0.9, 0.8]), np.array([[0.1, 0.03], [0.03, 0.2]]), "exact", "sparse"),
             (np.diag([0.9, 0.8]), np.diag([0.1, 0.2]), "tensor", "tensor")]
    for A, cov, kernel, name in cases:
        sys = _system(A, np.eye(2), noise_cov=cov)
        ab = build_abstraction(sys, Grid(sys.states, (6, 5)), InputGrid.from_box(sys.inputs, 2), kernel=kernel)
        assert isinstance(ab.transition_kernel, TransitionKernel)
        assert ab.transition_kernel.name == name and ab.transition_kernel.family == kernel


@pytest.mark.parametrize("kernel, k, A, cov, name", [
    ("tensor", 1, np.diag([0.9, 0.8]), np.diag([0.1, 0.2]), "tensor"),
    ("tensor", 3, np.array([[0.9, 0.1], [0.0, 0.8]]), np.array([[0.1, 0.03], [0.03, 0.2]]), "tensor"),
    ("exact", 1, np.diag([0.9, 0.8]), np.diag([0.1, 0.2]), "kronecker"),
    ("exact", 1, np.array([[0.9, 0.1], [0.0, 0.8]]), np.diag([0.1, 0.2]), "sparse"),
])
def test_the_deviation_needs_no_abstraction_and_is_each_kernels_own(kernel, k, A, cov, name):
    sys = _system(A, np.eye(2), noise_cov=cov)
    g = Grid(sys.states, (7, 5))
    ab = build_abstraction(sys, g, InputGrid.from_box(sys.inputs, 2), kernel=kernel, tensor=TensorSettings(sublattice=k))
    assert ab.transition_kernel.name == name
    np.testing.assert_array_equal(kernel_deviation(g, kernel, k), ab.transition_kernel.deviation)
    np.testing.assert_array_equal(kernel_deviation(g, kernel, k), ab.deviation)
    np.testing.assert_allclose(ab.deviation, g.h / 2 + (g.h / (2 * k) if kernel == "tensor" else 0.0), rtol=1e-15)
    with pytest.raises(InvalidValueError, match="kernel must be one of"):
        kernel_deviation(g, "nearest")


@pytest.mark.parametrize("k", [1, 3])
def test_snap_mean_is_the_lattice_point_the_rows_spread(k):
    sys = _system(np.array([[0.9, 0.2], [-0.1, 0.8]]), 0.5 * np.eye(2), noise_cov=np.diag([0.05, 0.08]))
    g = Grid(sys.states, (9, 8))
    U = InputGrid.from_box(sys.inputs, 2)
    ab = build_abstraction(sys, g, U, kernel="tensor", tensor=TensorSettings(sublattice=k))
    mean = sys.mean_next(g.centers(), U.points[1])
    snapped = ab.snap_mean(mean)
    step = g.h / k
    assert np.all(np.abs(snapped - mean) <= step / 2 + 1e-12)
    offset = (snapped - g.lower) / step - 0.5
    np.testing.assert_allclose(offset, np.round(offset), atol=1e-9)  # on the (sub-)lattice
    # the row of a cell is the noise mass around its snapped mean (paper's tensor kernel)
    for cell in (0, 37, 71):
        lo, hi = g.cell_bounds(np.arange(g.n_cells))
        sd = np.sqrt([0.05, 0.08])
        ref = np.prod(stats.norm.cdf((hi - snapped[cell]) / sd) - stats.norm.cdf((lo - snapped[cell]) / sd), axis=1)
        idx, p = ab.transition_row(cell, 1)
        row = np.zeros(g.n_cells)
        row[idx] = p
        np.testing.assert_allclose(row, ref, atol=1e-9)
    exact = build_abstraction(sys, g, U, kernel="exact")
    np.testing.assert_array_equal(exact.snap_mean(mean), mean)
    with pytest.raises(ShapeError, match="mean must have last dimension 2, got shape"):
        ab.snap_mean(np.zeros((4, 3)))


@pytest.mark.parametrize("kernel, A, cov", [
    ("tensor", np.diag([0.9, 0.8]), np.diag([0.1, 0.2])),
    ("exact", np.diag([0.9, 0.8]), np.diag([0.1, 0.2])),
    ("exact", np.array([[0.9, 0.1], [0.0, 0.8]]), np.array([[0.1, -0.04], [-0.04, 0.2]])),
])
def test_transition_matrix_rows_of_a_subset(kernel, A, cov):
    sys = _system(A, np.array([[0.5, 0.2], [0.0, 0.5]]), noise_cov=cov)
    g = Grid(sys.states, (8, 7))
    ab = build_abstraction(sys, g, InputGrid.from_box(sys.inputs, 2), kernel=kernel)
    cells = np.array([41, 0, 17, 17, 55])
    for threshold in (0.0, 1e-4):
        full = ab.transition_matrix(2, threshold=threshold)
        part = ab.transition_matrix(2, threshold=threshold, cells=cells)
        assert part.shape == (cells.size, g.n_cells)
        np.testing.assert_array_equal(part.toarray(), full.toarray()[cells])
    with pytest.raises(InvalidValueError, match=r"cell indices must lie in 0\.\.55"):
        ab.transition_matrix(0, cells=[56])
    with pytest.raises(ShapeError, match="cells must be a 1-D array of int cell indices"):
        ab.transition_matrix(0, cells=[[1, 2]])


def _mc_row(ab, sys, cov, cell, u, n, rng):
    mean = ab.snap_mean(sys.mean_next(ab.grid.centers()[cell], ab.inputs.points[u]))
    chol = np.linalg.cholesky(cov)
    counts = np.zeros(ab.n_cells + 1, dtype=np.int64)
    for _ in range(n // 500_000):
        x = mean + rng.standard_normal((500_000, mean.size)) @ chol.T
        counts += np.bincount(ab.grid.project(x), minlength=ab.n_cells + 1)
    return counts[:-1]


@pytest.mark.parametrize("kernel", ["tensor", "exact"])
def test_full_covariance_3d_rows_below_monte_carlo_upper_limits(kernel):
    sys = _system(0.8 * np.eye(3), 0.6 * np.eye(3), noise_cov=COV3)
    g = Grid(sys.states, (5, 5, 5))
    ab = build_abstraction(sys, g, InputGrid.from_box(sys.inputs, 2), kernel=kernel)
    rng = np.random.default_rng(11)
    n = 2_000_000
    for cell, u in [(62, 0), (6, 7)]:
        idx, p = ab.transition_row(cell, u)
        row = np.zeros(g.n_cells)
        row[idx] = p
        counts = _mc_row(ab, sys, COV3, cell, u, n, rng)
        upper = np.where(counts >= n, 1.0, stats.beta.isf(1e-3 / g.n_cells, counts + 1, n - counts))
        assert np.all(row <= upper)
        lower_total = counts.sum() / n - 4 * np.sqrt(0.25 / n)
        assert row.sum() >= lower_total - 1e-3  # tight: conditioning loses about 1e-4


@pytest.mark.slow
def test_full_covariance_4d_runs_with_both_kernels():
    cov = np.array([[1.0, 0.3, 0.2, 0.1], [0.3, 1.0, 0.4, -0.2], [0.2, 0.4, 1.0, 0.3], [0.1, -0.2, 0.3, 1.0]]) * 0.04
    sys = _system(0.8 * np.eye(4), 0.5 * np.eye(4), noise_cov=cov)
    g = Grid(sys.states, (3, 3, 3, 3))
    U = InputGrid([[0.0] * 4, [0.5, -0.5, 0.2, 0.0]])
    W = np.random.default_rng(2).uniform(size=g.n_cells)
    values = [build_abstraction(sys, g, U, kernel=kernel).expectation(W) for kernel in ("tensor", "exact")]
    for E in values:
        assert E.shape == (g.n_cells, 2) and np.all(E >= 0.0) and np.all(E <= 1.0)
    centre = g.project(np.zeros(4))
    ab = build_abstraction(sys, g, U, kernel="exact")
    assert ab.expectation(np.ones(g.n_cells))[centre, 0] > 0.99


def test_correlated_work_budget_names_the_size(monkeypatch):
    import stochsynth.abstraction.kernels._sparse as mod

    sys = _system(0.9 * np.eye(3), 0.5 * np.eye(3), noise_cov=COV3)
    g = Grid(sys.states, (5, 5, 5))
    monkeypatch.setattr(mod, "EXACT_BIVARIATE_BUDGET", 1000)
    with pytest.raises(AbstractionSizeError, match=r"needs at least \d+ bivariate CDF evaluations \(budget 1000\)"):
        build_abstraction(sys, g, InputGrid.from_box(sys.inputs, 2), kernel="exact")


@pytest.mark.slow
@pytest.mark.parametrize("kernel", ["tensor", "exact"])
def test_full_covariance_3d_values_equal_storm(tmp_path, kernel):
    """eps = delta = 0: synthesis values equal Storm's Pmax=? [F "accept"] on the exported model."""
    pytest.importorskip("stormpy")

    from stochsynth.spec import scltl_to_dfa
    from stochsynth.synthesis import Tolerance
    from support import solve_grid, storm_pmax

    system = LinearStochasticSystem(0.8 * np.eye(3), 0.6 * np.eye(3), noise_cov=COV3, offset=[0.05, -0.05, 0.0],
                                    states=Box([-2] * 3, [2] * 3), inputs=Box([-1] * 3, [1] * 3))
    regions = RegionSet({"goal": {"lower": [1, 1, -2], "upper": [2, 2, 0]},
                         "bad": {"lower": [-0.5, -0.5, -0.5], "upper": [0.5, 0.5, 2]}})
    dfa = scltl_to_dfa("!bad U goal", atoms=regions.atoms)
    grid = Grid(system.states, (5, 5, 5))
    abstraction = build_abstraction(system, grid, InputGrid.from_box(system.inputs, 2), kernel=kernel)
    storm, out = storm_pmax(abstraction, dfa, regions, tmp_path / "c3")
    result = solve_grid(abstraction, dfa, regions, eps=0.0, delta=0.0, termination=Tolerance(1e-12, 20000))
    ours = result.fixed_point_values.grid[0].T.ravel()
    np.testing.assert_allclose(storm[: out.sink], ours, atol=1e-6)
    assert 0.5 < ours.max() and np.median(ours) < 0.999  # a non-trivial comparison


@pytest.mark.parametrize("cov", [np.array([[0.1, -0.04], [-0.04, 0.2]]), np.diag([0.1, 0.2])])
def test_rows_beyond_the_storage_budget_are_recomputed(monkeypatch, cov):
    import stochsynth.abstraction.kernels._sparse as mod

    sys = _system(np.array([[0.9, 0.1], [-0.05, 0.8]]), 0.5 * np.eye(2), noise_cov=cov)
    g = Grid(sys.states, (9, 8))
    U = InputGrid.from_box(sys.inputs, 2)
    stored = build_abstraction(sys, g, U, kernel="exact")
    monkeypatch.setattr(mod, "EXACT_SPARSE_BUDGET", 0)
    monkeypatch.setattr(mod, "STREAM_CHUNK_ENTRIES", 500)  # several chunks of rows
    streamed = build_abstraction(sys, g, U, kernel="exact")
    assert stored.transition_kernel.stored and not streamed.transition_kernel.stored
    assert streamed.transition_kernel.matrices is None
    W = np.random.default_rng(4).uniform(size=(2, g.n_cells))
    np.testing.assert_allclose(streamed.expectation(W), stored.expectation(W), atol=1e-15)
    np.testing.assert_allclose(streamed.max_expectation(W), stored.max_expectation(W), atol=1e-15)
    policy = np.random.default_rng(5).integers(0, U.n_inputs, size=(2, g.n_cells))
    np.testing.assert_allclose(streamed.fixed_input_operator(policy)(W), stored.fixed_input_operator(policy)(W),
                               atol=1e-15)
    for cell, u in [(0, 0), (40, 3), (71, 2)]:
        a, b = streamed.transition_row(cell, u), stored.transition_row(cell, u)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_allclose(a[1], b[1], atol=1e-16)
    np.testing.assert_allclose(streamed.transition_matrix(1, cells=[5, 6]).toarray(),
                               stored.transition_matrix(1, cells=[5, 6]).toarray(), atol=1e-16)
    monkeypatch.setattr(mod, "EXACT_STREAM_BUDGET", 100)
    with pytest.raises(AbstractionSizeError, match=r"entries per sweep \(budget 100; up to 0 are stored"):
        build_abstraction(sys, g, U, kernel="exact")


@pytest.mark.parametrize("kernel", ["tensor", "exact"])
def test_correlated_rows_lose_at_most_the_documented_truncation(kernel):
    """A row of d axes and p correlated pairs keeps at least 1 - (d + p) truncation - margins."""
    from stochsynth.abstraction._bivariate import BIVARIATE_MARGIN

    cov = np.array([[0.36, 0.25], [0.25, 0.49]])
    sys = _system(0.9 * np.eye(2), 0.5 * np.eye(2), noise_cov=cov, lo=-20.0, hi=20.0)
    g = Grid(sys.states, (50, 50))
    ab = build_abstraction(sys, g, InputGrid.from_box(sys.inputs, 2), kernel=kernel, truncation=1e-6)
    total = ab.expectation(np.ones(g.n_cells))
    assert np.all(total <= 1.0)
    inner = g.project(np.zeros(2))  # far from the boundary: only truncation and margins are lost
    window = np.prod([2 * L + 1 for L in ab.halfwidth])
    assert total[inner].min() >= 1.0 - 3 * 1e-6 - window * BIVARIATE_MARGIN


def test_linear_gather_index_on_sub_lattices_equals_the_cell_by_cell_means():
    """Rows of A that read few axes (BAS: 2 of 4) are snapped on their sub-lattice and broadcast:
    the indices equal those of the means computed cell by cell, and the means equal A x + B u + c."""
    A = np.array([[0.9, 0.0, 0.07, 0.0], [0.0, 0.8, 0.0, 0.03], [0.4, 0.0, 0.5, 0.0], [0.0, 0.0, 0.0, 0.0]])
    B = np.array([[0.2], [0.1], [0.0], [1.0]])
    system = LinearStochasticSystem(A=A, B=B, Bw=0.3 * np.eye(4), offset=[0.1, -0.2, 0.3, 0.05],
                                    states=([-1, -1, -2, -1], [1, 1, 2, 1]), inputs=([-1], [1]))
    ab = build_abstraction(system, Grid(system.states, (7, 6, 5, 4)), InputGrid.from_box(system.inputs, [3]),
                           kernel="tensor", tensor=TensorSettings(sublattice=2))
    kernel = ab.transition_kernel
    assert isinstance(kernel, TensorKernel) and not kernel.means.diagonal
    cells = np.arange(ab.grid.n_cells)
    centres = ab.grid.centers()
    for u in range(3):
        np.testing.assert_array_equal(kernel.gather_index(u), kernel._computed_gather_index(u, cells))
        mean = kernel.means.of_input(u)
        np.testing.assert_allclose(mean, centres @ A.T + ab.inputs.points[u] @ B.T + system.offset, atol=1e-15)


@pytest.mark.parametrize("bad", [0, -2, 1.5, True])
def test_the_deviation_refuses_a_sub_lattice_that_is_not_a_positive_int(bad):
    grid = Grid(([0.0], [1.0]), (10,))
    with pytest.raises(InvalidValueError, match="sublattice"):
        kernel_deviation(grid, "tensor", bad)


def test_linear_gather_index_of_diagonal_dynamics_equals_the_per_axis_means():
    """A and B diagonal: the sub-lattice of each row is its own axis; the indices equal those of
    the per-axis means ``a_ii x_i + b_ii u_i + c_i`` (SuccessorMeans.axis_mean) cell by cell."""
    system = LinearStochasticSystem(A=np.diag([0.9, 0.7]), B=np.diag([0.5, 0.3]), Bw=0.2 * np.eye(2),
                                    offset=[0.05, -0.1], states=([-1, -2], [1, 2]), inputs=([-1, -1], [1, 1]))
    ab = build_abstraction(system, Grid(system.states, (9, 7)), InputGrid.from_box(system.inputs, [3, 2]),
                           kernel="tensor", tensor=TensorSettings(sublattice=3))
    kernel = ab.transition_kernel
    assert kernel.means.diagonal
    cells = np.arange(ab.grid.n_cells)
    for u in range(ab.inputs.n_inputs):
        np.testing.assert_array_equal(kernel.gather_index(u), kernel._computed_gather_index(u, cells))


@pytest.mark.parametrize("k", [1, 2])
def test_the_blur_is_chosen_once_by_the_noise_and_both_blurs_agree(k):
    """A diagonal covariance gets the separable (banded) blur, a correlated one the FFT blur; forced
    onto diagonal noise the FFT blur gives the separable blur's values on every row a gather reads."""
    from stochsynth.abstraction.kernels._blur import SeparableBlur
    from stochsynth.abstraction.kernels._fft_blur import FFTBlur

    A, B = np.diag([0.9, 0.8]), np.diag([0.5, 0.7])
    diagonal = _system(A, B, noise_cov=np.diag([0.2, 0.3]))
    correlated = _system(A, B, noise_cov=np.array([[0.2, 0.1], [0.1, 0.3]]))
    g = Grid(diagonal.states, (17, 14))
    U = InputGrid.from_box(diagonal.inputs, (3, 4))
    separable = build_abstraction(diagonal, g, U, tensor=TensorSettings(sublattice=k)).transition_kernel
    fft = build_abstraction(diagonal, g, U, tensor=TensorSettings(sublattice=k, convolution="fft")).transition_kernel
    assert type(separable._blur) is SeparableBlur and separable.convolution == "separable"
    assert type(fft._blur) is FFTBlur and fft.convolution == "fft"
    assert type(build_abstraction(correlated, g, U, tensor=TensorSettings(sublattice=k)).transition_kernel._blur) is FFTBlur
    W = np.random.default_rng(6).uniform(size=(2, g.n_cells))
    index = (Ellipsis,) + np.ix_(*separable._blur.read)
    # the FFT blur lies below by its error margin (about 3e-12 here), never above
    below = separable.blur(W)[index] - fft.blur(W)[index]
    assert np.all(below >= -1e-15) and np.max(below) < 1e-10
    for r in np.ndindex(k, k):
        np.testing.assert_allclose(fft.kernel_for(r), separable.kernel_for(r), rtol=0.0, atol=1e-15)
    for a, b in [(fft.expectation(W), separable.expectation(W)), (fft.max_expectation(W), separable.max_expectation(W))]:
        assert np.all(b - a >= -1e-15) and np.max(b - a) < 1e-10

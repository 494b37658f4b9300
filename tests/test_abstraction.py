"""Tests of the grid abstraction and its kernels (stochsynth.abstraction, docs/notes/method.md section 2)."""

import numpy as np
import pytest
from scipy import stats

from stochsynth.abstraction import Grid, InputGrid, TensorSettings, build_abstraction
from stochsynth.errors import AbstractionSizeError, InvalidValueError, MemoryBudgetError, ShapeError
from stochsynth.model._system import Box, LinearStochasticSystem


def _system(A, B, Bw=None, *, noise_cov=None, lo=-2.0, hi=2.0):
    n, m = np.shape(B)
    return LinearStochasticSystem(
        A, B, Bw, noise_cov=noise_cov, states=([lo] * n, [hi] * n), inputs=([-1.0] * m, [1.0] * m)
    )


def _dense_row(ab, cell, u):
    idx, p = ab.transition_row(cell, u)
    row = np.zeros(ab.n_cells)
    row[idx] = p
    return row


def _mvn_cell_masses(grid, mean, cov):
    """Independent reference: multivariate normal CDF over each cell box."""
    lo, hi = grid.cell_bounds(np.arange(grid.n_cells))
    return np.array(
        [
            stats.multivariate_normal.cdf(b, mean=mean, cov=cov, lower_limit=a, abseps=1e-13, releps=1e-13)
            for a, b in zip(lo, hi)
        ]
    )


def _snapped_centre(grid, mean):
    j = np.floor((mean - grid.lower) / grid.h)
    return grid.lower + (j + 0.5) * grid.h


# ------------------------------------------------------------------------------- exact rows
def test_exact_rows_match_mvn_cdf_2d_diagonal_kronecker():
    sys = _system(np.diag([0.9, 0.7]), 0.5 * np.eye(2), np.diag([0.3, 0.45]))
    g = Grid(sys.states, (9, 7))
    U = InputGrid.from_box(sys.inputs, 2)
    ab = build_abstraction(sys, g, U, kernel="exact")
    np.testing.assert_allclose(ab.deviation, g.h / 2)
    for cell, u in [(0, 0), (31, 3), (62, 1), (40, 2)]:
        mean = sys.mean_next(g.centers()[cell], U.points[u])
        np.testing.assert_allclose(_dense_row(ab, cell, u), _mvn_cell_masses(g, mean, sys.noise_cov), atol=1e-9)


def test_exact_rows_match_mvn_cdf_2d_general_A():
    A = np.array([[0.9, 0.2], [-0.1, 0.8]])
    sys = _system(A, np.array([[0.5, 0.0], [0.2, 0.5]]), np.diag([0.3, 0.4]))
    g = Grid(sys.states, (8, 6))
    U = InputGrid.from_box(sys.inputs, 2)
    ab = build_abstraction(sys, g, U, kernel="exact")
    for cell, u in [(0, 0), (20, 3), (47, 2)]:
        mean = sys.mean_next(g.centers()[cell], U.points[u])
        np.testing.assert_allclose(_dense_row(ab, cell, u), _mvn_cell_masses(g, mean, sys.noise_cov), atol=1e-9)


def test_exact_rows_match_mvn_cdf_3d():
    sys = _system(np.diag([0.9, 0.8, 0.95]), 0.5 * np.eye(3), np.diag([0.35, 0.5, 0.3]))
    g = Grid(sys.states, (5, 4, 3))
    U = InputGrid.from_box(sys.inputs, 2)
    ab = build_abstraction(sys, g, U, kernel="exact")
    for cell, u in [(0, 0), (27, 5), (59, 7)]:
        mean = sys.mean_next(g.centers()[cell], U.points[u])
        np.testing.assert_allclose(_dense_row(ab, cell, u), _mvn_cell_masses(g, mean, sys.noise_cov), atol=1e-9)


def test_exact_non_diagonal_covariance_rows_match_mvn_cdf():
    cov = np.array([[0.09, 0.05], [0.05, 0.16]])
    sys = _system(0.9 * np.eye(2), 0.5 * np.eye(2), noise_cov=cov)
    g = Grid(sys.states, (8, 7))
    U = InputGrid.from_box(sys.inputs, 2)
    ab = build_abstraction(sys, g, U, kernel="exact")
    for cell, u in [(0, 0), (27, 1), (55, 3)]:
        mean = sys.mean_next(g.centers()[cell], U.points[u])
        ref = _mvn_cell_masses(g, mean, cov)
        row = _dense_row(ab, cell, u)
        np.testing.assert_allclose(row, ref, atol=1e-9)
        assert np.all(row <= ref + 1e-15)  # margin: never more mass than the reference


def test_exact_non_diagonal_3d_block_covariance():
    cov = np.array([[0.09, 0.04, 0.0], [0.04, 0.16, 0.0], [0.0, 0.0, 0.1]])
    sys = _system(0.9 * np.eye(3), 0.5 * np.eye(3), noise_cov=cov)
    g = Grid(sys.states, (4, 4, 3))
    U = InputGrid([[0.0, 0.0, 0.0], [0.5, -0.5, 0.2]])
    ab = build_abstraction(sys, g, U, kernel="exact")
    lo, hi = g.cell_bounds(np.arange(g.n_cells))
    for cell, u in [(5, 0), (30, 1)]:
        mean = sys.mean_next(g.centers()[cell], U.points[u])
        ref2 = stats.multivariate_normal.cdf(hi[:, :2], mean=mean[:2], cov=cov[:2, :2], lower_limit=lo[:, :2])
        ref1 = stats.norm.cdf(hi[:, 2], mean[2], np.sqrt(0.1)) - stats.norm.cdf(lo[:, 2], mean[2], np.sqrt(0.1))
        np.testing.assert_allclose(_dense_row(ab, cell, u), ref2 * ref1, atol=1e-9)


def test_exact_general_path_size_budget():
    sys = _system(np.array([[0.9, 0.1], [0.0, 0.9]]), np.eye(2), 0.5 * np.eye(2))
    g = Grid(sys.states, (400, 400))
    U = InputGrid.from_box(sys.inputs, 5)
    with pytest.raises(AbstractionSizeError, match="budget") as err:
        build_abstraction(sys, g, U, kernel="exact")
    assert isinstance(err.value, MemoryBudgetError)


# ------------------------------------------------------------------------------ tensor rows
@pytest.mark.parametrize("convolution", ["separable", "fft"])
def test_tensor_rows_are_blur_of_snapped_mean(convolution):
    sys = _system(np.array([[0.9, 0.1], [0.05, 0.8]]), 0.5 * np.eye(2), np.diag([0.3, 0.2]))
    g = Grid(sys.states, (10, 9))
    U = InputGrid.from_box(sys.inputs, 3)
    ab = build_abstraction(sys, g, U, kernel="tensor", tensor=TensorSettings(convolution=convolution))
    np.testing.assert_allclose(ab.deviation, g.h)
    for cell, u in [(0, 0), (44, 4), (89, 8), (12, 2)]:
        mean = sys.mean_next(g.centers()[cell], U.points[u])
        ref = _mvn_cell_masses(g, _snapped_centre(g, mean), sys.noise_cov)
        np.testing.assert_allclose(_dense_row(ab, cell, u), ref, atol=1e-9)


def test_tensor_non_diagonal_covariance_rows():
    cov = np.array([[0.09, -0.05], [-0.05, 0.16]])
    sys = _system(0.9 * np.eye(2), 0.5 * np.eye(2), noise_cov=cov)
    g = Grid(sys.states, (9, 8))
    U = InputGrid.from_box(sys.inputs, 2)
    ab = build_abstraction(sys, g, U, kernel="tensor")
    for cell, u in [(3, 0), (40, 2), (71, 3)]:
        mean = sys.mean_next(g.centers()[cell], U.points[u])
        ref = _mvn_cell_masses(g, _snapped_centre(g, mean), cov)
        row = _dense_row(ab, cell, u)
        np.testing.assert_allclose(row, ref, atol=1e-9)
        assert np.all(row <= ref + 1e-15)


def test_tensor_sublattice_rows_and_deviation():
    sys = _system(0.9 * np.eye(2), 0.5 * np.eye(2), np.diag([0.3, 0.25]))
    g = Grid(sys.states, (8, 8))
    U = InputGrid.from_box(sys.inputs, 3)
    k = 3
    ab = build_abstraction(sys, g, U, kernel="tensor", tensor=TensorSettings(sublattice=k))
    np.testing.assert_allclose(ab.deviation, g.h / 2 + g.h / (2 * k))
    for cell, u in [(0, 0), (27, 4), (63, 8)]:
        mean = sys.mean_next(g.centers()[cell], U.points[u])
        s = np.floor((mean - g.lower) / (g.h / k))
        snapped = g.lower + (s + 0.5) * g.h / k
        assert np.all(np.abs(snapped - mean) <= g.h / (2 * k) + 1e-12)
        ref = _mvn_cell_masses(g, snapped, sys.noise_cov)
        np.testing.assert_allclose(_dense_row(ab, cell, u), ref, atol=1e-9)


def test_tensor_mean_outside_grid_still_spreads_into_grid():
    sys = _system(np.eye(1), np.eye(1), [[0.5]], lo=0.0, hi=1.0)
    g = Grid(sys.states, (10,))
    U = InputGrid([[1.0]])  # pushes every mean outside [0, 1]
    ab = build_abstraction(sys, g, U, kernel="tensor")
    idx, p = ab.transition_row(9, 0)
    assert idx.size > 0 and 0 < p.sum() < 0.5
    W = np.ones(g.n_cells)
    np.testing.assert_allclose(ab.expectation(W)[9, 0], p.sum(), rtol=1e-12)


def test_rows_sum_to_at_most_one_and_truncation_bound():
    sys = _system(0.9 * np.eye(2), 0.5 * np.eye(2), 0.6 * np.eye(2), lo=-50.0, hi=50.0)
    g = Grid(sys.states, (120, 120))
    U = InputGrid.from_box(sys.inputs, 2)
    for kernel in ("tensor", "exact"):
        ab = build_abstraction(sys, g, U, kernel=kernel, truncation=1e-6)
        total = ab.expectation(np.ones(g.n_cells))
        assert np.all(total <= 1.0)
        inner = g.project(np.zeros(2))  # far from the boundary: only truncation is lost
        assert total[inner].min() >= 1.0 - 2 * 1e-6


def test_separable_and_fft_convolution_agree():
    sys = _system(np.array([[0.9, 0.2], [0.0, 0.85]]), 0.5 * np.eye(2), np.diag([0.25, 0.35]))
    g = Grid(sys.states, (25, 21))
    U = InputGrid.from_box(sys.inputs, 3)
    rng = np.random.default_rng(1)
    W = rng.uniform(size=(2, g.n_cells))
    for k in (1, 2):
        sep = build_abstraction(sys, g, U, tensor=TensorSettings(sublattice=k, convolution="separable"))
        fft = build_abstraction(sys, g, U, tensor=TensorSettings(sublattice=k, convolution="fft"))
        np.testing.assert_allclose(fft.expectation(W), sep.expectation(W), atol=1e-12)
        assert np.all(fft.expectation(W) <= sep.expectation(W) + 1e-15)  # FFT margin is sound
        for cell, u in [(0, 0), (300, 4)]:
            np.testing.assert_allclose(_dense_row(fft, cell, u), _dense_row(sep, cell, u), atol=1e-13)


# ----------------------------------------------------------------- expectation == row sums
def _row_sum_expectation(ab, W):
    out = np.empty((ab.n_cells, ab.n_inputs))
    for u in range(ab.n_inputs):
        for cell in range(ab.n_cells):
            idx, p = ab.transition_row(cell, u)
            out[cell, u] = p @ W[idx]
    return out


CASES = {
    "2d-diag": (np.diag([0.9, 0.8]), 0.5 * np.eye(2), np.diag([0.3, 0.2]), (9, 8)),
    "2d-general": (np.array([[0.9, 0.2], [-0.1, 0.8]]), np.array([[0.5, 0.1], [0.0, 0.5]]),
                   np.array([[0.3, 0.0], [0.1, 0.2]]), (8, 7)),
    "2d-diagA-fullB": (np.diag([0.9, 0.7]), np.array([[0.5, 0.2], [-0.3, 0.4]]), np.diag([0.3, 0.25]), (9, 7)),
    "3d-diag": (np.diag([0.9, 0.8, 0.7]), 0.5 * np.eye(3), np.diag([0.3, 0.4, 0.25]), (5, 4, 4)),
    "3d-general": (np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.1], [0.1, 0.0, 0.7]]), 0.5 * np.eye(3),
                   np.array([[0.3, 0.0, 0.0], [0.1, 0.3, 0.0], [0.0, 0.0, 0.3]]), (5, 4, 4)),
    "3d-fullcov": (np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.1], [0.1, 0.0, 0.7]]), 0.5 * np.eye(3),
                   np.array([[0.3, 0.0, 0.0], [0.1, 0.3, 0.0], [0.05, -0.1, 0.3]]), (5, 4, 4)),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("kernel, k", [("tensor", 1), ("tensor", 2), ("exact", 1)])
def test_expectation_equals_row_sums(case, kernel, k):
    A, B, Bw, cells = CASES[case]
    sys = _system(A, B, Bw)
    g = Grid(sys.states, cells)
    U = InputGrid.from_box(sys.inputs, 2)
    ab = build_abstraction(sys, g, U, kernel=kernel, tensor=TensorSettings(sublattice=k))
    rng = np.random.default_rng(2)
    W = rng.normal(size=g.n_cells)
    E = ab.expectation(W)
    assert E.shape == (g.n_cells, U.n_inputs)
    np.testing.assert_allclose(E, _row_sum_expectation(ab, W), atol=1e-12)
    # batch dimensions
    Wb = rng.uniform(size=(2, 3, g.n_cells))
    Eb = ab.expectation(Wb)
    assert Eb.shape == (2, 3, g.n_cells, U.n_inputs)
    np.testing.assert_allclose(Eb[1, 2], ab.expectation(Wb[1, 2]), atol=1e-14)
    best, arg = ab.max_expectation(Wb, return_argmax=True)
    np.testing.assert_array_equal(best, Eb.max(-1))
    np.testing.assert_array_equal(arg, Eb.argmax(-1))
    np.testing.assert_array_equal(ab.max_expectation(Wb), best)


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("kernel, k", [("tensor", 1), ("tensor", 2), ("exact", 1)])
def test_fixed_input_operator_picks_the_policy_column(case, kernel, k):
    """Policy evaluation's operator: E_{u(c)}[W](c) equals column u(c) of expectation(W)."""
    A, B, Bw, cells = CASES[case]
    sys = _system(A, B, Bw)
    g = Grid(sys.states, cells)
    U = InputGrid.from_box(sys.inputs, 2)
    ab = build_abstraction(sys, g, U, kernel=kernel, tensor=TensorSettings(sublattice=k))
    rng = np.random.default_rng(5)
    W = rng.uniform(size=(2, g.n_cells))
    policy = rng.integers(0, U.n_inputs, size=(2, g.n_cells))
    op = ab.fixed_input_operator(policy)
    expected = np.take_along_axis(ab.expectation(W), policy[..., None], axis=-1)[..., 0]
    np.testing.assert_allclose(op(W), expected, atol=1e-13)
    prepared = op.prepare(W)  # shared between operators of one abstraction
    other = ab.fixed_input_operator(policy[::-1])
    np.testing.assert_allclose(other.finish(prepared), np.take_along_axis(
        ab.expectation(W), policy[::-1][..., None], axis=-1)[..., 0], atol=1e-13)


def test_fixed_input_operator_validates_inputs():
    sys = _system(np.diag([0.9, 0.8]), 0.5 * np.eye(2), np.diag([0.3, 0.2]))
    g = Grid(sys.states, (5, 4))
    ab = build_abstraction(sys, g, InputGrid.from_box(sys.inputs, 2))
    with pytest.raises(ShapeError, match=r"inputs must be integer indices of shape \(\.\.\., 20\)"):
        ab.fixed_input_operator(np.zeros(19, dtype=int))
    with pytest.raises(InvalidValueError, match=r"input indices must lie in 0\.\.3"):
        ab.fixed_input_operator(np.full(20, 4))


def test_tensor_with_dynamics_callable():
    sys = _system(np.eye(2), np.eye(2), np.diag([0.2, 0.3]))

    def f(x, u):
        return np.stack([0.8 * np.sin(x[:, 0]) + 0.3 * u[:, 0], 0.9 * x[:, 1] - 0.1 * x[:, 0] ** 2 + 0.3 * u[:, 1]], -1)

    g = Grid(sys.states, (10, 9))
    U = InputGrid.from_box(sys.inputs, 2)
    ab = build_abstraction(sys, g, U, kernel="tensor", dynamics=f)
    assert not ab.uses_separable_max
    for cell, u in [(0, 0), (50, 3)]:
        mean = f(g.centers()[cell][None], U.points[u][None])[0]
        ref = _mvn_cell_masses(g, _snapped_centre(g, mean), sys.noise_cov)
        np.testing.assert_allclose(_dense_row(ab, cell, u), ref, atol=1e-9)
    W = np.random.default_rng(3).uniform(size=g.n_cells)
    np.testing.assert_allclose(ab.expectation(W), _row_sum_expectation(ab, W), atol=1e-12)
    with pytest.raises(ShapeError, match=r"dynamics\(x, u\) must return shape \(N, n\) = \(90, 2\), got \(90, 1\)"):
        build_abstraction(sys, g, U, kernel="tensor", dynamics=lambda x, u: x[:, :1])


# ------------------------------------------------------------------------ separable max
@pytest.mark.parametrize("dim, cells, counts, k", [(2, (30, 27), (4, 3), 1), (2, (20, 18), (3, 5), 2),
                                                    (3, (8, 7, 6), (2, 3, 2), 1)])
def test_separable_max_equals_plain_max(dim, cells, counts, k):
    sys = _system(np.diag([0.9, 0.8, 0.95][:dim]), np.diag([0.5, 0.7, 0.4][:dim]),
                  np.diag([0.2, 0.3, 0.25][:dim]))
    g = Grid(sys.states, cells)
    U = InputGrid.from_box(sys.inputs, counts)
    fast = build_abstraction(sys, g, U, tensor=TensorSettings(sublattice=k))
    plain = build_abstraction(sys, g, InputGrid(U.points), tensor=TensorSettings(sublattice=k))
    assert fast.uses_separable_max and not plain.uses_separable_max
    rng = np.random.default_rng(4)
    W = rng.uniform(size=(2, g.n_cells))
    W[:, : g.n_cells // 3] = 0.0  # ties
    v_fast, a_fast = fast.max_expectation(W, return_argmax=True)
    v_plain, a_plain = plain.max_expectation(W, return_argmax=True)
    np.testing.assert_array_equal(v_fast, v_plain)
    np.testing.assert_array_equal(a_fast, a_plain)
    np.testing.assert_array_equal(fast.max_expectation(W[0]), v_plain[0])


@pytest.mark.parametrize("cov", [np.diag([0.2, 0.3]), np.array([[0.2, 0.1], [0.1, 0.3]])])
def test_separable_max_on_the_fft_blur_equals_plain_max(cov):
    """Diagonal A and B with the n-D (FFT) blur: the separable max runs on the full blurred array."""
    sys = _system(np.diag([0.9, 0.8]), np.diag([0.5, 0.7]), np.linalg.cholesky(cov))
    g = Grid(sys.states, (20, 18))
    U = InputGrid.from_box(sys.inputs, (3, 4))
    fast = build_abstraction(sys, g, U, tensor=TensorSettings(sublattice=2, convolution="fft"))
    plain = build_abstraction(sys, g, InputGrid(U.points), tensor=TensorSettings(sublattice=2, convolution="fft"))
    assert fast.uses_separable_max and not plain.uses_separable_max
    assert fast.transition_kernel.convolution == "fft"
    W = np.random.default_rng(5).uniform(size=(2, g.n_cells))
    W[:, : g.n_cells // 3] = 0.0  # ties
    v_fast, a_fast = fast.max_expectation(W, return_argmax=True)
    v_plain, a_plain = plain.max_expectation(W, return_argmax=True)
    np.testing.assert_array_equal(v_fast, v_plain)
    np.testing.assert_array_equal(a_fast, a_plain)
    np.testing.assert_array_equal(fast.max_expectation(W), v_plain)


def test_grid_on_sub_box_of_state_space():
    sys = _system(0.9 * np.eye(2), 0.5 * np.eye(2), 0.5 * np.eye(2), lo=-20.0, hi=5.0)
    g = Grid(([-9.0, -5.0], [5.0, 3.0]), (28, 16))
    U = InputGrid.from_box(sys.inputs, 3)
    ab = build_abstraction(sys, g, U)
    W = np.ones(g.n_cells)
    assert ab.max_expectation(W).shape == (g.n_cells,)
    outside = Grid(([-9.0, -5.0], [6.0, 3.0]), (28, 16))
    with pytest.raises(InvalidValueError, match="is not inside the state space"):
        build_abstraction(sys, outside, U)


def test_build_validation_messages():
    sys = _system(0.9 * np.eye(2), 0.5 * np.eye(2), 0.5 * np.eye(2))
    g = Grid(sys.states, 6)
    U = InputGrid.from_box(sys.inputs, 2)
    with pytest.raises(InvalidValueError, match=r"kernel must be one of \('tensor', 'exact'\), got 'fast'"):
        build_abstraction(sys, g, U, kernel="fast")
    with pytest.raises(InvalidValueError, match="sublattice must be a positive int, got 0"):
        build_abstraction(sys, g, U, tensor=TensorSettings(sublattice=0))
    with pytest.raises(InvalidValueError, match="sublattice applies to kernel='tensor' only"):
        build_abstraction(sys, g, U, kernel="exact", tensor=TensorSettings(sublattice=2))
    with pytest.raises(InvalidValueError, match=r"truncation must be a float in \(0, 0.5\), got 0.0"):
        build_abstraction(sys, g, U, truncation=0.0)
    with pytest.raises(InvalidValueError, match="dynamics=f is only supported with kernel='tensor'"):
        build_abstraction(sys, g, U, kernel="exact", dynamics=lambda x, u: x)
    with pytest.raises(InvalidValueError, match="convolution='separable' needs a diagonal"):
        build_abstraction(_system(0.9 * np.eye(2), np.eye(2), noise_cov=[[0.1, 0.02], [0.02, 0.1]]),
                          g, U, tensor=TensorSettings(convolution="separable"))
    with pytest.raises(ShapeError, match="grid has dimension 3 but the system state has dimension 2"):
        build_abstraction(sys, Grid(([-1] * 3, [1] * 3), 2), U)
    with pytest.raises(ShapeError, match="inputs have dimension 1 but the system input has dimension 2"):
        build_abstraction(sys, g, InputGrid([0.0, 1.0]))
    ab = build_abstraction(sys, g, U)
    with pytest.raises(ShapeError, match=r"W must have last dimension N = 36"):
        ab.expectation(np.zeros(37))
    with pytest.raises(InvalidValueError, match="W must be finite"):
        ab.max_expectation(np.full(36, np.nan))
    with pytest.raises(InvalidValueError, match=r"input index 4 is outside 0..3"):
        ab.transition_row(0, 4)
    with pytest.raises(InvalidValueError, match=r"cell index 36 is outside 0..35"):
        ab.transition_row(36, 0)


@pytest.mark.parametrize("kernel", ["tensor", "exact"])
def test_transition_matrix_matches_rows(kernel):
    sys = _system(np.array([[0.9, 0.1], [0.0, 0.8]]), 0.5 * np.eye(2), np.diag([0.3, 0.2]))
    g = Grid(sys.states, (7, 6))
    U = InputGrid.from_box(sys.inputs, 2)
    ab = build_abstraction(sys, g, U, kernel=kernel)
    for u in range(U.n_inputs):
        P = ab.transition_matrix(u)
        assert P.shape == (g.n_cells, g.n_cells)
        for cell in (0, 17, 41):
            np.testing.assert_array_equal(P[cell].toarray().ravel(), _dense_row(ab, cell, u))
        Pt = ab.transition_matrix(u, threshold=1e-3)
        assert Pt.data.min() > 1e-3
        assert np.all(Pt.sum(axis=1) <= P.sum(axis=1) + 1e-15)
    for bad in (-1.0, 1.0, float("nan"), "0.1", True):  # the export's rule, one line each
        with pytest.raises(InvalidValueError, match=r"threshold must be a float in \[0, 1\), got") as info:
            ab.transition_matrix(0, threshold=bad)
        assert "\n" not in str(info.value)


def test_uncached_gather_path_matches_cached(monkeypatch):
    import stochsynth.abstraction.kernels._tensor as mod

    sys = _system(np.array([[0.9, 0.2], [-0.1, 0.8]]), 0.5 * np.eye(2), np.diag([0.3, 0.2]))
    g = Grid(sys.states, (12, 11))
    U = InputGrid.from_box(sys.inputs, 3)
    cached = build_abstraction(sys, g, U)
    monkeypatch.setattr(mod, "GATHER_CACHE_BUDGET", 0)
    uncached = build_abstraction(sys, g, U)
    assert cached.transition_kernel._gather is not None and uncached.transition_kernel._gather is None
    W = np.random.default_rng(5).uniform(size=(2, g.n_cells))
    np.testing.assert_array_equal(uncached.expectation(W), cached.expectation(W))
    np.testing.assert_array_equal(uncached.max_expectation(W), cached.max_expectation(W))


@pytest.mark.parametrize("k", [1, 2])
def test_banded_blur_equals_correlate_reference_on_read_rows(k):
    """The banded-product blur agrees with a plain ndimage.correlate1d blur where it is read."""
    sys = _system(np.diag([0.9, 0.8]), 0.5 * np.eye(2), np.diag([0.3, 0.45]))
    g = Grid(sys.states, (23, 17))
    ab = build_abstraction(sys, g, InputGrid.from_box(sys.inputs, 3), kernel="tensor", tensor=TensorSettings(sublattice=k))
    impl = ab.transition_kernel
    W = np.random.default_rng(0).uniform(size=(2, g.n_cells))
    fast, reference = impl.blur(W), impl._blur.correlated(W)
    rows = impl._blur.read
    index = (Ellipsis,) + np.ix_(*rows)
    np.testing.assert_allclose(fast[index], reference[index], atol=1e-14)
    assert all(r.size < s for r, s in zip(rows, impl.G))  # only part of the padded lattice is read


@pytest.mark.parametrize("kernel", ["tensor", "exact"])
@pytest.mark.parametrize("A", [np.diag([0.8, 0.7]), np.array([[0.8, 0.1], [0.0, 0.7]])])
def test_offset_is_the_same_as_shifted_inputs(kernel, A):
    """With B = I, ``A x + u + c`` is ``A x + (u + c)``: rows equal those of shifted inputs."""
    c = np.array([0.3, -0.2])
    box = dict(states=([-2, -2], [2, 2]), inputs=([-1, -1], [1, 1]))
    with_offset = LinearStochasticSystem(A, np.eye(2), 0.3 * np.eye(2), offset=c, **box)
    plain = LinearStochasticSystem(A, np.eye(2), 0.3 * np.eye(2),
                                   states=([-2, -2], [2, 2]), inputs=([-1, -1], [2, 2]))
    grid = Grid(Box([-2, -2], [2, 2]), (12, 10))
    inputs = InputGrid.from_box(with_offset.inputs, (2, 3))
    shifted = InputGrid(inputs.points + c)
    a = build_abstraction(with_offset, grid, inputs, kernel=kernel)
    b = build_abstraction(plain, grid, shifted, kernel=kernel)
    W = np.random.default_rng(0).uniform(size=grid.n_cells)
    assert np.allclose(a.expectation(W), b.expectation(W), atol=1e-12)

"""The linear kernel builds' progress bars and what is predicted before them (issue 25).

``build_abstraction(progress=...)`` shows one bar per kernel build that has work to count (the
exact kernel's stored rows, chunk by chunk; the tensor kernel's passes over the cells where its
means are not diagonal), named by the stage; the kernel is the same with and without it.
"""

import numpy as np
import pytest

import stochsynth as ss
from stochsynth.abstraction import Grid, InputGrid, TensorSettings, _abstraction, build_abstraction
from stochsynth.abstraction._noise import NoiseModel
from stochsynth.abstraction.kernels import _sparse
from stochsynth.model import Box, LinearStochasticSystem
from stochsynth.workflow import load_case
from stochsynth.workflow._run import _build_abstraction
from support import car_park_toml, record_progress_bars


def _correlated():
    """Correlated noise: the exact kernel is the sparse one, its rows stored (small grid)."""
    system = LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), noise_cov=[[0.25, 0.15], [0.15, 0.36]],
                                    states=Box([-5, -5], [5, 5]), inputs=Box([-1, -1], [1, 1]))
    return system, Grid(system.states, (18, 16)), InputGrid.from_box(system.inputs, 3)


def _coupled():
    """A coupled A and diagonal noise: the tensor kernel's separable blur and gather cache loop over the inputs."""
    system = LinearStochasticSystem([[1.0, 0.1], [0.0, 0.9]], 0.5 * np.eye(2), 0.3 * np.eye(2),
                                    states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
    return system, Grid(system.states, (21, 19)), InputGrid.from_box(system.inputs, 3)


def _assert_same_sparse_kernel(a, b):
    assert len(a.matrices) == len(b.matrices)
    for P, Q in zip(a.matrices, b.matrices):
        for name in ("data", "indices", "indptr"):
            x, y = getattr(P, name), getattr(Q, name)
            assert x.dtype == y.dtype and np.array_equal(x, y), name


# -- the bars -----------------------------------------------------------------------------------

@pytest.mark.parametrize("kernel, model, stage", [("exact", _correlated, "exact kernel"),
                                                  ("tensor", _coupled, "tensor kernel")])
def test_the_bar_names_its_stage_and_shows_only_when_asked(kernel, model, stage, capsys):
    system, grid, inputs = model()
    build_abstraction(system, grid, inputs, kernel=kernel, progress=True)
    assert stage in capsys.readouterr().err
    build_abstraction(system, grid, inputs, kernel=kernel, progress=False)
    assert capsys.readouterr().err == ""


def test_kernels_built_when_first_used_show_no_bar(capsys):
    """The Kronecker kernel (diagonal A and noise) and the tensor kernel of diagonal means build nothing to count."""
    system = ss.LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), 0.7 * np.eye(2),
                                       states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
    grid, inputs = Grid(system.states, (30, 30)), InputGrid.from_box(system.inputs, 3)
    assert build_abstraction(system, grid, inputs, kernel="exact", progress=True).transition_kernel.name == "kronecker"
    build_abstraction(system, grid, inputs, kernel="tensor", progress=True)
    assert capsys.readouterr().err == ""


def test_the_exact_bar_counts_every_stored_row_chunk_by_chunk_and_the_kernel_is_the_same(monkeypatch):
    """Built in one go or in chunks of 50 rows, with or without a bar: the same matrices, bit for
    bit; the bar's total (N M rows, fixed before the build) is met exactly."""
    system, grid, inputs = _correlated()
    whole = build_abstraction(system, grid, inputs, kernel="exact", progress=False).transition_kernel
    window = int(np.prod(_sparse.SparseKernel.window(grid, whole.noise)))
    monkeypatch.setattr(_sparse, "STREAM_CHUNK_ENTRIES", 50 * window)  # 288 rows per input: 6 chunks
    bars = record_progress_bars(monkeypatch, _abstraction)
    chunked = build_abstraction(system, grid, inputs, kernel="exact", progress=True).transition_kernel
    assert chunked.stored and chunked._chunk == 50
    assert len(bars) == 1 and bars[0].total == bars[0].n == grid.n_cells * inputs.n_inputs and bars[0].closed
    _assert_same_sparse_kernel(chunked, whole)
    quiet = build_abstraction(system, grid, inputs, kernel="exact", progress=False).transition_kernel
    _assert_same_sparse_kernel(quiet, whole)


def _correlated_3d():
    """A full 3 x 3 noise factor on 5 x 5 x 5 cells: windows of 7 cells per axis (343), 125 of them
    in the grid at most, 2 inputs."""
    Bw = 0.8 * np.array([[0.30, 0.0, 0.0], [0.15, 0.30, 0.0], [0.12, 0.15, 0.28]])
    system = LinearStochasticSystem(np.diag([0.9, 0.85, 0.8]), np.array([[0.5, 0.0], [0.0, 0.5], [0.3, 0.3]]), Bw=Bw,
                                    states=Box([-2.0] * 3, [2.0] * 3), inputs=Box([-1.0] * 2, [1.0] * 2))
    return system, Grid(system.states, (5, 5, 5)), InputGrid.from_box(system.inputs, (1, 2))


def test_the_exact_bar_of_3d_correlated_rows_stored_by_their_in_grid_window(monkeypatch):
    """The storage budget, the bar's total and the build agree on the in-grid window: with room for
    ``N M`` in-grid windows but not for ``N M`` whole ones, the rows are stored, built in chunks of
    40 rows, the bar's ``N M`` met exactly; the same sparsity as in one go and the same masses up to
    the order of the same roundings (the bivariate CDF's Gauss-Legendre sums, taken per batch)."""
    system, grid, inputs = _correlated_3d()
    N, M = grid.n_cells, inputs.n_inputs
    noise = NoiseModel.from_noise_matrix(system.Bw, 1e-12)
    window = int(np.prod(_sparse.SparseKernel.window(grid, noise)))
    in_grid = _sparse.SparseKernel.grid_window_cells(grid, noise)
    assert (window, in_grid) == (343, 125)
    monkeypatch.setattr(_sparse, "EXACT_SPARSE_BUDGET", N * M * in_grid)  # not N M window
    assert _sparse.SparseKernel.build_work(grid, inputs, noise) == N * M
    whole = build_abstraction(system, grid, inputs, kernel="exact", progress=False).transition_kernel
    monkeypatch.setattr(_sparse, "STREAM_CHUNK_ENTRIES", 40 * window)
    bars = record_progress_bars(monkeypatch, _abstraction)
    chunked = build_abstraction(system, grid, inputs, kernel="exact", progress=True).transition_kernel
    assert whole.stored and chunked.stored and chunked._chunk == 40
    assert len(bars) == 1 and bars[0].total == bars[0].n == N * M and bars[0].closed
    for P, Q in zip(chunked.matrices, whole.matrices):
        assert np.array_equal(P.indptr, Q.indptr) and np.array_equal(P.indices, Q.indices)
        np.testing.assert_allclose(P.data, Q.data, rtol=4e-15, atol=0.0)


def test_the_tensor_bar_counts_every_pass_and_the_kernel_is_the_same(monkeypatch):
    """The read rows (one pass per input and axis) and the gather cache (the same again): 2 d M
    passes, met exactly; the gather indices, the read rows and the values equal a build without a bar."""
    system, grid, inputs = _coupled()
    plain = build_abstraction(system, grid, inputs, progress=False)
    bars = record_progress_bars(monkeypatch, _abstraction)
    shown = build_abstraction(system, grid, inputs, progress=True)
    d, M = grid.dim, inputs.n_inputs
    assert len(bars) == 1 and bars[0].total == bars[0].n == 2 * d * M and bars[0].closed
    a, b = shown.transition_kernel, plain.transition_kernel
    assert a._gather is not None and a._gather.dtype == b._gather.dtype and np.array_equal(a._gather, b._gather)
    assert all(np.array_equal(x, y) for x, y in zip(a._blur.read, b._blur.read))
    W = np.random.default_rng(0).uniform(size=(2, grid.n_cells))
    assert np.array_equal(shown.expectation(W), plain.expectation(W))


def test_a_disabled_bar_is_not_made(monkeypatch):
    made = []
    monkeypatch.setattr(_abstraction, "progress_bar", lambda total, enabled, **_: made.append(enabled))
    build_abstraction(*_coupled(), progress=False)
    assert made == [False]


def test_the_memory_estimate_counts_the_fft_blurs_kernels():
    """The n-D kernels of every sub-lattice offset (up to ND_KERNEL_BUDGET entries) are part of
    the estimate checked before the build, byte for byte what the build keeps."""
    from stochsynth.abstraction import NoiseModel
    from stochsynth.abstraction.kernels import TensorKernel

    system, grid, inputs = _coupled()
    noise = NoiseModel.from_noise_matrix(np.asarray(system.Bw), 1e-12)
    sizes = {c: TensorKernel.check_size(grid, inputs, noise, diagonal=False, sublattice=2, convolution=c)
             for c in ("separable", "fft")}
    built = build_abstraction(system, grid, inputs, tensor=TensorSettings(sublattice=2, convolution="fft"),
                              progress=False).transition_kernel
    kept = sum(K.nbytes for K in built._blur.nd_kernels.values())
    assert kept > 0 and sizes["fft"] - sizes["separable"] == kept


@pytest.mark.parametrize("progress", [True, False])
def test_the_workflow_passes_the_case_files_progress(tmp_path, capsys, progress):
    """``[synthesis] progress`` reaches the kernel build (a coupled A: the tensor kernel has passes to show)."""
    text = car_park_toml(name="coupled", x0=[-4, 4], grid="cells = [20, 20]\ninputs = [3, 3]")
    text = text.replace("A = [[0.9, 0.0], [0.0, 0.9]]", "A = [[0.9, 0.1], [0.0, 0.9]]")
    path = tmp_path / "coupled.toml"
    path.write_text(text + f"[synthesis]\nprogress = {str(progress).lower()}\n")
    _build_abstraction(load_case(path))
    assert ("tensor kernel" in capsys.readouterr().err) is progress

"""Tests of Grid and InputGrid."""

import numpy as np
import pytest

from stochsynth.abstraction import Grid, InputGrid
from stochsynth.errors import InvalidValueError, ShapeError
from stochsynth.model._system import Box


@pytest.mark.parametrize(
    "lower, upper, cells",
    [
        ([0.0], [1.0], (7,)),
        ([-9.0, -5.0], [5.0, 3.0], (14, 8)),
        ([-1.0, 0.0, 2.0], [1.0, 3.0, 2.5], (3, 4, 5)),
        ([0.0, 0.0, 0.0, -1.0], [1.0, 2.0, 3.0, 1.0], (2, 3, 4, 5)),
    ],
)
def test_round_trips_and_centres(lower, upper, cells):
    g = Grid(Box(lower, upper), cells)
    N = int(np.prod(cells))
    assert g.n_cells == N and g.sink == N and g.shape == tuple(cells) and g.dim == len(cells)
    np.testing.assert_allclose(g.h, (np.asarray(upper) - lower) / np.asarray(cells))
    flat = np.arange(N)
    multi = g.to_multi(flat)
    assert multi.shape == (N, len(cells))
    np.testing.assert_array_equal(g.to_flat(multi), flat)
    c = g.centers()
    assert c.shape == (N, len(cells))
    # C order: the last axis varies fastest
    np.testing.assert_allclose(c[:, -1][: cells[-1]], g.axes[-1])
    np.testing.assert_array_equal(g.project(c), flat)
    for i in range(g.dim):
        np.testing.assert_allclose(c[:, i], g.axes[i][multi[:, i]])
    # random points inside map to the cell whose bounds contain them
    rng = np.random.default_rng(0)
    x = rng.uniform(lower, upper, size=(200, len(cells)))
    idx = g.project(x)
    lo, hi = g.cell_bounds(idx)
    assert np.all((lo <= x + 1e-12) & (x <= hi + 1e-12))


def test_project_outside_is_sink_and_faces():
    g = Grid(([-9.0, -5.0], [5.0, 3.0]), (14, 8))
    pts = np.array([[-9.0, -5.0], [5.0, 3.0], [5.0001, 0.0], [-9.0001, 0.0], [0.0, 3.1], [0.0, -5.1]])
    idx = g.project(pts)
    assert idx[0] == 0
    assert idx[1] == g.n_cells - 1  # the upper face belongs to the last cell
    np.testing.assert_array_equal(idx[2:], g.sink)
    # batch shape is kept
    assert g.project(np.zeros((3, 4, 2))).shape == (3, 4)


def test_diverged_states_lie_outside_without_a_warning():
    """A closed loop that diverges (an unstable A) reaches inf and then nan; such a state, and one
    beyond int64's range of cells, is outside the grid (the sink), with no cast warning."""
    import warnings

    g = Grid(([-9.0, -5.0], [5.0, 3.0]), (14, 8))
    pts = np.array([[np.inf, 0.0], [0.0, -np.inf], [np.nan, 0.0], [1e300, 1e300], [-1e300, 0.0], [0.0, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        idx = g.project(pts)
        j = g.lattice_index(pts)
    np.testing.assert_array_equal(idx[:5], g.sink)
    assert idx[5] == g.project(np.zeros(2))
    assert j[0, 0] > 10**18 and j[1, 1] < -10**18 and j[2, 0] == -1  # outside on the side it left


def test_nearest_cell_and_locate_against_their_definitions():
    """nearest_cell: the cell of the per-axis index clipped to the grid; locate: project and the
    centre of the infinite lattice's cell (a cell's own centre inside), from the lattice formula."""
    g = Grid(([-9.0, -5.0, 0.0], [5.0, 3.0, 1.0]), (14, 8, 3))
    rng = np.random.default_rng(3)
    x = np.vstack([rng.uniform([-12, -7, -1], [8, 5, 2], size=(500, 3)), g.centers()[[0, -1]],
                   [[5.0, 3.0, 1.0], [-9.0, -5.0, 0.0]]])
    j = np.floor((x - g.lower) / g.h).astype(int)
    j = np.where((x == g.upper) & (j == np.asarray(g.cells)), j - 1, j)  # the upper face: the last cell
    inside = np.all((j >= 0) & (j < np.asarray(g.cells)), axis=1)
    assert inside.any() and (~inside).any()
    clipped = np.clip(j, 0, np.asarray(g.cells) - 1)
    np.testing.assert_array_equal(g.nearest_cell(x), [g.to_flat(c[None])[0] for c in clipped])
    flat, centers = g.locate(x)
    np.testing.assert_array_equal(flat, np.where(inside, g.project(x), g.sink))
    np.testing.assert_array_equal(flat[inside], [g.to_flat(c[None])[0] for c in j[inside]])
    np.testing.assert_array_equal(centers[inside], g.centers_of(flat[inside]))
    np.testing.assert_allclose(centers, g.lower + (j + 0.5) * g.h, rtol=0, atol=1e-12)
    assert g.nearest_cell(np.zeros((2, 5, 3))).shape == (2, 5)


def test_grid_is_immutable():
    g = Grid(([0.0, 0.0], [1.0, 1.0]), 4)
    assert g.cells == (4, 4)
    with pytest.raises(ValueError):
        g.h[0] = 3.0
    with pytest.raises(ValueError):
        g.axes[0][0] = 3.0
    with pytest.raises(AttributeError):
        g.cells = (2, 2)


def test_grid_validation_messages():
    with pytest.raises(InvalidValueError, match=r"grid cells\[1\] must be a positive int, got 0"):
        Grid(([0, 0], [1, 1]), (3, 0))
    with pytest.raises(InvalidValueError, match=r"grid cells\[0\] must be a positive int, got 2.5"):
        Grid(([0, 0], [1, 1]), (2.5, 3))
    with pytest.raises(ShapeError, match="grid cells must have 2 entries"):
        Grid(([0, 0], [1, 1]), (3, 3, 3))
    with pytest.raises(InvalidValueError, match="axis 1 has width 0"):
        Grid(([0, 0], [1, 0]), (3, 3))
    g = Grid(([0, 0], [1, 1]), (3, 3))
    with pytest.raises(ShapeError, match="last dimension 2"):
        g.project(np.zeros((4, 3)))
    with pytest.raises(InvalidValueError, match=r"flat cell index 9 is outside 0..8"):
        g.to_multi(np.array([9]))
    with pytest.raises(InvalidValueError, match=r"multi-index \(3, 0\) is outside the grid"):
        g.to_flat(np.array([[3, 0]]))


def test_input_grid_from_box_and_explicit():
    U = InputGrid.from_box(Box([-1.25, -1.25], [1.25, 1.25]), 3)
    assert U.n_inputs == 9 and U.dim == 2 and U.is_product and U.counts == (3, 3)
    np.testing.assert_allclose(U.factors[0], [-5 / 6, 0.0, 5 / 6])
    np.testing.assert_allclose(U.points[1], [-5 / 6, 0.0])  # C order: last axis fastest
    U2 = InputGrid.from_box(([-5, -5], [5, 5]), (14, 2))
    assert U2.points.shape == (28, 2)
    E = InputGrid([[0.0, 1.0], [1.0, 0.0]])
    assert not E.is_product and E.counts is None and E.n_inputs == 2
    S = InputGrid([0.0, 0.5, 1.0])  # scalar inputs
    assert S.points.shape == (3, 1)
    with pytest.raises(ValueError):
        U.points[0, 0] = 1.0


def test_input_grid_validation_messages():
    with pytest.raises(InvalidValueError, match=r"input counts\[0\] must be a positive int, got -1"):
        InputGrid.from_box(([0, 0], [1, 1]), (-1, 2))
    with pytest.raises(ShapeError, match="at least one input"):
        InputGrid(np.zeros((0, 2)))
    with pytest.raises(InvalidValueError, match="not the C-order product"):
        InputGrid([[0.0, 0.0], [1.0, 1.0]], factors=([0.0, 1.0], [0.0, 1.0]))
    with pytest.raises(ShapeError, match="input points must be a 2-D matrix"):
        InputGrid(np.zeros((2, 2, 2)))

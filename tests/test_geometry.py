"""Weighted norms and ellipsoids (model.geometry): checked against independent computations."""

import numpy as np
import pytest

from stochsynth.errors import InvalidValueError, ShapeError
from stochsynth.model import Box
from stochsynth.model.geometry import Ellipsoid, axis_reach, half_cell_norm, norm_ratio, weighted_norm


def _spd(rng, n):
    M = rng.normal(size=(n, n))
    return M @ M.T + 0.3 * np.eye(n)


def test_axis_reach_bounds_sampled_boundary_points():
    rng = np.random.default_rng(1)
    D = _spd(rng, 3)
    # Points on the ellipsoid boundary: x = r L^{-T} s with |s| = 1 (D = L L^T).
    L = np.linalg.cholesky(D)
    s = rng.normal(size=(20000, 3))
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    x = 1.7 * np.linalg.solve(L.T, s.T).T
    assert np.allclose(weighted_norm(x, D), 1.7)
    reach = axis_reach(1.7, D)
    assert np.all(np.abs(x) <= reach)
    # ... and it is tight: the sampled maximum comes within 1% of it.
    assert np.all(np.abs(x).max(axis=0) >= 0.99 * reach)


def test_half_cell_norm_is_the_largest_corner_distance():
    D = np.array([[2.0, 0.5], [0.5, 1.0]])
    h = np.array([0.2, 0.4])
    rng = np.random.default_rng(2)
    pts = (rng.uniform(-0.5, 0.5, size=(50000, 2))) * h
    assert np.max(weighted_norm(pts, D)) <= half_cell_norm(h, D)
    corner = np.array([0.1, 0.2])
    assert half_cell_norm(h, D) == pytest.approx(np.sqrt(corner @ D @ corner), rel=1e-9)


def test_norm_ratio_against_sampled_ratios():
    rng = np.random.default_rng(3)
    D, Dw = _spd(rng, 2), _spd(rng, 2)
    e = rng.normal(size=(100000, 2))
    ratio = weighted_norm(e, Dw) / weighted_norm(e, D)
    kappa = norm_ratio(D, Dw)
    assert ratio.max() <= kappa and ratio.max() >= 0.999 * kappa


def test_ellipsoid_contains_and_inside_box():
    E = Ellipsoid([[0.0, 0.0], [3.0, 0.0]], np.diag([1.0, 4.0]), 1.0)
    inside = E.contains(np.array([[0.9, 0.0], [0.0, 0.6], [3.0, 0.4]]))
    assert inside.tolist() == [[True, False], [False, False], [False, True]]
    box = Box([-1.0, -1.0], [3.5, 1.0])
    # Ellipsoid 0 spans [-1, 1] x [-0.5, 0.5]: inside (touching); 1 spans [2, 4]: not inside.
    assert E.inside_box(box).tolist() == [False, False]  # touching is refused (reach rounded up)
    assert E.inside_box(Box([-1.01, -1.0], [4.01, 1.0])).tolist() == [True, True]


def test_ellipsoid_rejects_bad_input():
    with pytest.raises(InvalidValueError, match="radius"):
        Ellipsoid([0.0, 0.0], np.eye(2), 0.0)
    with pytest.raises(InvalidValueError, match="positive definite"):
        Ellipsoid([0.0, 0.0], -np.eye(2), 1.0)
    with pytest.raises(ShapeError, match="last dimension 2"):
        Ellipsoid([0.0, 0.0], np.eye(2), 1.0).contains([1.0, 2.0, 3.0])

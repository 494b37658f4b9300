"""Tests of the waypoint layer: roadmap construction (Alg. 1); its value iteration is in test_waypoint_synthesis."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from stochsynth.errors import InvalidValueError
from stochsynth.model import BoxRegion, PolytopeRegion, RegionSet
from stochsynth.model._system import Box
from stochsynth.roadmap import UniformSampler, WaypointTube
from stochsynth.roadmap._waypoints import (
    build_roadmap,
    ellipsoid_in_box,
    ellipsoid_letters,
    shrunk_input_box,
)
from support import crossing_roadmap, free_integrator_2d, integrator_1d

# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------


def points_in_ellipsoid(rng, center, eps, Dw, count, *, boundary_share=0.5):
    """Points of {x : (x-c)^T Dw (x-c) <= eps^2}; a share of them on the boundary."""
    n = len(center)
    d = rng.standard_normal((count, n))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    radius = rng.uniform(size=count) ** (1.0 / n)
    radius[: int(boundary_share * count)] = 1.0
    L = np.linalg.cholesky(np.linalg.inv(Dw))  # x = c + eps L s, |s| <= 1
    return np.asarray(center) + eps * (radius[:, None] * d) @ L.T


# ---------------------------------------------------------------------------------------------
# well-posedness of ellipsoids
# ---------------------------------------------------------------------------------------------


def test_ellipsoid_crossing_a_region_boundary_is_rejected():
    system = integrator_1d()
    regions = RegionSet([BoxRegion("p", [20.0], [30.0])])
    letters, ok = ellipsoid_letters([[19.5], [21.5], [15.0]], 1.0, None, system.C, regions)
    assert ok.tolist() == [False, True, True]
    assert letters[1:].tolist() == [1, 0]
    with pytest.raises(InvalidValueError, match=r"extra waypoint 0 at \[19.5\]"):
        build_roadmap(system, regions, tube=WaypointTube(K=[[-0.5]], steps=1, delta_w=0.1, eps_w=1.0),
                      rng=np.random.default_rng(0), sampler=UniformSampler(samples=0, extra_waypoints=[[19.5]]))


def test_sampled_waypoints_carry_one_letter(delivery_roadmap, delivery_regions):
    roadmap, _, _ = delivery_roadmap
    rng = np.random.default_rng(1)
    box = Box([-20, -20], [5, 5])
    assert roadmap.n_waypoints > 0
    for w in range(roadmap.n_waypoints):
        pts = points_in_ellipsoid(rng, roadmap.points[w], roadmap.eps_w, roadmap.Dw, 200)
        assert np.all(box.contains(pts))
        assert np.all(delivery_regions.label(pts) == roadmap.letters[w])


def test_rejection_of_crossing_samples_is_effective(delivery_system, delivery_regions):
    """Candidates whose ellipsoid crosses a region or leaves X are really dropped."""
    centers = np.array([[-3.5, -3.5], [0.5, -2.0], [-10.0, -10.0], [4.0, 4.0]])
    letters, ok = ellipsoid_letters(centers, 2.6825, None, delivery_system.C, delivery_regions)
    inside_x = ellipsoid_in_box(centers, 2.6825, np.eye(2), delivery_system.states)
    assert (ok & inside_x).tolist() == [False, False, True, False]


def test_one_letter_test_is_sound_for_general_shapes():
    """Random centres, non-identity Dw and C, box and polytope regions: declared well-posed
    ellipsoids never contain two labels."""
    rng = np.random.default_rng(3)
    C = np.array([[1.0, 0.3], [-0.2, 0.8]])
    Dw = np.array([[2.0, 0.4], [0.4, 0.7]])
    regions = RegionSet(
        [
            BoxRegion("a", [0, 0], [2, 1]),
            PolytopeRegion("b", [[1, 1], [-1, 0], [0, -1]], [3.0, 1.0, 1.0]),
        ]
    )
    centers = rng.uniform(-4, 5, size=(400, 2))
    letters, ok = ellipsoid_letters(centers, 0.4, Dw, C, regions)
    assert 50 < ok.sum() < 400  # both outcomes occur
    for c, letter in zip(centers[ok], letters[ok]):
        pts = points_in_ellipsoid(rng, c, 0.4, Dw, 100)
        assert np.all(regions.label(pts @ C.T) == letter)


def test_exact_ball_box_disjointness_beats_face_normals():
    """Near a corner the face-normal test cannot separate, the exact distance test can."""
    C = np.eye(2)
    center = [[1.8, 1.8]]  # distance to the corner (1, 1) is 1.131 > 1
    box = RegionSet([BoxRegion("a", [0, 0], [1, 1])])
    poly = RegionSet([BoxRegion("a", [0, 0], [1, 1]).as_polytope()])
    assert ellipsoid_letters(center, 1.0, None, C, box)[1].tolist() == [True]
    assert ellipsoid_letters(center, 1.0, None, C, poly)[1].tolist() == [False]


# ---------------------------------------------------------------------------------------------
# input shrinking
# ---------------------------------------------------------------------------------------------


def test_shrunk_inputs_keep_tracking_input_in_u():
    rng = np.random.default_rng(5)
    U = Box([-2.0, -1.0], [3.0, 1.5])
    K = np.array([[-0.8, 0.3], [0.1, -0.5]])
    Dw = np.array([[1.5, 0.2], [0.2, 0.9]])
    eps = 0.7
    V = shrunk_input_box(U, K, eps, Dw)
    devs = points_in_ellipsoid(rng, [0.0, 0.0], eps, Dw, 2000)
    corners = V.vertices()
    u = corners[:, None, :] + devs @ K.T
    assert np.all(U.contains(u.reshape(-1, 2), margin=-1e-12))
    # tight: some boundary deviation reaches the border of U from a corner of V
    assert np.max(u[..., 0]) > U.upper[0] - 1e-2


def test_tracking_inputs_along_edges_stay_in_u(delivery_roadmap):
    roadmap, _, _ = delivery_roadmap
    rng = np.random.default_rng(11)
    U = Box([-5, -5], [5, 5])
    edges = roadmap.edges
    assert len(edges) > 0
    for e in range(len(edges)):
        for k in range(roadmap.steps):
            x = points_in_ellipsoid(rng, edges.states[e, k], roadmap.eps_w, roadmap.Dw, 100)
            u = edges.inputs[e, k] + (x - edges.states[e, k]) @ roadmap.K.T
            assert np.all(U.contains(u, margin=-1e-9))


def test_edges_are_nominal_paths(delivery_roadmap, delivery_system):
    roadmap, _, _ = delivery_roadmap
    e = roadmap.edges
    z_next = e.states[:, :-1] @ delivery_system.A.T + e.inputs @ delivery_system.B.T
    np.testing.assert_allclose(z_next, e.states[:, 1:], atol=1e-9)
    np.testing.assert_allclose(e.states[:, 0], roadmap.points[e.source], atol=1e-12)
    np.testing.assert_allclose(e.states[:, -1], roadmap.points[e.target], atol=1e-6)
    np.testing.assert_array_equal(e.letters[:, -1], roadmap.letters[e.target])
    assert set(roadmap.graph.edges) == set(zip(e.source.tolist(), e.target.tolist()))


def test_edge_tubes_carry_their_letters(delivery_roadmap, delivery_regions, delivery_system):
    roadmap, _, _ = delivery_roadmap
    rng = np.random.default_rng(12)
    e = roadmap.edges
    for i in range(len(e)):
        for k in range(1, roadmap.steps + 1):
            x = points_in_ellipsoid(rng, e.states[i, k], roadmap.eps_w, roadmap.Dw, 60)
            assert np.all(delivery_system.states.contains(x))
            assert np.all(delivery_regions.label(x) == e.letters[i, k - 1])


def test_qp_fallback_only_adds_edges(delivery_system, delivery_regions):
    tube = WaypointTube(K=-1.4 * np.eye(2), steps=3, delta_w=1e-4, eps_w=2.6825)
    with_qp = build_roadmap(delivery_system, delivery_regions, tube=tube, rng=np.random.default_rng(4),
                            sampler=UniformSampler(400, max_rounds=1))
    lp_only = build_roadmap(delivery_system, delivery_regions, tube=tube, rng=np.random.default_rng(4),
                            sampler=UniformSampler(400, max_rounds=1, qp_fallback=False))
    pairs = lambda r: set(zip(r.edges.source.tolist(), r.edges.target.tolist()))  # noqa: E731
    assert pairs(lp_only) < pairs(with_qp)
    extra = [i for i, st in enumerate(zip(with_qp.edges.source, with_qp.edges.target))
             if tuple(int(a) for a in st) not in pairs(lp_only)]
    e = with_qp.edges
    z_next = e.states[extra, :-1] @ delivery_system.A.T + e.inputs[extra] @ delivery_system.B.T
    np.testing.assert_allclose(z_next, e.states[extra, 1:], atol=1e-9)
    assert np.all(np.abs(e.inputs[extra]) <= 5 - 1.4 * 2.6825 + 1e-9)


# ---------------------------------------------------------------------------------------------
# edges through regions and hand-checkable values
# ---------------------------------------------------------------------------------------------


def test_edge_through_a_region_carries_its_letter():
    regions, roadmap = crossing_roadmap()
    p, g = 1 << regions.atoms.index("p"), 1 << regions.atoms.index("g")
    e = roadmap.edges
    forward = np.flatnonzero((e.source == 0) & (e.target == 1))
    assert forward.size == 1
    np.testing.assert_allclose(e.states[forward[0], :, 0], [5.0, 15.0, 25.0], atol=1e-9)
    assert e.letters[forward[0]].tolist() == [p, g]
    backward = np.flatnonzero((e.source == 1) & (e.target == 0))
    assert e.letters[backward[0]].tolist() == [p, 0]


# ---------------------------------------------------------------------------------------------
# resampling and connectivity
# ---------------------------------------------------------------------------------------------


def test_resampling_reaches_strong_connectivity_within_bound():
    system, regions = free_integrator_2d()
    tube = WaypointTube(K=-0.5 * np.eye(2), steps=1, delta_w=0.01, eps_w=0.3)
    one = build_roadmap(system, regions, tube=tube, rng=np.random.default_rng(2), sampler=UniformSampler(4, max_rounds=1))
    assert one.rounds == 1 and not one.strongly_connected and one.n_components > 1
    many = build_roadmap(system, regions, tube=tube, rng=np.random.default_rng(2), sampler=UniformSampler(4, max_rounds=30))
    assert 1 < many.rounds <= 30
    assert many.strongly_connected and many.n_components == 1
    assert nx.is_strongly_connected(many.graph)
    assert many.n_candidates == 4 * many.rounds
    # the first round's waypoints are kept: the same rng gives the same first samples
    np.testing.assert_array_equal(many.points[: one.n_waypoints], one.points)


def test_connectivity_is_reported_not_forced(delivery_system, delivery_regions, delivery_roadmap):
    roadmap, _, _ = delivery_roadmap
    # the paper: "due to the large set E, we cannot obtain a strongly connected graph"
    assert roadmap.rounds == 3 and not roadmap.strongly_connected
    assert roadmap.n_components == nx.number_strongly_connected_components(roadmap.graph) > 1
    once = build_roadmap(delivery_system, delivery_regions,
                         tube=WaypointTube(K=-1.4 * np.eye(2), steps=3, delta_w=1e-4, eps_w=2.6825),
                         rng=np.random.default_rng(7),
                         sampler=UniformSampler(samples=48, max_rounds=3, require_strongly_connected=False))
    assert once.rounds == 1



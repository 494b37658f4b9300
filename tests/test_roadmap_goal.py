"""Goal-directed roadmaps, per-step tube radii and the affine term (heterogeneous-layers issue)."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from stochsynth.errors import InvalidValueError, ShapeError
from stochsynth.model import BoxRegion, RegionSet
from stochsynth.model._system import Box, LinearStochasticSystem
from stochsynth.roadmap import GoalSampler, UniformSampler, WaypointTube, build_roadmap
from stochsynth.similarity import waypoint_bound, waypoint_gain
from stochsynth.spec import scltl_to_dfa
from stochsynth.synthesis import SynthesisProblem, synthesize
from support import PHI_PD

ENTRY = Box([-9.0, -5.0], [5.0, 3.0])  # the gridded box of sec. 7.3
#: The covariance tube of the delivery case (K = -1.4 I, n_s = 3, Delta_w = 1e-4, eps_w computed).
COVARIANCE = WaypointTube(K=-1.4 * np.eye(2), steps=3, delta_w=1e-4, tube="covariance")
STARTS = np.array([[-15.0, -15.0], [-19.0, 4.0], [3.0, -19.0], [-12.0, -5.0], [0.0, -12.0], [-10.0, 3.0]])


def delivery_system(offset=None):
    return LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), 0.5 * np.eye(2),
                                  states=([-20, -20], [5, 5]), inputs=([-5, -5], [5, 5]), offset=offset)


def delivery_regions():
    return RegionSet([
        BoxRegion("p1", [-4, -4], [-3, -3]), BoxRegion("p2", [0, 0], [1, 2.5]),
        BoxRegion("p3", [3, -2], [5, -0.5]), BoxRegion("p4", [0, -4], [1, 0]),
    ])


def points_in_ellipsoid(rng, center, eps, Dw, count):
    """Points of {x : (x-c)^T Dw (x-c) <= eps^2}, half of them on the boundary."""
    n = len(center)
    d = rng.standard_normal((count, n))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    radius = rng.uniform(size=count) ** (1.0 / n)
    radius[: count // 2] = 1.0
    L = np.linalg.cholesky(np.linalg.inv(Dw))
    return np.asarray(center) + eps * (radius[:, None] * d) @ L.T


@pytest.fixture(scope="module")
def goal_roadmap():
    system, regions = delivery_system(), delivery_regions()
    dfa = scltl_to_dfa(PHI_PD, atoms=regions.atoms)
    roadmap = build_roadmap(system, regions, dfa, tube=COVARIANCE, rng=np.random.default_rng(0),
                            sampler=GoalSampler(samples=48, entry_box=ENTRY, max_rounds=40))
    return system, regions, dfa, roadmap


# ---------------------------------------------------------------------------------------------
# goal-directed construction
# ---------------------------------------------------------------------------------------------


def test_entry_waypoints_fit_in_the_gridded_box(goal_roadmap):
    system, regions, _, roadmap = goal_roadmap
    assert roadmap.stats.n_seeds == 12 and roadmap.stats.sampler == "goal"
    reach = roadmap.eps_w * np.sqrt(np.diag(np.linalg.inv(roadmap.Dw)))
    inside = np.all((roadmap.points - reach >= ENTRY.lower) & (roadmap.points + reach <= ENTRY.upper), axis=1)
    np.testing.assert_array_equal(inside, roadmap.goal)
    assert roadmap.goal[:12].all()
    # the entry waypoints are spread: no two closer than one radius
    seeds = roadmap.points[:12]
    d = np.linalg.norm(seeds[:, None] - seeds[None], axis=-1) + np.eye(12) * 1e9
    assert d.min() > 0.3 * roadmap.eps_w


def test_every_waypoint_reaches_an_entry_waypoint(goal_roadmap):
    _, _, _, roadmap = goal_roadmap
    goal = set(np.flatnonzero(roadmap.goal).tolist())
    reversed_graph = roadmap.graph.reverse(copy=True)
    connected = set(goal)
    for g in goal:
        connected |= nx.descendants(reversed_graph, g)
    assert connected == set(range(roadmap.n_waypoints))
    assert roadmap.goal_connected.all()


def test_coverage_statistics_are_what_they_say(goal_roadmap):
    system, _, _, roadmap = goal_roadmap
    per_axis = 50
    axes = [-20 + (np.arange(per_axis) + 0.5) * 25 / per_axis] * 2
    lattice = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
    covered = roadmap.contains(lattice)[:, roadmap.goal_connected].any(axis=1)
    assert roadmap.stats.coverage == pytest.approx(covered.mean())
    outside = ~ENTRY.contains(lattice)
    assert roadmap.stats.coverage_outside_entry_box == pytest.approx(covered[outside].mean())
    # lattice points that no one-letter ellipsoid inside X can cover exist (corners of X, next to
    # p2 above the box); the rest of the outside is covered
    assert roadmap.stats.coverage_outside_entry_box > 0.95
    assert np.all(roadmap.contains(STARTS)[:, roadmap.goal_connected].any(axis=1))


def test_goal_edges_are_well_posed_with_their_tube_radii(goal_roadmap):
    """Every tube E_{rho_k}(z_k) lies in X and carries the edge's letter; every tracking input
    v_k + K (x - z_k) over E_{rho_k}(z_k) lies in U; the nominal path follows the dynamics."""
    system, regions, _, roadmap = goal_roadmap
    rng = np.random.default_rng(3)
    e, radii = roadmap.edges, roadmap.tube_radii
    assert radii[1] > radii[0] == radii[-1] == roadmap.eps_w
    np.testing.assert_allclose(e.states[:, 1:], e.states[:, :-1] @ system.A.T + e.inputs @ system.B.T, atol=1e-9)
    miss = np.sqrt(np.einsum("ei,ij,ej->e", e.states[:, -1] - roadmap.points[e.target], roadmap.Dw,
                             e.states[:, -1] - roadmap.points[e.target]))
    assert np.all(miss <= roadmap.endpoint_slack) and roadmap.endpoint_slack < 1e-8
    for i in rng.choice(len(e), size=min(150, len(e)), replace=False):
        for k in range(roadmap.steps + 1):
            x = points_in_ellipsoid(rng, e.states[i, k], radii[k], roadmap.Dw, 40)
            assert np.all(system.states.contains(x))
            if k:
                assert np.all(regions.label(x) == e.letters[i, k - 1])
            if k < roadmap.steps:
                u = e.inputs[i, k] + (x - e.states[i, k]) @ roadmap.K.T
                assert np.all(system.inputs.contains(u, margin=-1e-9))


def test_waypoint_values_from_far_start_states_with_a_reachable_goal_region():
    """Waypoints alone, phi = F p5 with P5 = [-9, -3] x [-5, 3] (the region of sec. 3's second
    experiment), small noise (Bw = 0.05 I) so that a tube can jump from outside P5 to inside it
    in one step.  Goal waypoints sit inside P5; every start state is covered and certified with
    at least (1 - Delta_w)^(n_s * edges) along its route."""
    system = LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), 0.05 * np.eye(2),
                                    states=([-20, -20], [5, 5]), inputs=([-5, -5], [5, 5]))
    regions = RegionSet([BoxRegion("p5", [-9, -5], [-3, 3])])
    dfa = scltl_to_dfa("F p5", atoms=regions.atoms)
    roadmap = build_roadmap(system, regions, dfa, tube=COVARIANCE, rng=np.random.default_rng(1),
                            sampler=GoalSampler(samples=48, start_states=STARTS, max_rounds=30))
    assert roadmap.stats.start_states_covered == (True,) * len(STARTS)
    assert roadmap.goal.any() and np.all(roadmap.letters[roadmap.goal] == 1)
    result = synthesize(SynthesisProblem(system, dfa, regions, roadmap=roadmap), progress=False)
    assert result.certified  # the covariance tube's radii are recomputed and verified
    p = np.array([result.probability(x) for x in STARTS])
    hops = nx.multi_source_dijkstra_path_length(roadmap.graph.reverse(copy=True),
                                                set(np.flatnonzero(roadmap.goal).tolist()))
    longest = max(hops.values())
    assert 0 < longest <= 30
    assert np.all(p >= (1 - 1e-4) ** (3 * longest) - 1e-12)


def test_waypoints_only_delivery_has_no_goal_waypoints():
    """phi_PD's regions are too small to hold an ellipsoid: no goal waypoint, nothing grown."""
    system, regions = delivery_system(), delivery_regions()
    dfa = scltl_to_dfa(PHI_PD, atoms=regions.atoms)
    roadmap = build_roadmap(system, regions, dfa, tube=COVARIANCE, rng=np.random.default_rng(0),
                            sampler=GoalSampler(samples=48))
    assert roadmap.stats.stop_reason == "no_seeds"
    assert roadmap.n_waypoints == 0 and roadmap.coverage == 0.0


def test_start_states_become_waypoints():
    """Start states one edge away from the entry waypoints are offered first and accepted; with
    include_start_states=False they are only covered."""
    system, regions = delivery_system(), delivery_regions()
    dfa = scltl_to_dfa(PHI_PD, atoms=regions.atoms)
    starts = np.array([[-10.0, -1.0], [-10.5, 1.0]])  # well-posed centres left of the box
    kwargs = dict(tube=COVARIANCE, rng=np.random.default_rng(2))
    sampler = dict(samples=32, entry_box=ENTRY, start_states=starts, max_rounds=30)
    roadmap = build_roadmap(system, regions, dfa, sampler=GoalSampler(**sampler), **kwargs)
    assert roadmap.stats.stop_reason == "covered" and roadmap.stats.rounds == 1
    for s in starts:
        hits = np.flatnonzero(np.all(np.isclose(roadmap.points, s), axis=1))
        assert hits.size == 1 and roadmap.goal_connected[hits[0]]
    kwargs["rng"] = np.random.default_rng(2)
    other = build_roadmap(system, regions, dfa, sampler=GoalSampler(include_start_states=False, **sampler), **kwargs)
    assert other.stats.start_states_covered == (True, True)
    assert not np.any(np.all(np.isclose(other.points[:, None], starts[None]), axis=-1))


def test_auto_gain_and_stationary_shape_in_the_roadmap():
    system, regions = delivery_system(), delivery_regions()
    tube = WaypointTube(K="auto", steps=3, delta_w=1e-4, Dw="stationary", tube="covariance")
    roadmap = build_roadmap(system, regions, tube=tube, rng=np.random.default_rng(0),
                            sampler=UniformSampler(samples=20, max_rounds=1))
    K = waypoint_gain(system, delta_w=1e-4, steps=3, tube="covariance")
    np.testing.assert_allclose(roadmap.K, K)
    np.testing.assert_allclose(roadmap.Dw, np.eye(2), atol=1e-9)  # isotropic case
    prec = waypoint_bound(system, K, 1e-4, tube="covariance", steps=3, Dw=roadmap.Dw)
    np.testing.assert_allclose(roadmap.tube_radii, prec.tube_radii)


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(sampler="goal"), InvalidValueError, "sampler must be a UniformSampler or a GoalSampler"),
        (dict(tube="covariance"), InvalidValueError, "tube must be a WaypointTube"),
        (dict(sampler=GoalSampler(4, entry_box=([0.0], [1.0]))), ShapeError, "entry_box must have dimension 2"),
        (dict(sampler=GoalSampler(4, start_states=[[0.0, 1.0, 2.0]])), ShapeError, "start_states must have shape"),
        (dict(tube=WaypointTube(K=np.eye(3), steps=3, delta_w=1e-4)), ShapeError, r"K must have shape \(2, 2\)"),
        (dict(tube=WaypointTube(K=-1.4 * np.eye(2), steps=3, delta_w=1e-4, Dw=np.eye(3))), ShapeError,
         r"Dw must have shape \(2, 2\)"),
    ],
)
def test_bad_roadmap_options(kwargs, error, message):
    """The tube's own options are checked when it is made (tests/test_roadmap_tube.py)."""
    system, regions = delivery_system(), delivery_regions()
    base = dict(tube=COVARIANCE, sampler=UniformSampler(4), rng=np.random.default_rng(0))
    base.update(kwargs)
    with pytest.raises(error, match=message):
        build_roadmap(system, regions, **base)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(goal_bias=1.5), "goal_bias must lie in"),
        (dict(n_entry=0), "n_entry must be an integer >= 1"),
        (dict(patience=0.5), "patience must be an integer"),
        (dict(samples=-1), "samples must be an integer >= 0"),
        (dict(max_rounds=0), "max_rounds must be an integer >= 1"),
        (dict(coverage_points=0), "coverage_points must be an integer >= 1"),
    ],
)
def test_bad_sampler_options_are_refused_when_the_sampler_is_made(kwargs, message):
    with pytest.raises(InvalidValueError, match=message):
        GoalSampler(**{"samples": 4, **kwargs})
    if "goal_bias" not in kwargs and "n_entry" not in kwargs and "patience" not in kwargs:
        with pytest.raises(InvalidValueError, match=message):
            UniformSampler(**{"samples": 4, **kwargs})


# ---------------------------------------------------------------------------------------------
# the affine term
# ---------------------------------------------------------------------------------------------


def test_nominal_paths_use_the_affine_term():
    c = np.array([0.4, -0.3])
    system, regions = delivery_system(offset=c), delivery_regions()
    roadmap = build_roadmap(system, regions, tube=COVARIANCE, rng=np.random.default_rng(5),
                            sampler=UniformSampler(samples=40, max_rounds=1))
    e = roadmap.edges
    assert len(e) > 20
    np.testing.assert_allclose(e.states[:, 1:], e.states[:, :-1] @ system.A.T + e.inputs @ system.B.T + c, atol=1e-9)
    np.testing.assert_allclose(e.states[:, -1], roadmap.points[e.target], atol=1e-6)
    # without c the same inputs miss the target by sum_j A^j c = 2.71 c
    no_c = e.states[:, 0]
    for k in range(3):
        no_c = no_c @ system.A.T + e.inputs[:, k] @ system.B.T
    miss = np.linalg.norm(no_c - roadmap.points[e.target], axis=1)
    np.testing.assert_allclose(miss, np.linalg.norm(2.71 * c), rtol=1e-9)


def test_tracking_with_the_affine_term_stays_in_the_tubes():
    """Monte Carlo on the true model x+ = A x + B u + c + Bw w from worst-case boundary starts:
    the share of runs leaving a tube of an edge is at most 1 - (1 - Delta_w)^n_s (+ 4 s.e.)."""
    c = np.array([0.4, -0.3])
    delta = 0.02
    system, regions = delivery_system(offset=c), delivery_regions()
    tube = WaypointTube(K=-1.4 * np.eye(2), steps=3, delta_w=delta, tube="covariance")
    roadmap = build_roadmap(system, regions, tube=tube, rng=np.random.default_rng(6),
                            sampler=UniformSampler(samples=30, max_rounds=1))
    rng = np.random.default_rng(7)
    e, radii, runs = roadmap.edges, roadmap.tube_radii, 50_000
    allowed = 1 - (1 - delta) ** 3
    for i in rng.choice(len(e), size=4, replace=False):
        for angle in (0.0, 2.0, 4.0):
            x = np.tile(e.states[i, 0] + radii[0] * np.array([np.cos(angle), np.sin(angle)]), (runs, 1))
            out = np.zeros(runs, bool)
            for k in range(3):
                u = e.inputs[i, k] + (x - e.states[i, k]) @ roadmap.K.T
                x = system.step(x, u, rng.standard_normal((runs, 2)))
                out |= np.linalg.norm(x - e.states[i, k + 1], axis=1) > radii[k + 1]
            assert out.mean() <= allowed + 4 * np.sqrt(allowed * (1 - allowed) / runs)

"""Tests of stochsynth.report: figure structure, region drawing, PNG files, bad input."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402  (only to check that no pyplot figure is created)
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.collections import LineCollection, QuadMesh  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Ellipse, Polygon, Rectangle  # noqa: E402

from stochsynth.abstraction import Grid, InputGrid, build_abstraction  # noqa: E402
from stochsynth.errors import InvalidValueError, ShapeError  # noqa: E402
from stochsynth.model import BoxRegion, PolytopeRegion, RegionSet  # noqa: E402
from stochsynth.model._system import LinearStochasticSystem  # noqa: E402
from stochsynth.report import (  # noqa: E402
    draw_regions,
    plot_switching,
    plot_trajectories,
    plot_values,
    plot_waypoints,
    save_all,
)
from stochsynth.roadmap import UniformSampler, WaypointTube
from stochsynth.roadmap._waypoints import build_roadmap  # noqa: E402
from stochsynth.spec import scltl_to_dfa  # noqa: E402
from stochsynth.synthesis import GridLayers, SynthesisProblem, Tolerance, synthesize  # noqa: E402
from support import PHI_PD, solve_grid  # noqa: E402

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


# ---------------------------------------------------------------------------------------------
# fixtures: a small package-delivery case, run through the real pipeline
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def regions():
    return RegionSet(
        [
            BoxRegion("p1", [-4, -4], [-3, -3]),
            BoxRegion("p2", [0, 0], [1, 2.5]),
            BoxRegion("p3", [3, -2], [5, -0.5]),
            BoxRegion("p4", [0, -4], [1, 0]),
        ]
    )


@pytest.fixture(scope="module")
def dfa(regions):
    return scltl_to_dfa(PHI_PD, atoms=regions.atoms)


def pd_system():
    return LinearStochasticSystem(
        0.9 * np.eye(2), 0.5 * np.eye(2), 0.5 * np.eye(2),
        states=([-10, -6], [5, 4]), inputs=([-5, -5], [5, 5]),
    )


@pytest.fixture(scope="module")
def abstraction():
    system = pd_system()
    return build_abstraction(system, Grid(system.states, (40, 40)), InputGrid.from_box(system.inputs, 3))


@pytest.fixture(scope="module")
def result(regions, dfa, abstraction):
    """Two homogeneous layers on a 40 x 40 grid with 3 x 3 inputs (delta given explicitly)."""
    return solve_grid(abstraction, dfa, regions, eps=[0.2, 0.05], delta=[[0.005, 0.05], [0.005, 0.05]],
                      termination=Tolerance(max_sweeps=60))


@pytest.fixture(scope="module")
def roadmap_and_values(regions, dfa):
    """A strongly connected roadmap with tilted ellipsoids (non-diagonal Dw)."""
    system = pd_system()
    tube = WaypointTube(K=-1.4 * np.eye(2), steps=3, delta_w=1e-3, eps_w=0.3, Dw=np.array([[1.0, 0.3], [0.3, 0.6]]))
    roadmap = build_roadmap(system, regions, dfa, tube=tube, rng=np.random.default_rng(1),
                            sampler=UniformSampler(samples=40, max_rounds=1, extra_waypoints=[[-3.5, -3.5], [4.0, -1.25]]))
    assert len(roadmap.edges) > 0
    res = synthesize(SynthesisProblem(system, dfa, regions, roadmap=roadmap), progress=False)
    return roadmap, res.values.waypoint


@pytest.fixture(scope="module")
def runs():
    """Random-walk trajectories (runs, T+1, 2) with a stopped run (NaN tail)."""
    rng = np.random.default_rng(3)
    X = np.cumsum(rng.normal(scale=0.6, size=(70, 25, 2)), axis=1) + np.array([-5.0, -3.0])
    X[0, 10:] = np.nan
    return X, np.arange(70) % 3 != 0


@pytest.fixture(autouse=True)
def no_pyplot_figures():
    before = set(plt.get_fignums())
    yield
    assert set(plt.get_fignums()) == before, "a plot function created a pyplot figure"


def live_states(dfa):
    return np.flatnonzero(~(np.asarray(dfa.accepting_mask) | np.asarray(dfa.trap_mask)))


def panels(fig):
    """The map axes (colour-bar axes excluded)."""
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]


def colorbars(fig):
    return [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]


def region_texts(ax):
    return sorted(t.get_text() for t in ax.texts)


# ---------------------------------------------------------------------------------------------
# plot_values
# ---------------------------------------------------------------------------------------------


def test_plot_values_grid_of_states_and_layers(result, dfa):
    fig = plot_values(result)
    n_rows, n_cols = live_states(dfa).size, result.problem.grid.n_layers + 1
    assert isinstance(fig, Figure)
    assert len(panels(fig)) == n_rows * n_cols
    assert len(colorbars(fig)) == 1
    bar = colorbars(fig)[0]
    assert bar.get_ylabel() == "satisfaction probability"
    assert bar.get_ylim() == pytest.approx((0.0, 1.0))
    assert "satisfaction probability" in fig.get_suptitle()
    for ax in panels(fig):
        assert ax.get_title() and ax.get_xlabel() == "x1" and ax.get_ylabel() == "x2"
        assert ax.get_aspect() == 1.0
        assert region_texts(ax) == ["p1", "p2", "p3", "p4"]
        assert sum(isinstance(p, Rectangle) for p in ax.patches) == 4
        (mesh,) = [c for c in ax.collections if isinstance(c, QuadMesh)]
        assert mesh.get_clim() == (0.0, 1.0)
    assert panels(fig)[n_cols - 1].get_title().endswith("best layer")


def test_plot_values_maps_cells_to_their_centres(result, dfa):
    """The mesh holds V[layer, q] with x1 along the horizontal axis."""
    q = int(live_states(dfa)[0])
    fig = plot_values(result, layer=1, dfa_state=dfa.states[q])
    (ax,) = panels(fig)
    assert "layer 2" in ax.get_title() and f"q = {dfa.states[q]}" in ax.get_title()
    (mesh,) = [c for c in ax.collections if isinstance(c, QuadMesh)]
    expected = result.values.grid[1, q].reshape(result.grid.cells).T
    np.testing.assert_allclose(np.asarray(mesh.get_array()).reshape(expected.shape), expected)
    coords = mesh.get_coordinates()  # cell edges, shape (ny + 1, nx + 1, 2)
    np.testing.assert_allclose(coords[0, 0], result.grid.box.lower)
    np.testing.assert_allclose(coords[-1, -1], result.grid.box.upper)


def test_plot_values_rejects_unknown_layer_and_state(result):
    with pytest.raises(InvalidValueError, match="layer index 5"):
        plot_values(result, layer=5)
    with pytest.raises(InvalidValueError, match="'nope' is not a DFA state"):
        plot_values(result, dfa_state="nope")


def test_plot_values_rejects_a_layer_or_state_that_is_not_an_int(result):
    with pytest.raises(InvalidValueError, match=r"^layer must be an int index, got 1\.0$"):
        plot_values(result, layer=1.0)
    with pytest.raises(InvalidValueError, match=r"^dfa_state must be a state name or an int index, got True$"):
        plot_values(result, dfa_state=True)


def test_plot_values_1d_is_a_line_plot():
    system = LinearStochasticSystem([[0.8]], [[1.0]], [[0.3]], states=([0.0], [10.0]), inputs=([-2.0], [2.0]))
    regions = RegionSet([BoxRegion("goal", [7.0], [9.0])])
    dfa = scltl_to_dfa("F goal", atoms=regions.atoms)
    abstraction = build_abstraction(system, Grid(system.states, 50), InputGrid.from_box(system.inputs, 5))
    res = solve_grid(abstraction, dfa, regions, eps=0.05, delta=0.01, termination=Tolerance(max_sweeps=40))
    fig = plot_values(res)
    (ax,) = fig.axes
    assert ax.get_xlabel() == "x1" and ax.get_ylabel() == "satisfaction probability"
    assert ax.get_title() and len(ax.get_lines()) == 1
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), res.values.grid[0, live_states(dfa)[0]])
    assert region_texts(ax) == ["goal"]


def test_plot_values_of_a_3d_grid_is_a_slice_through_x0():
    system = LinearStochasticSystem(
        0.5 * np.eye(3), np.eye(3), 0.2 * np.eye(3), states=([0, 0, 0], [1, 1, 1]), inputs=([-1] * 3, [1] * 3)
    )
    regions = RegionSet([BoxRegion("goal", [0.5, 0.5, 0.5], [1, 1, 1])])
    dfa = scltl_to_dfa("F goal", atoms=regions.atoms)
    abstraction = build_abstraction(system, Grid(system.states, (4, 5, 6)), InputGrid.from_box(system.inputs, 2))
    res = solve_grid(abstraction, dfa, regions, eps=0.0, delta=0.0, termination=Tolerance(max_sweeps=5))
    x0 = np.array([0.1, 0.75, 0.3])  # cell index 3 of the 5 along x2
    fig = plot_values(res, axes=(0, 2), through=x0)
    (ax,) = panels(fig)
    assert ax.get_xlabel() == "x1" and ax.get_ylabel() == "x3" and "x2=0.7" in ax.get_title()
    (mesh,) = [c for c in ax.collections if isinstance(c, QuadMesh)]
    q = int(live_states(dfa)[0])
    expected = res.values.grid[0, q].reshape(4, 5, 6)[:, 3, :].T
    np.testing.assert_allclose(np.asarray(mesh.get_array()).reshape(6, 4), expected)
    assert region_texts(ax) == ["goal"]  # x2 = 0.7 lies in the goal's [0.5, 1]: the slice meets it
    with pytest.raises(InvalidValueError, match="axes must be 2 distinct state axes"):
        plot_values(res, axes=(0, 0))


def test_save_all_slices_a_4d_result_on_the_output_axes(tmp_path):
    A = np.diag([0.6, 0.7, 0.5, 0.4])
    system = LinearStochasticSystem(A, np.eye(4), 0.1 * np.eye(4), C=np.eye(4)[:2],
                                    states=([0.0] * 4, [1.0] * 4), inputs=([-0.5] * 4, [0.5] * 4))
    regions = RegionSet([BoxRegion("band", [0.3, 0.3], [0.7, 0.7])])
    dfa = scltl_to_dfa("G<=2 band", atoms=regions.atoms)
    abstraction = build_abstraction(system, Grid(system.states, (6, 5, 3, 3)), InputGrid.from_box(system.inputs, 2))
    res = solve_grid(abstraction, dfa, regions, eps=0.0, delta=0.0, horizon=3)
    x = np.random.default_rng(0).uniform(0.3, 0.7, size=(5, 4, 4))
    paths = save_all(tmp_path, result=res, trajectories=x, x0=np.full(4, 0.5))
    assert [p.name for p in paths] == ["values.png", "trajectories.png"]
    fig = plot_values(res, through=np.full(4, 0.5))
    ax = panels(fig)[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x1", "x2")  # the axes the output map reads
    assert region_texts(ax) == ["band"]


# ---------------------------------------------------------------------------------------------
# plot_switching
# ---------------------------------------------------------------------------------------------


def test_plot_switching_panels_and_legend(result, dfa):
    fig = plot_switching(result)
    live = live_states(dfa)
    axes = panels(fig)
    assert len(axes) == live.size * result.problem.grid.n_layers
    assert fig.get_suptitle().startswith("Switching strategy")
    for k, ax in enumerate(axes):
        i = k % result.problem.grid.n_layers
        assert f"current layer {i + 1}" in ax.get_title()
        assert ax.get_xlabel() == "x1" and ax.get_ylabel() == "x2"
        labels = [t.get_text() for t in ax.get_legend().get_texts()]
        assert labels[:2] == [f"$s_{{{i + 1}1}}$: to layer 1", f"$s_{{{i + 1}2}}$: to layer 2"]
        assert region_texts(ax) == ["p1", "p2", "p3", "p4"]
    q, i = int(live[-1]), 0
    (mesh,) = [c for c in axes[(live.size - 1) * result.problem.grid.n_layers + i].collections if isinstance(c, QuadMesh)]
    data = np.ma.asarray(mesh.get_array()).reshape(result.grid.cells[::-1])
    chosen = result.policy.at(0).grid_layer[i, q].reshape(result.grid.cells).T
    positive = result.values.grid[i, q].reshape(result.grid.cells).T > 0
    np.testing.assert_array_equal(np.ma.getmaskarray(data), ~positive)
    np.testing.assert_array_equal(data.compressed(), chosen[positive])


# ---------------------------------------------------------------------------------------------
# plot_waypoints
# ---------------------------------------------------------------------------------------------


def test_plot_waypoints_ellipsoids_edges_and_regions(roadmap_and_values, regions):
    roadmap, values = roadmap_and_values
    fig = plot_waypoints(roadmap, values, dfa_state=0, regions=regions, grid_box=([-10, -6], [5, 4]))
    (ax,) = panels(fig)
    assert len(colorbars(fig)) == 1
    assert "Waypoint roadmap" in ax.get_title()
    assert ax.get_xlabel() == "x1" and ax.get_ylabel() == "x2" and ax.get_aspect() == 1.0
    ellipses = [p for p in ax.patches if isinstance(p, Ellipse)]
    assert len(ellipses) == roadmap.n_waypoints
    # 4 regions + the dashed outline of the gridded sub-box
    rectangles = [p for p in ax.patches if isinstance(p, Rectangle)]
    assert len(rectangles) == 5 and region_texts(ax) == ["p1", "p2", "p3", "p4"]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["gridded sub-box"]
    (paths,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(paths.get_segments()) == len(roadmap.edges)
    np.testing.assert_allclose(paths.get_segments()[0], roadmap.edges.states[0])
    # colours follow the bound of DFA state 0
    cmap = matplotlib.colormaps["viridis"]
    for w in (0, roadmap.n_waypoints - 1):
        np.testing.assert_allclose(ellipses[w].get_facecolor()[:3], cmap(values[0, w])[:3])
    # the ellipse boundary is {x : (x - x_w)^T Dw (x - x_w) = eps_w^2}
    e = ellipses[0]
    t = np.linspace(0.0, 2.0 * np.pi, 17)
    boundary = e.get_patch_transform().transform(np.column_stack([np.cos(t), np.sin(t)]))
    d = boundary - roadmap.points[0]
    np.testing.assert_allclose(np.einsum("ki,ij,kj->k", d, roadmap.Dw, d), roadmap.eps_w**2, rtol=1e-6)


def test_plot_waypoints_without_values_has_no_colorbar(roadmap_and_values):
    roadmap, _ = roadmap_and_values
    fig = plot_waypoints(roadmap)
    assert len(fig.axes) == 1 and not colorbars(fig)


def test_plot_waypoints_checks_values_shape(roadmap_and_values):
    roadmap, values = roadmap_and_values
    with pytest.raises(ShapeError, match="waypoint values must have shape"):
        plot_waypoints(roadmap, values[:, :-1])
    with pytest.raises(InvalidValueError, match="dfa_state"):
        plot_waypoints(roadmap, values, dfa_state=99)


# ---------------------------------------------------------------------------------------------
# plot_trajectories
# ---------------------------------------------------------------------------------------------


def test_plot_trajectories_colours_and_markers(runs, regions):
    X, sat = runs
    fig = plot_trajectories(X, regions=regions, satisfied=sat, box=([-20, -20], [5, 5]), max_runs=30)
    (ax,) = fig.axes
    assert "30 of 70 runs" in ax.get_title()
    assert ax.get_xlabel() == "x1" and ax.get_ylabel() == "x2" and ax.get_aspect() == 1.0
    assert ax.get_xlim() == (-20.0, 5.0)
    (lines,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    segments = lines.get_segments()
    assert len(segments) == 30 and len(segments[0]) == 10  # NaN tail of run 0 dropped
    colours = lines.get_colors()
    green, red = matplotlib.colors.to_rgba("tab:green"), matplotlib.colors.to_rgba("tab:red")
    assert sum(np.allclose(c[:3], green[:3]) for c in colours) == int(sat[:30].sum())
    assert sum(np.allclose(c[:3], red[:3]) for c in colours) == int((~sat[:30]).sum())
    (starts,) = [line for line in ax.get_lines() if line.get_marker() == "o"]
    np.testing.assert_allclose(starts.get_xydata(), X[:30, 0])
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend[0].startswith("satisfied") and legend[1].startswith("not satisfied")
    assert sum(isinstance(p, Rectangle) for p in ax.patches) == 4


def test_plot_trajectories_draws_polytopes(runs):
    X, _ = runs
    triangle = PolytopeRegion("tri", [[-1, 0], [0, -1], [1, 1]], [0, 0, 2])
    fig = plot_trajectories(X, regions=RegionSet([triangle]))
    (ax,) = fig.axes
    (poly,) = [p for p in ax.patches if isinstance(p, Polygon)]
    verts = np.unique(np.round(poly.get_xy(), 9), axis=0)
    np.testing.assert_allclose(verts, [[0, 0], [0, 2], [2, 0]], atol=1e-9)
    assert region_texts(ax) == ["tri"]


def test_plot_trajectories_rejects_bad_input(runs, regions):
    X, sat = runs
    with pytest.raises(ShapeError, match=r"\(runs, T\+1, n\) with n = 1 or 2"):
        plot_trajectories(np.zeros((3, 5, 3)), regions=regions)
    with pytest.raises(ShapeError, match="satisfied must have shape"):
        plot_trajectories(X, regions=regions, satisfied=sat[:-1])
    with pytest.raises(InvalidValueError, match="max_runs"):
        plot_trajectories(X, regions=regions, max_runs=0)
    with pytest.raises(InvalidValueError, match=r"^max_runs must be a positive int, got 2\.5$"):
        plot_trajectories(X, regions=regions, max_runs=2.5)


def test_draw_regions_skips_regions_outside_the_plane(regions):
    fig = Figure()
    ax = fig.add_subplot()
    assert draw_regions(ax, regions) == 4
    assert draw_regions(ax, RegionSet([BoxRegion("r", [0.0], [1.0])])) == 0
    assert draw_regions(ax, None) == 0


def test_draw_regions_maps_outputs_to_states_and_clips_half_planes():
    fig = Figure()
    ax = fig.add_subplot()
    # y = 2 x: the output box [0, 2]^2 is the state box [0, 1]^2
    assert draw_regions(ax, RegionSet([BoxRegion("b", [0, 0], [2, 2])]), C=2 * np.eye(2)) == 1
    (poly,) = ax.patches
    corners = np.unique(np.round(poly.get_xy(), 9), axis=0)
    np.testing.assert_allclose(corners, [[0, 0], [0, 1], [1, 0], [1, 1]])
    half = PolytopeRegion("half", [[1.0, 0.0]], [0.5])  # x1 <= 0.5, unbounded
    assert draw_regions(ax, RegionSet([half])) == 1
    ax.autoscale_view()
    assert ax.get_xlim()[1] < 10 and ax.get_ylim()[1] < 10


# ---------------------------------------------------------------------------------------------
# save_all
# ---------------------------------------------------------------------------------------------


def test_save_all_writes_png_files(tmp_path, abstraction, regions, dfa, roadmap_and_values, runs):
    roadmap, _ = roadmap_and_values
    X, sat = runs
    layers = GridLayers(abstraction, eps=[0.2, 0.05], delta=[[0.005, 0.05], [0.005, 0.05]], D=np.eye(2))
    both = synthesize(SynthesisProblem(abstraction.system, dfa, regions, grid=layers, roadmap=roadmap),
                      termination=Tolerance(max_sweeps=60), progress=False)
    paths = save_all(tmp_path / "figs", result=both, trajectories=X, satisfied=sat, prefix="pd_")
    assert [p.name for p in paths] == ["pd_values.png", "pd_switching.png", "pd_waypoints.png",
                                       "pd_trajectories.png"]
    for p in paths:
        data = p.read_bytes()
        assert data[:8] == PNG_SIGNATURE
        assert len(data) > 20_000, p.name

"""The waypoint roadmap: ellipsoids, edges and their values."""

from __future__ import annotations

import numpy as np
from matplotlib import colormaps
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse, Rectangle

from ..errors import InvalidValueError, ShapeError
from ._figure import (
    PROBABILITY_CMAP,
    _as_box_bounds,
    _axis_names,
    _fit_height,
    _label_plane,
    _new_figure,
    _probability_colorbar,
    draw_regions,
)

__all__ = ["plot_waypoints"]

# ----------------------------------------------------------------------------------------------
# Waypoint roadmap
# ----------------------------------------------------------------------------------------------


def _ellipse_axes(Dw: np.ndarray, eps: float):
    """Full axis lengths and angle (degrees) of ``{d : d^T Dw d <= eps^2}`` in 2-D."""
    lam, vec = np.linalg.eigh(np.asarray(Dw, dtype=float))
    width, height = 2.0 * eps / np.sqrt(lam)
    angle = float(np.degrees(np.arctan2(vec[1, 0], vec[0, 0])))
    return float(width), float(height), angle


def _waypoint_bounds(values, dfa_state, W: int):
    """Per-waypoint bound ``(W,)`` from WaypointValues / array, or ``None``."""
    if values is None:
        return None
    V = np.asarray(getattr(values, "values", values), dtype=float)
    if V.ndim == 1:
        V = V[None, :]
    if V.ndim != 2 or V.shape[1] != W:
        raise ShapeError(f"waypoint values must have shape (n_dfa_states, {W}), got shape {V.shape}")
    q = 0 if dfa_state is None else dfa_state
    if isinstance(q, bool) or not isinstance(q, (int, np.integer)) or not 0 <= int(q) < V.shape[0]:
        raise InvalidValueError(f"dfa_state must be an int index in 0..{V.shape[0] - 1}, got {dfa_state!r}")
    return V[int(q)]


def _draw_ellipsoids(ax, roadmap, bounds) -> None:
    width, height, angle = _ellipse_axes(roadmap.Dw, roadmap.eps_w)
    cmap, norm = colormaps[PROBABILITY_CMAP], Normalize(0.0, 1.0)
    for w, centre in enumerate(roadmap.points):
        face = "0.8" if bounds is None else cmap(norm(bounds[w]))
        ax.add_patch(Ellipse(tuple(centre), width, height, angle=angle, facecolor=face,
                             edgecolor="0.25", linewidth=0.6, alpha=0.85, zorder=1))
    ax.plot(roadmap.points[:, 0], roadmap.points[:, 1], "k.", markersize=3, zorder=3)


def _draw_edges(ax, edges) -> None:
    """Nominal paths as grey polylines; an arrow on the last step of each edge."""
    states = np.asarray(edges.states)
    if states.shape[0] == 0:
        return
    paths = states[:, :, :2]  # (E, steps + 1, 2): matplotlib takes the array as a sequence of polylines
    ax.add_collection(LineCollection(paths, colors="0.3", linewidths=0.7, alpha=0.6,  # pyright: ignore[reportArgumentType]
                                     zorder=2))
    tail, head = states[:, -2, :2], states[:, -1, :2]
    ax.quiver(tail[:, 0], tail[:, 1], head[:, 0] - tail[:, 0], head[:, 1] - tail[:, 1],
              angles="xy", scale_units="xy", scale=1.0, color="0.3", alpha=0.7, width=0.003,
              headwidth=4, headlength=5, zorder=2)
    if states.shape[1] > 2:
        mid = states[:, 1:-1, :2].reshape(-1, 2)
        ax.plot(mid[:, 0], mid[:, 1], "o", color="0.3", markersize=1.5, zorder=2)


def _outline_box(ax, bounds, *, label: str, style: str = "--") -> Rectangle:
    lower, upper = bounds
    patch = Rectangle(lower, *(upper - lower), fill=False, edgecolor="black", linestyle=style,
                      linewidth=1.3, zorder=4, label=label)
    ax.add_patch(patch)
    return patch


def plot_waypoints(roadmap, values=None, *, dfa_state=None, regions=None, grid_box=None,
                   box=None) -> Figure:
    """The waypoint graph: ellipsoids ``E(x_w)`` coloured by their bound, edges, regions.

    Parameters
    ----------
    roadmap : WaypointRoadmap
        A roadmap of a 2-D state space.
    values : WaypointValues or array_like, shape (n_dfa_states, W), optional
        Bounds ``V(x_w, q)``; ellipsoids are grey without them.
    dfa_state : int, optional
        DFA state index whose bounds colour the ellipsoids (default 0).
    regions : RegionSet, optional
        Drawn in state coordinates (the roadmap's output map is taken as the identity).
    grid_box : Box or (lower, upper), optional
        Sub-box gridded by the discretization-based layers (heterogeneous case), outlined dashed.
    box : Box or (lower, upper), optional
        Plot limits (e.g. the state space X); default: fit the drawn elements.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ShapeError
        The state space is not 2-D, or ``values`` has the wrong shape.
    """
    points = np.asarray(roadmap.points)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ShapeError(f"plot_waypoints: only 2-D roadmaps are plotted, got points of shape {points.shape}")
    bounds = _waypoint_bounds(values, dfa_state, points.shape[0])
    fig, axes = _new_figure(1, 1, panel=(6.0, 5.4), extra_width=1.0)
    ax = axes[0, 0]
    _draw_ellipsoids(ax, roadmap, bounds)
    _draw_edges(ax, roadmap.edges)
    draw_regions(ax, regions)
    outline = None
    if grid_box is not None:
        outline = _outline_box(ax, _as_box_bounds("grid_box", grid_box, 2), label="gridded sub-box")
    limits = _as_box_bounds("box", box, 2)
    ax.autoscale_view()
    _label_plane(ax, _axis_names(2), **({} if limits is None else dict(lower=limits[0], upper=limits[1])))
    _fit_height(fig, ax, width=5.2)
    if bounds is not None:
        _probability_colorbar(fig, ax, label="lower bound on satisfaction probability")
    state = "" if bounds is None else f", bounds for DFA state {0 if dfa_state is None else dfa_state}"
    ax.set_title(f"Waypoint roadmap: {roadmap.n_waypoints} waypoints, {len(roadmap.edges)} edges, "
                 f"$\\epsilon_w$={roadmap.eps_w:.4g}{state}", fontsize=10)
    if outline is not None:
        ax.legend(handles=[outline], loc="upper left", fontsize=8)
    return fig

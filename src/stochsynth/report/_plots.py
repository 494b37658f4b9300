"""Publication-quality figures of synthesis results, roadmaps and simulations.

Every ``plot_*`` function takes the data and returns a :class:`matplotlib.figure.Figure` built
with the object-oriented API on the Agg canvas: no ``pyplot`` state is created, so figures are
freed with their last reference and never leak into an interactive session.
:func:`save_all` writes the figures as PNG files.

Conventions of the figures (section 7 of the paper):

* state axes are labelled ``x1``, ``x2`` (1-based as in the paper); layers are shown 1-based
  (``layer 1`` is ``values[0]``) while the ``layer`` arguments are 0-based indices;
* probabilities use one colour scale ``0..1`` with a colour bar;
* regions are drawn as outlined rectangles / polygons with their atom names.  Regions live in
  the output space ``y = C x``; on state-space maps they are drawn in state coordinates as
  ``{x : H C x <= h}`` when ``C`` is square (otherwise they are left out);
* 2-D maps have an equal aspect ratio.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.colors import BoundaryNorm, ListedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Ellipse, Patch, Polygon, Rectangle
from matplotlib.patheffects import withStroke

from .._validation import as_int
from ..errors import InvalidValueError, ShapeError
from ..model import Box, BoxRegion

__all__ = [
    "draw_regions",
    "plot_values",
    "plot_switching",
    "plot_waypoints",
    "plot_trajectories",
    "save_all",
]

#: Colour map of probabilities.
PROBABILITY_CMAP = "viridis"
#: Resolution of the PNG files written by :func:`save_all`.
DPI = 150
_PANEL_SIZE = (3.8, 3.3)  # inches per 2-D subplot
_LAYER_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2")
_UNBOUNDED_CLIP = 1e4  # half-width of the clipping box for unbounded polytopes


# ----------------------------------------------------------------------------------------------
# Figure and axes helpers
# ----------------------------------------------------------------------------------------------


def _new_figure(nrows: int, ncols: int, *, panel=_PANEL_SIZE, extra_width: float = 0.8):
    """A constrained-layout figure on an Agg canvas with an ``nrows x ncols`` array of axes."""
    size = (panel[0] * ncols + extra_width, panel[1] * nrows + 0.6)
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _panel_for(box, *, width: float = _PANEL_SIZE[0], extra: float = 0.0):
    """Panel size (inches) fitting an equal-aspect map of a 2-D box, plus ``extra`` height."""
    ratio = float(box.width[1] / box.width[0])
    return width, float(np.clip((width - 0.8) * ratio, 1.2, 2.0 * width)) + 1.0 + extra


def _fit_height(fig, ax, *, width: float, extra: float = 1.0) -> None:
    """Resize ``fig`` so that an equal-aspect ``ax`` of the given width fills its height."""
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    ratio = abs(y1 - y0) / max(abs(x1 - x0), 1e-300)
    fig.set_size_inches(fig.get_figwidth(), float(np.clip(width * ratio, 2.0, 2.0 * width)) + extra)


def _axis_names(dim: int) -> list[str]:
    return [f"x{k + 1}" for k in range(dim)]


def _label_plane(ax, names=("x1", "x2"), *, lower=None, upper=None) -> None:
    """Label a 2-D state plane, set the limits (when given) and an equal aspect."""
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    if lower is not None and upper is not None:
        ax.set_xlim(lower[0], upper[0])
        ax.set_ylim(lower[1], upper[1])
    ax.set_aspect("equal", adjustable="box")


def _probability_colorbar(fig, axes, *, label="satisfaction probability"):
    mappable = ScalarMappable(norm=Normalize(0.0, 1.0), cmap=colormaps[PROBABILITY_CMAP])
    bar = fig.colorbar(mappable, ax=axes, shrink=0.9, label=label)
    bar.set_ticks(np.linspace(0.0, 1.0, 6))
    return bar


def _as_box_bounds(name: str, box, dim: int | None = None):
    """``(lower, upper)`` arrays of a Box or a pair, or ``None``."""
    if box is None:
        return None
    if hasattr(box, "lower") and hasattr(box, "upper"):
        lower, upper = box.lower, box.upper
    else:
        try:
            lower, upper = box
        except (TypeError, ValueError):
            raise ShapeError(f"{name} must be a Box or a pair (lower, upper), got {box!r}") from None
    lower, upper = np.asarray(lower, dtype=float).ravel(), np.asarray(upper, dtype=float).ravel()
    if lower.shape != upper.shape or (dim is not None and lower.shape != (dim,)):
        want = "matching shapes" if dim is None else f"shape ({dim},)"
        raise ShapeError(f"{name} corners must have {want}, got {lower.shape} and {upper.shape}")
    return lower, upper


# ----------------------------------------------------------------------------------------------
# Regions
# ----------------------------------------------------------------------------------------------


def _polygon_vertices(H: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Vertices (counter-clockwise) of the bounded 2-D polygon ``{x : H x <= h}``; ``(0, 2)``
    when empty or degenerate."""
    k = H.shape[0]
    pts = []
    for a in range(k):
        for b in range(a + 1, k):
            M = H[[a, b]]
            if abs(np.linalg.det(M)) < 1e-12:
                continue
            pts.append(np.linalg.solve(M, h[[a, b]]))
    if not pts:
        return np.zeros((0, 2))
    P = np.asarray(pts)
    scale = 1e-9 * (1.0 + np.abs(h).max())
    P = P[np.all(P @ H.T <= h + scale, axis=1)]
    if P.shape[0] < 3:
        return np.zeros((0, 2))
    P = np.unique(np.round(P, 10), axis=0)
    centre = P.mean(axis=0)
    order = np.argsort(np.arctan2(P[:, 1] - centre[1], P[:, 0] - centre[0]))
    return P[order]


def _region_shape(region, C, offset=None):
    """``("box", lower, upper)`` or ``("polygon", vertices, bounded)`` in plane coordinates,
    or ``None`` when the region cannot be drawn in the plane (``y = C s + offset``)."""
    identity = C is None or (C.shape == (2, 2) and np.allclose(C, np.eye(2)))
    no_offset = offset is None or not np.any(offset)
    if isinstance(region, BoxRegion) and identity and no_offset and region.dim == 2:
        return ("box", region.lower, region.upper)
    if C is not None and C.shape != (region.dim, 2):
        return None
    if C is None and region.dim != 2:
        return None
    poly = region.as_polytope() if isinstance(region, BoxRegion) else region
    H = poly.H if C is None else poly.H @ C
    h = poly.h if no_offset else poly.h - poly.H @ np.asarray(offset, dtype=float)
    if C is not None and np.all(np.abs(H).sum(axis=1) == 0) and np.all(h >= 0):
        return None  # the region does not depend on the plane: it holds on all of it
    verts = _polygon_vertices(H, h)
    if verts.shape[0] >= 3:
        return ("polygon", verts, True)
    clip = np.vstack([np.eye(2), -np.eye(2)])
    verts = _polygon_vertices(np.vstack([H, clip]), np.concatenate([h, np.full(4, _UNBOUNDED_CLIP)]))
    return ("polygon", verts, False) if verts.shape[0] >= 3 else None


def _outline_style() -> dict:
    return dict(
        fill=False, edgecolor="white", linewidth=1.6, zorder=4,
        path_effects=[withStroke(linewidth=3.2, foreground="black")],
    )


def _draw_region_2d(ax, region, C, offset=None) -> bool:
    shape = _region_shape(region, C, offset)
    if shape is None:
        return False
    if shape[0] == "box":
        lower, upper = shape[1], shape[2]
        patch = Rectangle((float(lower[0]), float(lower[1])), *(upper - lower), **_outline_style())
        centre = 0.5 * (lower + upper)
        ax.add_patch(patch)
    else:
        verts, bounded = shape[1], shape[2]
        patch = Polygon(verts, closed=True, **_outline_style())
        centre = verts.mean(axis=0)
        if bounded:
            ax.add_patch(patch)
        else:  # clipped far away: keep it out of the autoscaled limits
            ax.add_artist(patch)
    patch.set_label(f"region {region.name}")
    ax.text(
        centre[0], centre[1], region.name, ha="center", va="center", fontsize=9,
        fontweight="bold", color="black", zorder=5, clip_on=True,
        bbox=dict(boxstyle="round,pad=0.15", facecolor="white", alpha=0.75, linewidth=0),
    )
    return True


def _draw_region_1d(ax, region, C, offset=None) -> bool:
    if C is not None and not np.allclose(C, np.ones((1, 1))):
        return False
    if region.dim != 1:
        return False
    lower, upper = region.bounding_box()
    lo, hi = float(lower[0]), float(upper[0])
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return False
    span = ax.axvspan(lo, hi, facecolor="0.85", edgecolor="black", linewidth=1.2, zorder=0)
    span.set_label(f"region {region.name}")
    ax.text(0.5 * (lo + hi), 1.0, region.name, transform=ax.get_xaxis_transform(),
            ha="center", va="bottom", fontsize=9, fontweight="bold")
    return True


def draw_regions(ax, regions, *, C=None, dim: int = 2, offset=None) -> int:
    """Draw the regions on ``ax`` as outlined shapes with their atom names.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    regions : RegionSet or iterable of regions, optional
        ``None`` draws nothing.
    C : array_like, shape (p, dim), optional
        Output matrix: regions ``{y : H y <= h}`` are drawn as ``{x : H C x <= h}``.  ``None``
        draws them as given (the plot is in output coordinates, or ``C`` is the identity).
    dim : {1, 2}
        Dimension of the plot (1: vertical spans over the x axis).
    offset : array_like, shape (p,), optional
        Output of the state axes that are not plotted (a slice): ``y = C s + offset``.

    Returns
    -------
    int
        Number of regions drawn (regions that do not live in the plotted plane are skipped).
    """
    if regions is None:
        return 0
    C = None if C is None else np.asarray(C, dtype=float)
    draw = _draw_region_2d if dim == 2 else _draw_region_1d
    return sum(bool(draw(ax, r, C, offset)) for r in regions)


# ----------------------------------------------------------------------------------------------
# Synthesis results
# ----------------------------------------------------------------------------------------------


class _Plane:
    """A 1-D or 2-D grid, or the 2-D slice of an n-D grid through a point (cells of ``axes``)."""

    def __init__(self, grid, axes, through):
        self.full = grid
        self.axes_idx = tuple(axes)
        self.cells = tuple(int(grid.cells[a]) for a in axes)
        self.axes = [np.asarray(grid.axes[a]) for a in axes]
        self.dim = len(axes)
        self.box = Box(np.asarray(grid.lower)[list(axes)], np.asarray(grid.upper)[list(axes)], name="plane")
        self.h = np.asarray(grid.h)[list(axes)]
        if grid.dim == len(axes):
            self._index = None
            self.fixed = None
        else:
            point = grid.box.center if through is None else np.asarray(through, dtype=float)
            multi = np.clip(grid.lattice_index(point), 0, np.asarray(grid.cells) - 1)
            index: list[int | slice] = [int(i) for i in multi]
            for a in axes:
                index[a] = slice(None)
            self._index = tuple(index)
            self.fixed = {a: float(grid.axes[a][multi[a]]) for a in range(grid.dim) if a not in axes}

    def select(self, field) -> np.ndarray:
        """The flat field of the plane from a flat field of the full grid."""
        f = np.asarray(field)
        if self._index is None:
            return f
        return f.reshape(tuple(self.full.cells))[self._index].ravel()

    def title_suffix(self) -> str:
        if not self.fixed:
            return ""
        return " at " + ", ".join(f"x{a + 1}={v:.3g}" for a, v in self.fixed.items())


def _default_axes(C: np.ndarray, dim: int) -> tuple:
    """The state axes the outputs read (the first two), else the first two state axes."""
    if dim <= 2:
        return tuple(range(dim))
    read = [a for a in range(dim) if np.any(C[:, a] != 0)]
    return tuple(read[:2]) if len(read) >= 2 else (0, 1)


def _check_axes(axes, dim: int) -> tuple:
    axes = tuple(int(a) for a in axes)
    if len(axes) != min(2, dim) or len(set(axes)) != len(axes) or any(not 0 <= a < dim for a in axes):
        raise InvalidValueError(
            f"axes must be {min(2, dim)} distinct state axes in 0..{dim - 1}, got {list(axes)}"
        )
    return axes


class _GridView:
    """What the grid figures read from a :class:`~stochsynth.synthesis.SynthesisResult`."""

    def __init__(self, result, *, axes=None, through=None):
        layers = result.problem.grid
        if layers is None:
            raise InvalidValueError("the result has no grid layers to plot")
        full = layers.grid
        self.regions = result.problem.regions
        C = np.asarray(result.problem.system.C, dtype=float)
        axes = _default_axes(C, full.dim) if axes is None else _check_axes(axes, full.dim)
        self.grid = _Plane(full, axes, through)
        # Regions {y : H y <= h} on the plane: y = C[:, axes] s + C x_rest.
        rest = np.zeros(full.dim)
        if self.grid.fixed:
            for a, v in self.grid.fixed.items():
                rest[a] = v
        self.C = C[:, list(axes)]
        self.offset = C @ rest
        self.eps = layers.eps
        self.reach = layers.reach
        self.n_layers = layers.n_layers
        self.values = np.asarray(result.values.grid)
        self.next_layer = np.asarray(result.policy.at(0).grid_layer)
        self.dfa = result.problem.dfa
        self.problem = result.problem
        self.switching = result.switching


def _dfa_state_index(dfa, dfa_state) -> int:
    names = list(dfa.states)
    if isinstance(dfa_state, str):
        if dfa_state not in names:
            raise InvalidValueError(f"dfa_state {dfa_state!r} is not a DFA state; states are {names}")
        return names.index(dfa_state)
    q = as_int("dfa_state", dfa_state, expected="a state name or an int index")
    if not 0 <= q < len(names):
        raise InvalidValueError(f"dfa_state index {dfa_state} is outside 0..{len(names) - 1}")
    return q


def _rows(problem, dfa_state) -> list[int]:
    """DFA states to plot: the given one, else the live ones a start may be in (else the initial state)."""
    dfa = problem.dfa
    if dfa_state is not None:
        return [problem.check_start_state(_dfa_state_index(dfa, dfa_state))]
    live = dfa.live_indices
    live = live[problem.start_states[live]]
    return [int(q) for q in live] if live.size else [int(dfa.initial_index)]


def _layers(n_layers: int, layer) -> list[int]:
    if layer is None:
        return list(range(n_layers))
    i = as_int("layer", layer, expected="an int index")
    if not 0 <= i < n_layers:
        raise InvalidValueError(f"layer index {layer} is outside 0..{n_layers - 1}")
    return [i]


def _layer_title(result, i: int) -> str:
    if result.reach is not None:  # one layer; its label margins grow with the step
        return f"reach relation (margins up to {float(result.eps[i]):.3g})"
    return f"layer {i + 1} ($\\epsilon$={float(result.eps[i]):.3g})"


def _value_columns(result, layer):
    """``[(title, values (n_states, N))]`` per plotted column (layers, then the best layer)."""
    layers = _layers(result.n_layers, layer)
    values = np.asarray(result.values)
    cols = [(_layer_title(result, i), values[i]) for i in layers]
    if layer is None and result.n_layers > 1:
        cols.append(("best layer", values.max(axis=0)))
    return cols


def _map_2d(ax, grid, field, *, cmap, norm):
    """``pcolormesh`` of a flat field of the plane ``grid`` on its cell centres."""
    Z = np.ma.asarray(field).reshape(tuple(grid.cells)).T  # rows: second axis
    return ax.pcolormesh(grid.axes[0], grid.axes[1], Z, shading="nearest", cmap=cmap, norm=norm,
                         rasterized=True)


def _plane_panel(ax, result, title: str, C) -> None:
    grid = result.grid
    draw_regions(ax, result.regions, C=C, offset=result.offset)
    names = [f"x{a + 1}" for a in grid.axes_idx]
    _label_plane(ax, names, lower=grid.box.lower, upper=grid.box.upper)
    ax.set_title(title + grid.title_suffix(), fontsize=10)


def _values_2d(result, rows, cols) -> Figure:
    fig, axes = _new_figure(len(rows), len(cols), panel=_panel_for(result.grid.box), extra_width=1.2)
    C, names = result.C, result.dfa.states
    for r, q in enumerate(rows):
        for c, (title, V) in enumerate(cols):
            _map_2d(axes[r, c], result.grid, result.grid.select(V[q]), cmap=colormaps[PROBABILITY_CMAP],
                    norm=Normalize(0, 1))
            _plane_panel(axes[r, c], result, f"q = {names[q]}, {title}", C)
    _probability_colorbar(fig, axes.ravel().tolist())
    return fig


def _values_1d(result, rows, cols) -> Figure:
    fig, axes = _new_figure(len(rows), 1, panel=(6.0, 3.0), extra_width=0.0)
    x, C = result.grid.axes[0], result.C
    for r, q in enumerate(rows):
        ax = axes[r, 0]
        draw_regions(ax, result.regions, C=C, dim=1, offset=result.offset)
        for c, (title, V) in enumerate(cols):
            best = title == "best layer"
            ax.plot(x, result.grid.select(V[q]), color="black" if best else _LAYER_COLOURS[c % len(_LAYER_COLOURS)],
                    linestyle="--" if best else "-", linewidth=1.5, label=title)
        ax.set_xlim(result.grid.box.lower[0], result.grid.box.upper[0])
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("x1")
        ax.set_ylabel("satisfaction probability")
        ax.set_title(f"q = {result.dfa.states[q]}", fontsize=10)
        ax.legend(fontsize=8, loc="best")
    return fig


def plot_values(result, *, layer: int | None = None, dfa_state=None, axes=None, through=None) -> Figure:
    """Map of the certified satisfaction probability per DFA state and layer.

    Parameters
    ----------
    result : SynthesisResult or PointStart
        A point start shows its sub-problem's values (from x1), titled as such.
    layer : int, optional
        0-based layer index to show alone; default: every layer and, with several layers, the
        best layer ``max_i V(xhat, q, i)``.
    dfa_state : int or str, optional
        DFA state (index or name) to show alone; default: every live (neither accepting nor
        trap) state.
    axes : sequence of two int, optional
        State axes of the plane for grids of more than 2 dimensions (default: the axes the
        output map reads).
    through : array_like, shape (n,), optional
        The plane passes through the cell containing this point (default: the grid's centre).

    Returns
    -------
    matplotlib.figure.Figure
        2-D grid: one ``pcolormesh`` panel per (DFA state, layer) and one colour bar ``0..1``;
        1-D grid: one line plot per DFA state with one line per layer.

    Raises
    ------
    InvalidValueError
        Unknown ``layer``, ``dfa_state`` or ``axes``.
    """
    result, note = _unwrap_point_start(result)
    result = _GridView(result, axes=axes, through=through)
    dim = result.grid.dim
    rows, cols = _rows(result.problem, dfa_state), _value_columns(result, layer)
    fig = (_values_2d if dim == 2 else _values_1d)(result, rows, cols)
    fig.suptitle(f"{note}Robust satisfaction probability ({result.n_layers} layer(s), "
                 f"{result.switching} switching)")
    return fig


def _unwrap_point_start(result):
    """``(grid result, title prefix)``: a point start's figures show its sub-problem, and say so."""
    from ..synthesis import PointStart

    if not isinstance(result, PointStart):
        return result, ""
    return result.sub_result, (f"Point start's sub-problem: from x1, DFA from {result.dfa.states[result.q]}, "
                               f"{result.sub_steps}\n")


def _switching_colours(n_layers: int):
    colours = [_LAYER_COLOURS[j % len(_LAYER_COLOURS)] for j in range(n_layers)]
    cmap = ListedColormap(colours).with_extremes(bad="0.85")
    return cmap, BoundaryNorm(np.arange(n_layers + 1) - 0.5, n_layers)


def _switching_legend(ax, i: int, cmap, n_layers: int) -> None:
    handles = [Patch(facecolor=cmap(j), label=f"$s_{{{i + 1}{j + 1}}}$: to layer {j + 1}")
               for j in range(n_layers)]
    handles.append(Patch(facecolor="0.85", label="bound 0 (any)"))
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.18),
              ncol=min(3, len(handles)), fontsize=8, frameon=False)


def _switching_field(result, i: int, q: int) -> np.ma.MaskedArray:
    """Next layer per cell of the plane, masked where the bound is 0 (every switch is then optimal)."""
    chosen = result.grid.select(result.next_layer[i, q]).astype(float)
    return np.ma.masked_where(result.grid.select(np.asarray(result.values)[i, q]) <= 0.0, chosen)


def _switching_panel(ax, result, i, q, cmap, norm, C) -> None:
    field = _switching_field(result, i, q)
    grid = result.grid
    if grid.dim == 2:
        _map_2d(ax, grid, field, cmap=cmap, norm=norm)
        _plane_panel(ax, result, f"q = {result.dfa.states[q]}, current layer {i + 1}", C)
    else:
        edges = grid.box.lower[0] + np.arange(grid.cells[0] + 1) * grid.h[0]
        ax.pcolormesh(edges, [0.0, 1.0], field[None, :], cmap=cmap, norm=norm, shading="flat")
        draw_regions(ax, result.regions, C=C, dim=1)
        ax.set_yticks([])
        ax.set_xlabel("x1")
        ax.set_ylabel("next layer")
        ax.set_title(f"q = {result.dfa.states[q]}, current layer {i + 1}", fontsize=10)
    _switching_legend(ax, i, cmap, result.n_layers)


def plot_switching(result, *, axes=None, through=None) -> Figure:
    """Switching strategy ``s_ij`` per cell, as the paper's Fig. SS_PD.

    One panel per live DFA state (rows) and current layer ``i`` (columns); each cell is
    coloured by the chosen next layer ``j`` (discrete colours, legend ``s_ij: to layer j``).
    Cells with bound 0 are grey: there every switch is equally (un)useful.

    Parameters
    ----------
    result : SynthesisResult or PointStart
    axes, through : optional
        The plane of an n-D grid, as in :func:`plot_values`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    result, note = _unwrap_point_start(result)
    result = _GridView(result, axes=axes, through=through)
    dim = result.grid.dim
    rows, nr = _rows(result.problem, None), result.n_layers
    panel = _panel_for(result.grid.box, extra=0.6) if dim == 2 else (5.0, 2.2)
    fig, axes = _new_figure(len(rows), nr, panel=panel, extra_width=0.2)
    cmap, norm = _switching_colours(nr)
    C = result.C
    for r, q in enumerate(rows):
        for i in range(nr):
            _switching_panel(axes[r, i], result, i, q, cmap, norm, C)
    fig.suptitle(f"{note}Switching strategy ({nr} layer(s), {result.switching} switching)")
    return fig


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


# ----------------------------------------------------------------------------------------------
# Trajectories
# ----------------------------------------------------------------------------------------------


def _trajectory_array(trajectories) -> np.ndarray:
    X = np.asarray(getattr(trajectories, "trajectories", trajectories), dtype=float)
    if X.ndim == 2:
        X = X[None]
    if X.ndim != 3 or X.shape[2] not in (1, 2) or X.shape[1] < 1:
        raise ShapeError(
            f"trajectories must have shape (runs, T+1, n) with n = 1 or 2, got shape {X.shape}; "
            "pass the outputs y = C x or a 2-D slice of the states"
        )
    return X


def _satisfied_mask(satisfied, trajectories, runs: int):
    if satisfied is None:
        satisfied = getattr(trajectories, "satisfied", None)
    if satisfied is None:
        return None
    s = np.asarray(satisfied, dtype=bool).ravel()
    if s.shape != (runs,):
        raise ShapeError(f"satisfied must have shape ({runs},) (one entry per run), got shape {s.shape}")
    return s


def _run_paths(X: np.ndarray, dim: int) -> list[np.ndarray]:
    """Finite part of each run as an ``(T_r, 2)`` path (time on x for 1-D)."""
    paths = []
    for run in X:
        run = run[np.all(np.isfinite(run), axis=1)]
        paths.append(np.column_stack([np.arange(run.shape[0]), run[:, 0]]) if dim == 1 else run)
    return paths


def _draw_runs(ax, paths, sat) -> list:
    colours = ["tab:blue"] * len(paths) if sat is None else [
        "tab:green" if s else "tab:red" for s in sat]
    ax.add_collection(LineCollection(paths, colors=colours, linewidths=0.9, alpha=0.7, zorder=3))
    starts = np.array([p[0] for p in paths if p.shape[0]])
    if starts.size:
        ax.plot(starts[:, 0], starts[:, 1], "o", color="black", markersize=4, zorder=5)
    handles = [Line2D([], [], marker="o", color="black", linestyle="", label="start $x(0)$")]
    if sat is None:
        return [Line2D([], [], color="tab:blue", label="run")] + handles
    return [Line2D([], [], color="tab:green", label=f"satisfied ({int(sat.sum())})"),
            Line2D([], [], color="tab:red", label=f"not satisfied ({int((~sat).sum())})")] + handles


def plot_trajectories(trajectories, *, regions, satisfied=None, box=None, max_runs: int = 50) -> Figure:
    """Sample closed-loop trajectories over the regions.

    Parameters
    ----------
    trajectories : array_like, shape (runs, T+1, n), or SimulationResult
        States (or outputs) with ``n`` = 1 or 2; NaN rows (stopped runs) are dropped.  A
        ``SimulationResult`` gives its ``trajectories`` and ``satisfied``.
    regions : RegionSet or None
        Drawn in the plotted coordinates.
    satisfied : array_like of bool, shape (runs,), optional
        Green for satisfied, red for not; one colour without it.
    box : Box or (lower, upper), optional
        Plot limits (the state space); 2-D only.
    max_runs : int
        At most this many (the first) runs are drawn.

    Returns
    -------
    matplotlib.figure.Figure
        2-D: the ``x1``-``x2`` plane; 1-D: ``x1`` over time.

    Raises
    ------
    ShapeError
        Malformed ``trajectories`` or ``satisfied``.
    InvalidValueError
        ``max_runs`` < 1.
    """
    X = _trajectory_array(trajectories)
    max_runs = as_int("max_runs", max_runs, minimum=1)
    runs, dim = X.shape[0], X.shape[2]
    sat = _satisfied_mask(satisfied, trajectories, runs)
    shown = min(runs, max_runs)
    fig, axes = _new_figure(1, 1, panel=(6.0, 5.0) if dim == 2 else (7.0, 3.6), extra_width=0.0)
    ax = axes[0, 0]
    if dim == 2:
        draw_regions(ax, regions)
    else:
        _draw_regions_over_time(ax, regions)
    handles = _draw_runs(ax, _run_paths(X[:shown], dim), None if sat is None else sat[:shown])
    ax.autoscale_view()
    if dim == 2:
        limits = _as_box_bounds("box", box, 2)
        _label_plane(ax, _axis_names(2), **({} if limits is None else dict(lower=limits[0], upper=limits[1])))
        _fit_height(fig, ax, width=5.2)
    else:
        ax.set_xlabel("time step t")
        ax.set_ylabel("x1")
    rate = "" if sat is None else f", {100.0 * sat.mean():.1f}% of {runs} satisfied"
    ax.set_title(f"Closed-loop trajectories ({shown} of {runs} runs shown{rate})", fontsize=10)
    ax.legend(handles=handles, loc="best", fontsize=8)
    return fig


def _draw_regions_over_time(ax, regions) -> None:
    """1-D regions as horizontal bands (the value axis is vertical)."""
    for region in regions or ():
        if region.dim != 1:
            continue
        lower, upper = region.bounding_box()
        lo, hi = float(lower[0]), float(upper[0])
        if np.isfinite(lo) and np.isfinite(hi):
            ax.axhspan(lo, hi, facecolor="0.88", edgecolor="black", linewidth=1.2, zorder=0,
                       label=f"region {region.name}")
            ax.text(1.0, 0.5 * (lo + hi), f" {region.name}", transform=ax.get_yaxis_transform(),
                    ha="left", va="center", fontsize=9, fontweight="bold")


# ----------------------------------------------------------------------------------------------
# Saving
# ----------------------------------------------------------------------------------------------


def _write(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI, format="png")
    fig.clear()
    return path


def _figures(*, result, trajectories, satisfied, x0, axes):
    """``(name, thunk)`` of each figure that the given data allow."""
    problem = _unwrap_point_start(result)[0].problem
    regions = problem.regions
    n = problem.system.n
    C = np.asarray(problem.system.C, dtype=float)
    axes = _default_axes(C, n) if axes is None else _check_axes(axes, n)
    grid_box = None if problem.grid is None else problem.grid.grid.box
    jobs = []
    if problem.grid is not None:
        jobs.append(("values", lambda: plot_values(result, axes=axes, through=x0)))
        if problem.grid.n_layers > 1:
            jobs.append(("switching", lambda: plot_switching(result, axes=axes, through=x0)))
    if problem.roadmap is not None and n == 2:
        jobs.append(("waypoints", lambda: plot_waypoints(
            problem.roadmap, result.values.waypoint, regions=regions, grid_box=grid_box)))
    if trajectories is not None:
        X = np.asarray(getattr(trajectories, "trajectories", trajectories), dtype=float)[..., list(axes)]
        sat = getattr(trajectories, "satisfied", None) if satisfied is None else satisfied
        # regions are drawn where the outputs are exactly the plotted state axes
        outputs_are_axes = C.shape[0] == len(axes) and np.allclose(C[:, list(axes)], np.eye(len(axes))) and \
            np.allclose(np.delete(C, list(axes), axis=1), 0.0)
        box = (np.asarray(problem.system.states.lower)[list(axes)], np.asarray(problem.system.states.upper)[list(axes)])
        jobs.append(("trajectories", lambda: plot_trajectories(
            X, regions=regions if outputs_are_axes else None, satisfied=sat,
            box=box if len(axes) == 2 else None)))
    return jobs


def save_all(directory, *, result, trajectories=None, satisfied=None, x0=None, axes=None,
             prefix: str = "") -> list[Path]:
    """Write every figure a result allows as PNG files.

    Files (each preceded by ``prefix``): ``values.png`` and, with several layers,
    ``switching.png``; ``waypoints.png`` (the roadmap with its certified values, the grid box
    outlined); ``trajectories.png``.

    Parameters
    ----------
    directory : path-like
        Created if needed.
    result : SynthesisResult
    trajectories : array_like, shape (runs, T+1, n), or SimulationResult, optional
    satisfied : array_like of bool, shape (runs,), optional
    x0 : array_like, shape (n,), optional
        Slices of n-D grids go through its cell.
    axes : sequence of two int, optional
        State axes of the figures of n-D systems (default: the axes the output map reads).
    prefix : str
        Prefix of the file names.

    Returns
    -------
    list of pathlib.Path
        The files written, in the order above.

    Raises
    ------
    InvalidValueError
        ``axes`` that are not distinct state axes (two, or one for a 1-D system).
    ShapeError
        ``trajectories`` or ``satisfied`` of the wrong shape.
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    jobs = _figures(result=result, trajectories=trajectories, satisfied=satisfied, x0=x0, axes=axes)
    return [_write(make(), out / f"{prefix}{name}.png") for name, make in jobs]

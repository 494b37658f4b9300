"""What every figure shares: sizes, colours, axes, the regions drawn in state coordinates, the
grid view of a result (docs of the conventions: ``stochsynth.report``)."""

from __future__ import annotations

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Polygon, Rectangle
from matplotlib.patheffects import withStroke

from .._validation import as_int
from ..errors import InvalidValueError, ShapeError
from ..model import Box, BoxRegion

__all__ = ["DPI", "PROBABILITY_CMAP", "draw_regions"]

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

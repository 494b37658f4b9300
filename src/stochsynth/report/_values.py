"""Maps of the certified values and of the optimal layer switching."""

from __future__ import annotations

import numpy as np
from matplotlib import colormaps
from matplotlib.colors import BoundaryNorm, ListedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from ..synthesis import PointStart
from ._figure import (
    _LAYER_COLOURS,
    PROBABILITY_CMAP,
    _GridView,
    _label_plane,
    _layer_title,
    _layers,
    _new_figure,
    _panel_for,
    _probability_colorbar,
    _rows,
    draw_regions,
)

__all__ = ["plot_switching", "plot_values"]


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

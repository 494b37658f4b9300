"""Closed-loop trajectories over the regions."""

from __future__ import annotations

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from .._validation import as_int
from ..errors import ShapeError
from ._figure import _as_box_bounds, _axis_names, _fit_height, _label_plane, _new_figure, draw_regions

__all__ = ["plot_trajectories"]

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

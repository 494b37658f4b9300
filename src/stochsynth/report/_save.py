"""All the figures of a run written as PNG files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ._figure import DPI, _check_axes, _default_axes
from ._trajectories import plot_trajectories
from ._values import _unwrap_point_start, plot_switching, plot_values
from ._waypoints import plot_waypoints

__all__ = ["save_all"]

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

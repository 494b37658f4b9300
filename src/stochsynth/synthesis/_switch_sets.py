"""Switching sets between grid layers and waypoints (Def. 6.1), sound over-approximations.

1. grid -> waypoint at ``xhat`` to ``x_w`` when ``R_i(xhat)`` lies in ``E(x_w)``:
   ``||xhat - x_w||_Dw + rho_i <= eps_w``, ``rho_i`` the Dw-radius of the relation around
   ``xhat`` (``eps_i kappa`` with ``kappa = ||Dw^1/2 D^-1/2||``; a reach relation: the largest
   ``||e||_Dw`` over the box of its error bounds at every step);
2. waypoint -> grid layer i at ``x_w``: allowed when ``E(x_w)`` lies in the gridded box and every
   ``x`` in ``E(x_w)`` is related to its own cell ``Pi(x)`` (the half cell diagonal in the D-norm
   at most ``eps_i``; a reach relation starts from the half cell, so always); the value is the
   minimum over the cells ``||xhat - x_w||_Dw <= eps_w + sigma_i`` with ``sigma_i`` the
   Dw-radius of ``x - Pi(x)`` (``eps_i kappa``; the half cell for a reach relation), a superset
   of the cells ``Pi(x)`` that can occur.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model.geometry import RADIUS_SLACK, Ellipsoid, axis_reach, half_cell_norm, norm_ratio
from ._waypoint_backup import Groups

__all__ = ["SwitchSets"]


def _candidate_pairs(grid, points: np.ndarray, reach: np.ndarray, chunk: int):
    """``(waypoints, cells)`` of the cells in each waypoint's bounding box, in chunks of pairs.

    Only these cells can lie within ``reach`` (per-axis half-widths) of a waypoint.
    """
    cells_per_axis = np.asarray(grid.cells)
    lo = np.clip(np.floor((points - reach - grid.lower) / grid.h).astype(np.int64), 0, cells_per_axis - 1)
    hi = np.clip(np.floor((points + reach - grid.lower) / grid.h).astype(np.int64), 0, cells_per_axis - 1)
    inside = np.all((points + reach >= grid.lower) & (points - reach <= grid.upper), axis=1)
    size = np.where(inside[:, None], hi - lo + 1, 0)
    count = np.prod(size, axis=1)
    order = np.flatnonzero(count)
    start = 0
    while start < order.size:
        # as many waypoints as fit in one chunk of pairs (at least one)
        cum = np.cumsum(count[order[start:]])
        stop = start + max(1, int(np.searchsorted(cum, chunk, side="right")))
        ws = order[start:stop]
        n = count[ws]
        w_rep = np.repeat(ws, n)
        local = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        multi = np.empty((local.size, grid.dim), dtype=np.int64)
        rem = local
        for axis in reversed(range(grid.dim)):
            sz = size[w_rep, axis]
            multi[:, axis] = lo[w_rep, axis] + rem % sz
            rem = rem // sz
        yield w_rep, np.ravel_multi_index(tuple(multi.T), grid.cells), multi
        start = stop


def _relation_radii(layers, Dw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per layer: ``rho`` (Dw-radius of ``R_i(xhat)`` around ``xhat``), ``sigma`` (Dw-radius of
    ``x - Pi(x)`` for a related own cell) and whether every ``x`` is related to its own cell."""
    grid = layers.grid
    if layers.reach is not None:
        # the error of every step lies in the box of its bounds; x - Pi(x) in the half cell,
        # where a reach relation starts (its initial box is at least the half cell)
        # (entered at step t0, the error at t lies in E_{t - t0}, inside E_t when the sets grow:
        # the initial box inside the deviation's, or an invariant set)
        reach = layers.reach
        rho = half_cell_norm(2.0 * np.asarray(reach.state_bound(None), dtype=float), Dw)
        sigma = half_cell_norm(grid.h, Dw)
        grows = reach.unbounded or bool(np.all(np.asarray(reach.initial) <= np.asarray(reach.deviation)))
        return np.array([rho]), np.array([sigma]), np.array([grows])
    eps = np.asarray(layers.eps, dtype=float)
    kappa = norm_ratio(layers.D, Dw)
    half_diag = half_cell_norm(grid.h, layers.D)
    return eps * kappa, eps * kappa, half_diag <= eps


def _cat(parts) -> np.ndarray:
    return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)


@dataclass(frozen=True, eq=False)
class SwitchSets:
    """The switching sets of Def. 6.1 for every grid layer.

    Attributes
    ----------
    to_waypoint : tuple of (cells, waypoints) per layer
        Sparse pairs sorted by cell: ``cells[k]`` may switch to ``waypoints[k]``.
    to_grid : ndarray of bool, shape (NR, W)
        Waypoint ``w`` may switch into layer ``i``.
    related : tuple of (waypoints, cells) per layer
        ``A_i(x_w)`` (over-approximated), sorted by waypoint, for the waypoints of ``to_grid``.
    n_cells, n_waypoints : int
        Grid cells and waypoints (the lengths of the group reductions).
    """

    to_waypoint: tuple[tuple[np.ndarray, np.ndarray], ...]
    to_grid: np.ndarray
    related: tuple[tuple[np.ndarray, np.ndarray], ...]
    n_cells: int = 0
    n_waypoints: int = 0
    _by_cell: tuple[Groups, ...] = field(init=False, repr=False)
    _by_waypoint: tuple[Groups, ...] = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "_by_cell", tuple(Groups.of(c, self.n_cells) for c, _ in self.to_waypoint))
        object.__setattr__(self, "_by_waypoint", tuple(Groups.of(w, self.n_waypoints) for w, _ in self.related))

    @classmethod
    def build(cls, layers, roadmap, *, chunk_elements: int = 100_000) -> SwitchSets:
        """Switching sets of grid layers ``layers`` (GridLayers) and ``roadmap``.

        Parameters
        ----------
        layers : GridLayers
        roadmap : WaypointRoadmap
        chunk_elements : int
            Largest number of (waypoint, cell) pairs held at once.
        """
        grid = layers.grid
        eps = np.asarray(layers.eps, dtype=float)
        n_w = int(roadmap.n_waypoints)
        if n_w:
            inside = Ellipsoid(roadmap.points, roadmap.Dw, roadmap.eps_w).inside_box(grid.box)
        else:
            inside = np.zeros(0, dtype=bool)
        rho, sigma, own = _relation_radii(layers, roadmap.Dw)
        to_grid = np.array([inside & ok for ok in own], dtype=bool).reshape(eps.size, n_w)
        L = np.linalg.cholesky(np.asarray(roadmap.Dw, dtype=float))
        to_wp = [([], []) for _ in eps]
        related = [([], []) for _ in eps]
        up, down = 1.0 + RADIUS_SLACK, 1.0 - RADIUS_SLACK
        points = np.asarray(roadmap.points, float)
        reach = axis_reach(roadmap.eps_w + float(max(rho.max(initial=0.0), sigma.max(initial=0.0))), roadmap.Dw)
        reach = reach + np.asarray(grid.h)
        for w, cells, multi in (_candidate_pairs(grid, points, reach, chunk_elements) if n_w else ()):
            diff = (grid.lower + (multi + 0.5) * grid.h - points[w]) @ L
            dist = np.sqrt(np.einsum("ki,ki->k", diff, diff))
            for k in range(eps.size):
                sel = dist * up + rho[k] <= roadmap.eps_w
                to_wp[k][0].append(cells[sel])
                to_wp[k][1].append(w[sel])
                if to_grid[k].any():
                    sel = (dist * down <= roadmap.eps_w + sigma[k]) & to_grid[k][w]
                    related[k][0].append(w[sel])
                    related[k][1].append(cells[sel])
        to_wp_sorted = []
        for c, w in to_wp:
            c, w = _cat(c), _cat(w)
            order = np.lexsort((w, c))
            to_wp_sorted.append((c[order], w[order]))
        rel = []
        for w, c in related:
            w, c = _cat(w), _cat(c)
            order = np.argsort(w, kind="stable")
            rel.append((w[order], c[order]))
        return cls(tuple(to_wp_sorted), to_grid, tuple(rel), grid.n_cells, n_w)

    def best_waypoint(self, Vw_live: np.ndarray, layer: int, *, return_arg: bool = True):
        """``max_{w : R_i(xhat) in E(x_w)} Vw[q, w]`` per live q and cell (-1: none) [and the w]."""
        _, wps = self.to_waypoint[layer]
        return self._by_cell[layer].max(Vw_live[:, wps], fill=-1.0, items=wps, return_arg=return_arg)

    def worst_related_cell(self, Vg_live_i: np.ndarray, layer: int) -> np.ndarray:
        """``min_{xhat in A_i(x_w)} V_i[q, xhat]`` per live q and waypoint (-1 where not allowed)."""
        _, cells = self.related[layer]
        out = self._by_waypoint[layer].min(Vg_live_i[:, cells], fill=np.inf)
        return np.where(self.to_grid[layer][None, :] & np.isfinite(out), out, -1.0)

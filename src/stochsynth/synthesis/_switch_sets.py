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

__all__ = ["FixedSwitches", "SwitchSets"]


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
class _CellSets:
    """The distinct sets of waypoints a cell may switch to (a few hundred where tens of thousands of
    cells have one): a maximum per set, then per cell a look-up.

    Attributes
    ----------
    waypoints : ndarray of int
        The waypoints of every distinct set, set after set, each ascending.
    groups : Groups
        The sets' positions in ``waypoints``.
    cells : ndarray of int
        The cells with a set.
    set_of_cell : ndarray of int
        The set of each of them.
    """

    waypoints: np.ndarray
    groups: Groups
    cells: np.ndarray
    set_of_cell: np.ndarray

    @classmethod
    def of(cls, cells: np.ndarray, waypoints: np.ndarray, n_waypoints: int) -> _CellSets:
        """From the pairs ``(cells[k], waypoints[k])`` sorted by cell, then waypoint."""
        by_cell = Groups.of(cells, max(int(cells.max(initial=-1)) + 1, 0))
        masks = np.zeros((by_cell.heads.size, max(1, -(-int(n_waypoints) // 8))), dtype=np.uint8)
        head_of_pair = np.repeat(np.arange(by_cell.heads.size), np.diff(np.r_[by_cell.starts, cells.size]))
        # each set as a bit mask over the waypoints, a byte per 8 of them (no word order to depend on)
        np.bitwise_or.at(masks, (head_of_pair, waypoints // 8), np.left_shift(1, waypoints % 8).astype(np.uint8))
        masks, set_of_cell = np.unique(masks, axis=0, return_inverse=True)
        bits = np.unpackbits(masks, axis=1, bitorder="little")
        owner, members = np.nonzero(bits)  # set by set, each ascending
        return cls(members.astype(np.int64), Groups.of(owner, masks.shape[0]), by_cell.heads,
                   np.asarray(set_of_cell, dtype=np.int64).ravel())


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
    _by_cell: tuple[_CellSets, ...] = field(init=False, repr=False)
    _by_waypoint: tuple[Groups, ...] = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "_by_cell", tuple(_CellSets.of(c, w, self.n_waypoints) for c, w in self.to_waypoint))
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
        """``max_{w : R_i(xhat) in E(x_w)} Vw[q, w]`` per live q and cell (-1: none) [and the w, the
        first maximiser in the order of the waypoints]."""
        sets = self._by_cell[layer]
        out = np.full((Vw_live.shape[0], self.n_cells), -1.0)
        if not return_arg:
            out[:, sets.cells] = sets.groups.max(Vw_live[:, sets.waypoints], fill=-1.0)[:, sets.set_of_cell]
            return out
        best, arg = sets.groups.max(Vw_live[:, sets.waypoints], fill=-1.0, items=sets.waypoints, return_arg=True)
        out[:, sets.cells] = best[:, sets.set_of_cell]
        chosen = np.full(out.shape, -1, dtype=np.int64)
        chosen[:, sets.cells] = arg[:, sets.set_of_cell]
        return out, chosen

    def worst_related_cell(self, Vg_live_i: np.ndarray, layer: int) -> np.ndarray:
        """``min_{xhat in A_i(x_w)} V_i[q, xhat]`` per live q and waypoint (-1 where not allowed)."""
        _, cells = self.related[layer]
        out = self._by_waypoint[layer].min(Vg_live_i[:, cells], fill=np.inf)
        return np.where(self.to_grid[layer][None, :] & np.isfinite(out), out, -1.0)


def _exclusive_cumsum(n: np.ndarray) -> np.ndarray:
    return np.cumsum(n) - n


@dataclass(frozen=True, eq=False)
class FixedSwitches:
    """The switches of a stationary policy as gathers over only the pairs it switches.

    The same values as the switching sets' reductions over every pair (a copy and a minimum over
    the same cells, bit for bit), at the cost of the pairs the policy uses.

    Attributes
    ----------
    to_waypoint : tuple of (positions, sources) per layer
        Flat ``(live q, cell)`` positions that switch to a waypoint and the flat ``(live q,
        waypoint)`` edge value each takes.
    to_grid : tuple of (targets, allowed, gather, starts) per layer
        Flat ``(live q, waypoint)`` positions that switch into the layer (their value 0 unless
        allowed), the allowed ones, the flat ``(live q, cell)`` values of their related cells and
        where each one's cells start.
    """

    to_waypoint: tuple[tuple[np.ndarray, np.ndarray], ...]
    to_grid: tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], ...]

    @classmethod
    def of(cls, sets: SwitchSets, grid_to_waypoint: np.ndarray, waypoint_to_grid: np.ndarray) -> FixedSwitches:
        """The gathers of the live decisions ``grid_to_waypoint`` ``(NR, n_live, N)`` and
        ``waypoint_to_grid`` ``(n_live, W)`` (-1: no switch).

        Parameters
        ----------
        sets : SwitchSets
        grid_to_waypoint, waypoint_to_grid : ndarray of int
        """
        n_layers, _, n_cells = grid_to_waypoint.shape
        n_w = waypoint_to_grid.shape[1]
        to_waypoint = []
        for i in range(n_layers):
            chosen = grid_to_waypoint[i].reshape(-1)
            positions = np.flatnonzero(chosen >= 0)
            to_waypoint.append((positions, (positions // n_cells) * n_w + chosen[positions]))
        to_grid = []
        for i in range(n_layers):
            targets = np.flatnonzero(np.asarray(waypoint_to_grid).reshape(-1) == i)
            q, w = np.divmod(targets, n_w) if n_w else (targets, targets)
            groups, cells = sets._by_waypoint[i], sets.related[i][1]
            count, first = np.zeros(n_w, np.int64), np.zeros(n_w, np.int64)
            count[groups.heads] = np.diff(np.r_[groups.starts, cells.size])
            first[groups.heads] = groups.starts
            allowed = sets.to_grid[i][w] & (count[w] > 0)
            q, w = q[allowed], w[allowed]
            n = count[w]
            offsets = np.repeat(first[w] - _exclusive_cumsum(n), n) + np.arange(int(n.sum()))
            gather = np.repeat(q, n) * n_cells + cells[offsets]
            to_grid.append((targets, targets[allowed], gather, _exclusive_cumsum(n)))
        return cls(tuple(to_waypoint), tuple(to_grid))

    def apply(self, g_step: np.ndarray, e_live: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The grid values ``(NR, n_live, N)`` after the switches (``g_step`` raised in place) and the
        live waypoint values ``(n_live, W)``, from the grid step ``g_step`` and the edges' ``e_live``."""
        g_step = np.ascontiguousarray(g_step)  # the same array when contiguous
        g_flat = g_step.reshape(g_step.shape[0], -1)  # a view
        w_live = np.array(e_live, order="C")
        w_flat = w_live.reshape(-1)
        for i, (targets, allowed, gather, starts) in enumerate(self.to_grid):
            w_flat[targets] = 0.0  # no related cell allowed: 0, as the full reduction's -1 clipped
            if allowed.size:
                w_flat[allowed] = np.maximum(np.minimum.reduceat(g_flat[i][gather], starts), 0.0)
        e_flat = np.ascontiguousarray(e_live).reshape(-1)
        for i, (positions, sources) in enumerate(self.to_waypoint):  # after the reads of the grid step
            g_flat[i][positions] = e_flat[sources]
        return g_step, w_live

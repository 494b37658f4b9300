"""Result of the robust (multi-layered) value iteration."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ShapeError

__all__ = ["SynthesisResult", "ValueStats"]


@dataclass(frozen=True)
class ValueStats:
    """Summary of a bound over grid cells: ``max``, ``mean`` and ``min_nonzero``."""

    max: float
    mean: float
    min_nonzero: float | None

    def as_dict(self) -> dict:
        return {"max": self.max, "mean": self.mean, "min_nonzero": self.min_nonzero}


@dataclass(frozen=True, eq=False)
class SynthesisResult:
    """Values and policy of the robust dynamic programme over the grid x DFA product.

    Attributes
    ----------
    abstraction : GridAbstraction
        The abstraction the values refer to (``abstraction.grid`` gives the cells).
    dfa : DFA
    regions : RegionSet
    eps : ndarray, shape (NR,)
        Precision of each layer.
    delta : ndarray, shape (NR, NR)
        Probability deviation of the switch i -> j.
    D : ndarray, shape (n, n)
        Weighting matrix of the relations ``||x - xhat||_D <= eps_i``.
    values : ndarray, shape (NR, n_states, N)
        ``V(xhat, q, i)`` of eq:Tmu-epsdel; 1 on accepting DFA states, 0 on traps.
    policy_values : ndarray or None, shape (NR, n_states, N)
        The stored stationary policy evaluated by its own operator (infinite horizon): the
        bound certified for the refined controller; ``probability`` and ``value_stats`` use it.
    policy_input : ndarray, shape (NR, n_states, N)
        Index into ``abstraction.inputs.points`` of the abstract input.
    policy_layer : ndarray, shape (NR, n_states, N)
        Layer ``j`` of the switching action ``s_ij``.
    policy_input_by_step, policy_layer_by_step : ndarray or None, shape (horizon, NR, n_states, N)
        For a finite horizon: the time-varying policy, entry ``k`` used when ``k`` steps
        remain... stored so that entry ``t`` is applied at time ``t`` (``horizon - t`` steps to go).
    iterations : int
        Number of sweeps of the operator.
    converged : bool
        Whether the sup-norm change fell below ``tolerance`` (always True for a finite horizon
        that ran all its sweeps).
    final_change : float
        Sup-norm change of the last sweep.
    horizon : int or None
    switching : str
        ``"optimal"``, ``"surrogate"`` or ``"single"``.
    timings : dict
        Seconds per phase (``labelling``, ``sweeps``, ``surrogate``, ``policy``, ``total``).
    """

    abstraction: object
    dfa: object
    regions: object
    eps: np.ndarray
    delta: np.ndarray
    D: np.ndarray
    values: np.ndarray
    policy_input: np.ndarray
    policy_layer: np.ndarray
    iterations: int
    converged: bool
    final_change: float
    tolerance: float
    horizon: int | None
    switching: str
    timings: dict = field(default_factory=dict)
    masks: np.ndarray | None = None
    policy_input_by_step: np.ndarray | None = None
    policy_layer_by_step: np.ndarray | None = None
    policy_values: np.ndarray | None = None
    policy_iterations: int = 0

    @property
    def certified_values(self) -> np.ndarray:
        """Bound certified for the stored controller: ``policy_values`` when evaluated.

        For a finite horizon the time-varying policy attains ``values`` exactly; for an infinite
        horizon the stationary policy is evaluated by its own operator (see ``synthesize``).
        """
        return self.values if self.policy_values is None else self.policy_values

    @property
    def grid(self):
        return self.abstraction.grid

    @property
    def n_layers(self) -> int:
        return int(self.eps.shape[0])

    def values_grid(self) -> np.ndarray:
        """Values reshaped to ``(NR, n_states, *cells)``."""
        return self.values.reshape(self.values.shape[:2] + tuple(self.grid.cells))

    def initial_dfa_state(self, x0) -> int:
        """Index of ``qbar0 = tau(q0, L(C x0))`` (notes section 1)."""
        x0 = self._point(x0)
        y0 = x0 @ np.asarray(self.abstraction.system.C).T
        letter = int(self.regions.label(y0[None, :])[0])
        return int(self.dfa.table[self.dfa.initial_index, letter])

    def _point(self, x0) -> np.ndarray:
        x0 = np.asarray(x0, dtype=float)
        n = self.grid.dim
        if x0.shape != (n,):
            raise ShapeError(f"x0 must have shape ({n},), got shape {x0.shape}")
        return x0

    def related_cells(self, x0, layer: int) -> np.ndarray:
        """Flat indices of the cells ``xhat`` with ``||x0 - xhat||_D <= eps_layer``."""
        x0 = self._point(x0)
        grid = self.grid
        eps = float(self.eps[layer])
        # Search box in index space: ||x - xhat||_D <= eps implies |x - xhat|_k <= eps * sqrt((D^-1)_kk).
        reach = eps * np.sqrt(np.diag(np.linalg.inv(self.D)))
        lo = np.floor((x0 - reach - grid.box.lower) / grid.h - 0.5).astype(int)
        hi = np.ceil((x0 + reach - grid.box.lower) / grid.h - 0.5).astype(int)
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, np.asarray(grid.cells) - 1)
        if np.any(hi < lo):
            return np.zeros(0, dtype=np.int64)
        ranges = [np.arange(a, b + 1) for a, b in zip(lo, hi)]
        multi = np.stack(np.meshgrid(*ranges, indexing="ij"), axis=-1).reshape(-1, grid.dim)
        centres = grid.box.lower + (multi + 0.5) * grid.h
        diff = centres - x0
        inside = np.einsum("ki,ij,kj->k", diff, self.D, diff) <= eps**2 * (1 + 1e-12)
        return grid.to_flat(multi[inside])

    def initial_state(self, x0) -> tuple[int, int, int, float]:
        """The controller's start ``(cell, q, layer, bound)`` following eq:R.

        Among all layers ``i`` and all cells ``xhat`` related to ``x0`` by ``R_i`` the one with
        the largest value ``V(xhat, qbar0, i)`` is chosen.  ``cell`` is -1 when ``x0`` is related
        to no cell (or when ``qbar0`` is already accepting or a trap).
        """
        q = self.initial_dfa_state(x0)
        if self.dfa.accepting_mask[q]:
            return -1, q, 0, 1.0
        best = (-1, q, 0, 0.0)
        if self.dfa.trap_mask[q]:
            return best
        for i in range(self.n_layers):
            cells = self.related_cells(x0, i)
            if cells.size == 0:
                continue
            vals = self.certified_values[i, q, cells]
            k = int(np.argmax(vals))
            if vals[k] > best[3] or best[0] < 0:
                best = (int(cells[k]), q, i, float(vals[k]))
        return best

    def probability(self, x0) -> float:
        """Certified lower bound on the satisfaction probability from ``x0`` (eq:R)."""
        return self.initial_state(x0)[3]

    def value_stats(self, q: int | None = None, layer: int | None = None) -> ValueStats:
        """Statistics of the best-layer bound over cells for DFA state ``q`` (default: q0)."""
        q = self.dfa.initial_index if q is None else q
        V = self.certified_values
        v = V[:, q, :].max(axis=0) if layer is None else V[layer, q, :]
        nz = v[v > 0]
        return ValueStats(
            max=float(v.max()),
            mean=float(v.mean()),
            min_nonzero=float(nz.min()) if nz.size else None,
        )

    def summary(self) -> str:
        lines = [
            f"robust value iteration ({self.switching} switching, {self.n_layers} layer(s))",
            f"  eps   = {np.array2string(self.eps, precision=4)}",
            f"  delta = {np.array2string(self.delta, precision=4)}",
            f"  sweeps = {self.iterations}, converged = {self.converged} "
            f"(last change {self.final_change:.2e}, tolerance {self.tolerance:.1e})",
        ]
        if self.policy_values is not None:
            gap = float(np.max(self.values - self.policy_values))
            lines.append(
                f"  stored policy evaluated in {self.policy_iterations} sweeps; "
                f"largest gap to the fixed point {gap:.2e}"
            )
        s = self.value_stats()
        lines.append(
            f"  bound over cells for q0: max {s.max:.4f}, mean {s.mean:.4f}, "
            f"min nonzero {s.min_nonzero if s.min_nonzero is None else round(s.min_nonzero, 6)}"
        )
        lines.append("  timings: " + ", ".join(f"{k} {v:.3f} s" for k, v in self.timings.items()))
        return "\n".join(lines)

    def __str__(self):
        return self.summary()

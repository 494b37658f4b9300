"""The result of the similarity quantification (Lemma A.1): certified ``(eps, delta_ij)``."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validation import readonly_array
from ..model import Box, LinearStochasticSystem

__all__ = ["SimilarityResult"]


@dataclass(frozen=True, eq=False)
class SimilarityResult:
    """Certified (eps, delta) of a grid abstraction (Lemma A.1), one entry per switch i -> j.

    Attributes
    ----------
    precisions : numpy.ndarray, shape (NR,)
        The precisions ``eps_i`` of the layers.
    delta_matrix : numpy.ndarray, shape (NR, NR)
        ``delta_ij`` for the switch from layer i to layer j (rounded up; 1 for a switch marked
        infeasible with ``infeasible_switch="one"``).
    alpha : numpy.ndarray, shape (NR, NR)
        ``eps_j / eps_i``.
    D : numpy.ndarray, shape (n, n)
        Weighting matrix of the relations, ``C^T C <= D`` holds.
    F : numpy.ndarray, shape (NR, NR, nw, n)
        Noise-shift gains ``gamma = F_ij (x - xh)`` (used by the coupling kernel).
    r : numpy.ndarray, shape (NR, NR)
        Certified shift radii (``inf`` for an infeasible switch).
    lam : numpy.ndarray, shape (NR, NR)
        S-procedure multipliers ``lambda_ij`` (NaN for an infeasible switch).
    status, solver : tuple of tuple of str
        Solver status and solver name per switch.
    deviation : numpy.ndarray, shape (n,)
        Per-axis bound of the abstraction's deviation set.
    K : numpy.ndarray or None, shape (m, n)
        Interface gain of ``u = uh + K (x - xh)``; None for ``u = uh``.
    input_share : float
        Fraction of the input box's half width reserved for ``K (x - xh)``.
    abstract_inputs : Box
        The part of the input box left to the abstract inputs ``uh``.
    D_source : str
        ``"given"``, ``"C^T C"`` or ``"optimised"``.
    scalar : bool
        Whether a single scalar precision was asked for.
    notes : tuple of str
        Solver messages that did not stop the computation (an inaccurate status whose point
        passed the independent check, a solver that failed before another succeeded); the
        solvers' own warnings are captured here and never printed.
    system : LinearStochasticSystem or None
        The system the relations were quantified for (checked by ``GridLayers``).
    """

    precisions: np.ndarray
    delta_matrix: np.ndarray
    alpha: np.ndarray
    D: np.ndarray
    F: np.ndarray
    r: np.ndarray
    lam: np.ndarray
    status: tuple[tuple[str, ...], ...]
    solver: tuple[tuple[str, ...], ...]
    deviation: np.ndarray
    K: np.ndarray | None
    input_share: float
    abstract_inputs: Box
    D_source: str
    scalar: bool
    notes: tuple[str, ...] = field(default=())
    system: LinearStochasticSystem | None = field(default=None, repr=False)

    def __post_init__(self):
        for name in ("precisions", "delta_matrix", "alpha", "D", "F", "r", "lam", "deviation"):
            object.__setattr__(self, name, readonly_array(getattr(self, name)))
        if self.K is not None:
            object.__setattr__(self, "K", readonly_array(self.K))

    @property
    def n_layers(self) -> int:
        return int(self.precisions.shape[0])

    @property
    def eps(self):
        """The precision(s): a float for a scalar request, else the array of precisions."""
        return float(self.precisions[0]) if self.scalar else self.precisions

    @property
    def delta(self):
        """delta: a float for a scalar precision, else the ``(NR, NR)`` matrix ``delta_ij``."""
        return float(self.delta_matrix[0, 0]) if self.scalar else self.delta_matrix

    def summary(self) -> str:
        """A few lines explaining the result."""
        interface = "u = uh" if self.K is None else (
            f"u = uh + K (x - xh), {self.input_share:.3g} of the input half width reserved"
        )
        lines = [
            f"similarity quantification (Lemma A.1), {self.n_layers} layer(s), "
            f"interface {interface}",
            f"  deviation box: +-{np.array2string(self.deviation, precision=5)}",
            f"  D ({self.D_source}) = {np.array2string(self.D, precision=5).replace(chr(10), ' ')}",
            "  relations: ||x - xh||_D <= eps_i, eps = "
            + np.array2string(self.precisions, precision=5),
        ]
        for i in range(self.n_layers):
            for j in range(self.n_layers):
                lines.append(
                    f"  switch {i}->{j} (eps {self.precisions[i]:g} -> {self.precisions[j]:g}, "
                    f"alpha {self.alpha[i, j]:.4g}): delta = {self.delta_matrix[i, j]:.6g}, "
                    f"r = {self.r[i, j]:.6g}, lambda = {self.lam[i, j]:.4g} "
                    f"[{self.solver[i][j] or '-'}: {self.status[i][j]}]"
                )
        lines += [f"  note: {note}" for note in self.notes]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()

    def __repr__(self) -> str:
        return (
            f"SimilarityResult(eps={self.eps!r}, delta={np.round(self.delta, 6).tolist()!r}, "
            f"D_source={self.D_source!r})"
        )

"""Grid layers of a synthesis problem: an abstraction and the relation its labels rest on.

:class:`GridLayers` takes eps, delta, D and K from a similarity result (eq:Tmu-epsdel), one
delta = 0 layer from a reach relation or a robust abstraction, or given numbers (recorded as
not verified), and checks ``C^T C <= D`` (eq:LMI_D).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validation import as_matrix, as_positive_definite, readonly_array
from ..abstraction import RobustAbstraction
from ..errors import InvalidValueError, ShapeError
from ..model import BoxMargin
from ..model.geometry import RADIUS_SLACK
from ..similarity import ReachRelation, reach_relation
from ._certification import Certification

if TYPE_CHECKING:
    from ..abstraction import Grid, GridAbstraction, RobustAbstraction
    from ..similarity import ReachRelation, SimilarityResult

__all__ = ["GridLayers", "coordinate_rounding"]


#: Largest ``lambda_max(C D^-1 C^T)`` accepted as ``C^T C <= D`` (eq:LMI_D) up to rounding.
LMI_D_TOLERANCE = 1e-9


def _as_eps(eps) -> np.ndarray:
    e = np.atleast_1d(np.asarray(eps, dtype=float))
    if e.ndim != 1 or e.size == 0:
        raise ShapeError(f"eps must be a number or a 1-D vector (one precision per layer), got shape {e.shape}")
    if not np.all(np.isfinite(e)) or np.any(e < 0):
        raise InvalidValueError(f"eps must be finite and >= 0, got {e.tolist()}")
    return e


def _as_delta(delta, nr: int) -> np.ndarray:
    d = np.asarray(delta, dtype=float)
    if d.ndim == 0:
        d = np.full((nr, nr), float(d)) if nr == 1 else d
    if d.shape != (nr, nr):
        raise ShapeError(f"delta must have shape ({nr}, {nr}) for {nr} layer(s), got shape {d.shape}")
    if not np.all(np.isfinite(d)) or np.any(d < 0) or np.any(d > 1):
        raise InvalidValueError(f"delta entries must lie in [0, 1], got {d.tolist()}")
    return d


#: Relative rounding of grid coordinates added to a reach relation's start box and deviation.
_COORDINATE_ROUNDING = 8 * float(np.finfo(float).eps)


def coordinate_rounding(grid) -> np.ndarray:
    """Per axis, a bound on the rounding of a grid's coordinates (cell edges, centres, a point's cell).

    Parameters
    ----------
    grid : Grid
    """
    return _COORDINATE_ROUNDING * (np.abs(grid.lower) + np.abs(grid.upper) + np.asarray(grid.h, dtype=float))


def _check_linear_model(abstraction, reasons: list[str]) -> None:
    if abstraction.dynamics is not None:
        reasons.append("the abstraction was built with custom dynamics f(x, u): the relation is "
                       "quantified for the linear model A x + B u + c, not for f")


def _check_input_points(abstraction, box, what: str, reasons: list[str]) -> None:
    """The abstract inputs must lie in the box the relation keeps for uhat (U itself without K)."""
    pts = np.asarray(abstraction.inputs.points, dtype=float)
    if not np.all(box.contains(pts)):
        reasons.append(
            f"the abstraction's input points leave the box {what} keeps for uhat ({box!r}): "
            "u = uhat + K (x - xhat) may leave U; build the inputs on its abstract_inputs"
        )


def output_gain(C: np.ndarray, D: np.ndarray) -> float:
    """``lambda_max(C D^-1 C^T)``: ``||y - yhat|| <= sqrt(gain) ||x - xhat||_D``."""
    M = C @ np.linalg.solve(D, C.T)
    return float(np.linalg.eigvalsh(0.5 * (M + M.T)).max()) if M.size else 0.0


@dataclass(frozen=True)
class _Given:
    """The ``eps``, ``delta``, ``D`` and ``K`` given to :class:`GridLayers` (``None``: not given)."""

    eps: Any = None
    delta: Any = None
    D: Any = None
    K: Any = None

    @property
    def any(self) -> bool:
        """Whether any of them was given."""
        return self.eps is not None or self.delta is not None or self.D is not None or self.K is not None


@dataclass(frozen=True)
class _LayerSource:
    """What grid layers take from their relation: eps, delta, D (unchecked) and K (unchecked), the
    relation kept, and a robust abstraction's cell margins."""

    eps: np.ndarray
    delta: np.ndarray
    D: Any
    K: Any
    similarity: SimilarityResult | None = None
    reach: ReachRelation | None = None
    reach_given: ReachRelation | None = None
    cell_margin: np.ndarray | None = None


def _layer_source(abstraction, similarity, given: _Given, reasons: list[str]) -> _LayerSource:
    """The layers' relation: a robust abstraction's own, a reach relation, a similarity result, or eps and delta given."""

    if isinstance(abstraction, RobustAbstraction):
        return _robust_source(abstraction, similarity, given, reasons)
    if isinstance(similarity, ReachRelation):
        if given.any:
            raise InvalidValueError("with a ReachRelation give no eps, delta, D or K: they are the relation's")
        used, eps, delta, D, K = GridLayers._from_reach(abstraction, similarity, reasons)
        return _LayerSource(eps, delta, D, K, reach=used, reach_given=similarity)
    if similarity is not None:
        eps, delta, D, K = GridLayers._from_similarity(abstraction, similarity, given.eps, given.delta, given.D,
                                                       given.K, reasons)
        return _LayerSource(eps, delta, D, K, similarity=similarity)
    return _given_source(abstraction, given, reasons)


def _robust_source(abstraction, similarity, given: _Given, reasons: list[str]) -> _LayerSource:
    """A robust abstraction is its own relation (the state is in its cell): one layer, delta = 0."""
    if similarity is not None or given.any:
        raise InvalidValueError("a robust abstraction (nonlinear system) is its own relation: the state is in "
                                "its cell; give no similarity, eps, delta, D or K")
    system = abstraction.system
    cell_margin = readonly_array(abstraction.label_margin + coordinate_rounding(abstraction.grid)
                                 @ np.abs(np.asarray(system.C, float)).T)
    if not getattr(system, "certified_enclosure", True):
        reasons.append("the enclosure of f on the cells was given by the user (not verified by the tool)")
    return _LayerSource(np.array([float(np.max(cell_margin))]), np.zeros((1, 1)), np.eye(system.n), None,
                        cell_margin=cell_margin)


def _given_source(abstraction, given: _Given, reasons: list[str]) -> _LayerSource:
    """``eps``, ``delta`` and ``D`` given without a relation: used, and reported as not verified."""
    if given.eps is None or given.delta is None:
        raise InvalidValueError(
            "GridLayers needs a SimilarityResult (GridLayers(abstraction, similarity)) or "
            "eps= and delta= (and D=)"
        )
    eps = _as_eps(given.eps)
    delta = _as_delta(given.delta, eps.size)
    D = given.D
    if D is None:
        if np.any(eps > 0):
            raise InvalidValueError(
                "D is required with eps > 0: pass the SimilarityResult "
                "(GridLayers(abstraction, similarity)) or D=similarity.D"
            )
        D = np.eye(abstraction.system.n)
    reasons.append("delta was given without a similarity quantification (not verified by Lemma A.1)")
    return _LayerSource(eps, delta, D, given.K)


def _checked_output_gain(system, D: np.ndarray, source: _LayerSource) -> float:
    """``lambda_max(C D^-1 C^T)`` where eq:LMI_D must hold (else 0), checked to be at most 1."""
    # eq:LMI_D matters only for layers with a relation (eps > 0): labels of eps = 0 are exact
    gain = (output_gain(np.asarray(system.C, float), D)
            if np.any(source.eps > 0) and source.reach is None and source.cell_margin is None else 0.0)
    if gain > 1.0 + LMI_D_TOLERANCE:
        raise InvalidValueError(
            f"D violates C^T C <= D (eq:LMI_D): lambda_max(C D^-1 C^T) = {gain:.6g} > 1; "
            "use the D of the similarity quantification"
        )
    return gain


@dataclass(frozen=True, eq=False, init=False)
class GridLayers:
    """Homogeneous grid layers on one abstraction (eq:Tmu-epsdel).

    Give the similarity quantification whole (``GridLayers(abstraction, similarity)``): eps,
    delta, D and K are taken from it, so none can be forgotten.  Without it, ``eps``, ``delta``
    and ``D`` are required and the bound is reported as not certified (nothing verified delta).
    A :class:`~stochsynth.similarity.ReachRelation` instead gives one layer with delta = 0 whose
    labels at step ``t`` use the error box of that step (or of every step, for an unbounded
    relation); its ``eps`` is the largest label margin (reported only) and ``D`` the identity
    (unused).  ``reach`` is the relation used (recomputed from its parameters and padded by the
    rounding of the grid's coordinates), ``reach_given`` the one given.

    Parameters
    ----------
    abstraction : GridAbstraction
    similarity : SimilarityResult or ReachRelation, optional
        From :func:`stochsynth.quantify` on ``abstraction.deviation`` (or a larger one), or from
        :func:`stochsynth.reach_relation` on the same deviation and the grid's half cell.
    eps : float or array_like, shape (NR,), optional
        Precisions of the layers (default: the similarity's; must equal them when both given).
    delta : float or array_like, shape (NR, NR), optional
        ``delta[i, j]`` of the switch i -> j.  Default: the similarity's.  A larger override keeps
        the bound certified; a smaller one is used but reported as not certified.
    D : array_like, shape (n, n), optional
        Weighting matrix of ``||x - xhat||_D <= eps_i``; required without ``similarity`` (when
        some ``eps > 0``), and equal to the similarity's when both are given.
    K : array_like, shape (m, n), optional
        Interface gain of ``u = uhat + K (x - xhat)`` (default: the similarity's).
    masks : array_like of bool, shape (NR, N) or (N,), optional
        Partial value iteration: layer i is computed on ``masks[i]`` only, 0 elsewhere.

    Raises
    ------
    ShapeError, InvalidValueError
        Naming the argument (e.g. ``C^T C <= D`` failing, with the offending eigenvalue).
    """

    abstraction: GridAbstraction | RobustAbstraction
    similarity: SimilarityResult | None
    reach: ReachRelation | None
    reach_given: ReachRelation | None
    eps: np.ndarray
    delta: np.ndarray
    D: np.ndarray
    K: np.ndarray | None
    masks: np.ndarray | None
    label_eps: np.ndarray
    certification: Certification
    cell_margin: np.ndarray | None

    def __init__(self, abstraction: GridAbstraction | RobustAbstraction,
                 similarity: SimilarityResult | ReachRelation | None = None, *,
                 eps=None, delta=None, D=None, K=None, masks=None):
        system = abstraction.system
        reasons: list[str] = []
        source = _layer_source(abstraction, similarity, _Given(eps, delta, D, K), reasons)
        D = as_positive_definite("D", source.D, system.n)
        gain = _checked_output_gain(system, D, source)
        if np.any(source.eps == 0) and source.cell_margin is None:
            zero = [int(i) for i in np.flatnonzero(source.eps == 0)]
            reasons.append(f"layer(s) {zero} have eps = 0: no simulation relation, no guarantee")
        K = None if source.K is None else as_matrix("K", source.K, (system.m, system.n))
        label_eps = source.eps * np.sqrt(max(gain, 1.0)) * (1.0 + RADIUS_SLACK)
        object.__setattr__(self, "abstraction", abstraction)
        object.__setattr__(self, "similarity", source.similarity)
        object.__setattr__(self, "reach", source.reach)
        object.__setattr__(self, "reach_given", source.reach_given)
        object.__setattr__(self, "eps", readonly_array(source.eps))
        object.__setattr__(self, "delta", readonly_array(source.delta))
        object.__setattr__(self, "D", D)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "masks", self._check_masks(masks, source.eps.size, abstraction.grid.n_cells))
        object.__setattr__(self, "label_eps", readonly_array(label_eps))
        object.__setattr__(self, "certification", Certification(tuple(reasons)))
        object.__setattr__(self, "cell_margin", source.cell_margin)

    @property
    def robust(self) -> bool:
        """Whether the layer is a robust abstraction of a nonlinear system (the state is in its cell)."""
        return self.cell_margin is not None

    @staticmethod
    def _from_similarity(abstraction, similarity, eps, delta, D, K, reasons):
        sim_eps = np.asarray(similarity.precisions, dtype=float)
        sim_delta = np.asarray(similarity.delta_matrix, dtype=float)
        if eps is not None and not np.array_equal(_as_eps(eps), sim_eps):
            raise InvalidValueError(
                f"eps {np.atleast_1d(eps).tolist()} differs from the similarity result's {sim_eps.tolist()}"
            )
        if D is not None and not np.allclose(np.asarray(D, float), similarity.D, rtol=1e-12, atol=1e-12):
            raise InvalidValueError("D differs from the similarity result's D; leave D out to use it")
        sim_K = None if similarity.K is None else np.asarray(similarity.K, float)
        if K is not None and (sim_K is None or not np.allclose(np.asarray(K, float), sim_K)):
            raise InvalidValueError("K differs from the similarity result's interface gain; leave K out to use it")
        sim_system = similarity.system
        if sim_system is None:
            reasons.append("the similarity result does not record the system it was quantified for")
        elif not sim_system.same_model(abstraction.system):
            raise InvalidValueError("the similarity result was quantified for a different system than the abstraction's")
        _check_linear_model(abstraction, reasons)
        _check_input_points(abstraction, similarity.abstract_inputs, "the similarity result", reasons)
        dev_needed = np.asarray(abstraction.deviation, dtype=float)
        dev_used = np.asarray(similarity.deviation, dtype=float)
        if dev_used.shape != dev_needed.shape or np.any(dev_used < dev_needed):
            reasons.append(
                f"the relation was quantified for the deviation {dev_used.tolist()}, below the "
                f"kernel's own {dev_needed.tolist()} (Lemma A.1 does not cover this abstraction)"
            )
        if delta is None:
            delta = sim_delta
        else:
            delta = _as_delta(delta, sim_eps.size)
            if np.any(delta < sim_delta):
                reasons.append(
                    f"delta {np.round(delta, 6).tolist()} is below the Lemma A.1 value "
                    f"{np.round(sim_delta, 6).tolist()}"
                )
        return sim_eps, delta, similarity.D, sim_K

    @staticmethod
    def _from_reach(abstraction, reach, reasons):
        """Check a reach relation against the abstraction and recompute its bounds (padded)."""

        if not reach.system.same_model(abstraction.system):
            raise InvalidValueError("the reach relation was computed for a different system than the abstraction's")
        _check_linear_model(abstraction, reasons)
        dev_needed = np.asarray(abstraction.deviation, dtype=float)
        if np.any(reach.deviation < dev_needed):
            reasons.append(
                f"the reach relation was computed for the deviation {reach.deviation.tolist()}, below "
                f"the kernel's own {dev_needed.tolist()}"
            )
        grid = abstraction.grid
        half_cell = 0.5 * np.asarray(grid.h, dtype=float)
        if np.any(reach.initial < half_cell):
            reasons.append(
                f"the reach relation starts from the error box {reach.initial.tolist()}, smaller than "
                f"the grid's half cell {half_cell.tolist()} (a start in a cell may lie outside it)"
            )
        # The bounds used are recomputed from the relation's parameters, each padded by the
        # rounding of the grid's coordinates (a point's cell and a snapped mean may miss h/2 by ulps).
        steps = None if reach.unbounded else reach.steps
        own = reach_relation(reach.system, reach.deviation, reach.initial, steps=steps, K=reach.K)
        pad = coordinate_rounding(grid)
        used = reach_relation(reach.system, np.maximum(reach.deviation, dev_needed) + pad,
                              np.maximum(reach.initial, half_cell) + pad, steps=steps, K=reach.K)
        below = np.any(reach.output_bounds < own.output_bounds) or np.any(reach.state_bounds < own.state_bounds)
        if reach.invariant is not None and own.invariant is not None:
            below = below or np.any(reach.invariant.output < own.invariant.output) or \
                np.any(reach.invariant.state < own.invariant.state)
        if below:
            reasons.append("the reach relation's bounds are below those recomputed from its parameters "
                           "(the recomputed ones are used)")
        _check_input_points(abstraction, used.abstract_inputs, "the reach relation", reasons)
        margins = used.output_bounds if used.invariant is None else np.vstack([used.output_bounds, used.invariant.output])
        eps = np.array([float(np.max(margins, initial=0.0))])
        return used, eps, np.zeros((1, 1)), np.eye(abstraction.system.n), used.K

    def label_margin(self, layer: int, t: int | None = None):
        """What the labels of ``layer`` at step ``t`` allow around ``C xhat``.

        A Euclidean radius (eq:LMI_D, constant in time), or with a reach relation the
        :class:`~stochsynth.model.BoxMargin` of step ``t``.

        Parameters
        ----------
        layer : int
        t : int, optional
            Step of the successor; with a reach relation ``None`` means every step (an unbounded
            relation's invariant margins; else its last step's, used past a horizon).
        """

        if self.cell_margin is not None:
            return BoxMargin(self.cell_margin)
        if self.reach is None:
            return float(self.label_eps[layer])

        return BoxMargin(self.reach.label_margin(t))

    @staticmethod
    def _check_masks(masks, nr: int, n_cells: int):
        if masks is None:
            return None
        m = np.asarray(masks, dtype=bool)
        if m.shape == (n_cells,):
            m = np.broadcast_to(m, (nr, n_cells))
        if m.shape != (nr, n_cells):
            raise ShapeError(f"masks must have shape ({nr}, {n_cells}) (layers, cells), got shape {m.shape}")
        return readonly_array(m, bool)

    @property
    def n_layers(self) -> int:
        """Number of layers ``NR``."""
        return int(self.eps.shape[0])

    @property
    def grid(self) -> Grid:
        """The abstraction's grid."""
        return self.abstraction.grid


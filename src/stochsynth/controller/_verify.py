"""``verify_controller``: does a stored controller still certify what its file claims?

The abstraction is rebuilt from the stored system, grid, inputs and kernel, the relation from
its stored parameters (a reach relation recomputed; an (eps, delta) relation's multipliers,
gains and radii checked against Lemma A.1's LMIs), a roadmap's edges recomputed from their
inputs and checked, and the stored policy is evaluated on it as its synthesis did: from 0, or
from the stored solve iterate checked again (:attr:`SolverStats.evaluation_seeded`;
:func:`stochsynth.synthesis.evaluate_policy`); its values must agree with the stored certified
values to a stated tolerance, and a point start's first input with the one recomputed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from .._options import Evaluation
from ..abstraction import RobustAbstraction, TensorSettings, build_abstraction, build_robust_abstraction
from ..roadmap import check_roadmap
from ..similarity import check_similarity
from ..synthesis import (
    GridLayers,
    PointStart,
    SynthesisProblem,
    SynthesisResult,
    Values,
    certified_margin,
    evaluate_policy,
    point_start,
)
from ._file import ControllerFile, read_controller_file, restore_result

__all__ = ["VERIFY_TOLERANCE", "VerifyReport", "verify_controller"]

#: Largest difference between recomputed and stored values accepted by :func:`verify_controller`.
VERIFY_TOLERANCE = 1e-9


@dataclass(frozen=True, eq=False)
class VerifyReport:
    """The outcome of :func:`verify_controller`.

    Attributes
    ----------
    file : ControllerFile
    passed : bool
        The recomputed values agree with the stored ones within :attr:`tolerance` and none of
        the stored ones lies above its recomputed value by more than
        :func:`stochsynth.synthesis.certified_margin` (the recomputed values are what the
        re-evaluation certifies), the stored bound was certified, and so is the rebuilt problem.
    max_difference : float
        Largest ``|recomputed - stored|`` over every value.
    tolerance : float
    stored_bound, recomputed_bound : float or None
        At the stored point start's x0 (``None`` for a cell start).
    reasons : tuple of str
        Why it did not pass (empty when it did).
    sweeps : int
        Sweeps of the re-evaluation.
    """

    file: ControllerFile
    passed: bool
    max_difference: float
    tolerance: float
    stored_bound: float | None
    recomputed_bound: float | None
    reasons: tuple[str, ...]
    sweeps: int

    def __str__(self) -> str:
        head = "PASSED" if self.passed else "FAILED"
        lines = [f"{head}: {self.file.path}",
                 f"  stored policy re-evaluated on a rebuilt abstraction in {self.sweeps} sweeps; largest "
                 f"difference to the stored values {self.max_difference:.3g} (tolerance {self.tolerance:.1g})"]
        if self.stored_bound is not None:
            lines.append(f"  bound at x0: stored {self.stored_bound:.10g}, recomputed {self.recomputed_bound:.10g}")
        lines += [f"  {why}" for why in self.reasons]
        return "\n".join(lines)


def _rebuilt_layers(restored: GridLayers) -> tuple[GridLayers, tuple[str, ...]]:
    """The restored layers on a freshly built abstraction, and why their relation is no certificate.

    A reach relation is recomputed from its parameters; an (eps, delta) relation's stored
    multipliers, gains and radii are checked against the LMIs of Lemma A.1 (not solved again:
    the controller's coupling uses the stored F)."""
    old = restored.abstraction
    if isinstance(old, RobustAbstraction):  # its own relation: the operator is rebuilt from the model
        rebuilt = build_robust_abstraction(old.system, old.grid, old.inputs, step_loss=old.loss_target)
        return GridLayers(rebuilt, masks=restored.masks), ()
    ab = build_abstraction(old.system, old.grid, old.inputs, kernel=old.kernel,
                           tensor=TensorSettings(sublattice=old.sublattice), truncation=old.truncation)
    if restored.reach_given is not None:
        return GridLayers(ab, restored.reach_given, masks=restored.masks), ()
    sim = restored.similarity
    if sim is not None:
        reasons = tuple(f"the stored (eps, delta) relation: {why}" for why in check_similarity(old.system, sim))
        return GridLayers(ab, sim, delta=restored.delta, masks=restored.masks), reasons
    return GridLayers(ab, eps=restored.eps, delta=restored.delta, D=restored.D, K=restored.K, masks=restored.masks), ()


def _differences(recomputed: Values, stored: Values, margin: float) -> tuple[float, float]:
    """``max |recomputed - stored|`` and ``max(stored - recomputed - allowed)`` over every value (0
    when none), ``allowed`` the ``margin`` where the recomputed value is above 0 and 0 where it is
    0: a sweep that clips to 0 may have an exact value of 0, below which no stored value lies."""
    largest = excess = 0.0
    for x, y in ((recomputed.grid, stored.grid), (recomputed.waypoint, stored.waypoint)):
        if x is not None and y is not None:
            x, y = np.asarray(x), np.asarray(y)
            largest = max(largest, float(np.max(np.abs(y - x), initial=0.0)))
            excess = max(excess, float(np.max(y - x - np.where(x > 0.0, margin, 0.0), initial=0.0)))
    return largest, excess


def verify_controller(path, *, tolerance: float = VERIFY_TOLERANCE) -> VerifyReport:
    """Re-evaluate a stored controller on a rebuilt abstraction and compare with what it stores.

    Parameters
    ----------
    path : path-like
        A controller file (:func:`save_controller`).
    tolerance : float
        Largest accepted ``|recomputed - stored|``.

    Returns
    -------
    VerifyReport

    Raises
    ------
    ControllerFileError
        A file that cannot be read (see :func:`load_controller`).
    """
    file, arrays = read_controller_file(path)
    restored = restore_result(file, arrays)
    point = restored if isinstance(restored, PointStart) else None
    result = restored.sub_result if isinstance(restored, PointStart) else restored
    assert isinstance(result, SynthesisResult)  # restore_result gives one of the two
    old = result.problem
    grid, reasons = (None, ()) if old.grid is None else _rebuilt_layers(old.grid)
    reasons = list(reasons)
    if old.roadmap is not None:
        reasons += [f"the stored roadmap: {why}" for why in check_roadmap(old.roadmap, old.system, old.regions)]
    problem = SynthesisProblem(old.system, old.dfa, old.regions, grid=grid, roadmap=old.roadmap, horizon=old.horizon,
                               waypoint_operator=old.waypoint_operator)
    method = cast(Evaluation, result.stats.evaluation_method or "sweeps")  # checked when the file was read
    seeded = result.stats.evaluation_seeded  # the solve's stored last iterate, checked again, not trusted
    values, sweeps, _ = evaluate_policy(problem, result.policy, termination=result.stats.termination,
                                        evaluation=method, solved=result.fixed_point_values if seeded else None,
                                        solve_discount=result.stats.discount,
                                        unique_start=result.stats.unique_fixed_point_start)
    margin = certified_margin(problem)  # the recomputed values lie this far below the policy's, at least
    diff, excess = _differences(values, result.values, margin)
    if not diff <= tolerance:  # NaN included
        reasons.append(f"the stored policy's values differ from the stored certified values by up to {diff:.3g}")
    if diff <= tolerance and not excess <= 0.0:
        reasons.append(f"the stored certified values exceed the recomputed ones by {excess:.3g} more than allowed "
                       f"({margin:.1g} where the recomputed value is above 0, nothing where it is 0): they are "
                       "above what the re-evaluation certifies")
    if not file.certified:
        reasons.append("the file's bound was not certified: " + "; ".join(file.header["certification"]))
    reasons += [f"the rebuilt problem is not certified: {why}" for why in problem.certification.reasons]
    stored_bound = recomputed = None
    if point is not None:
        fresh = SynthesisResult(problem, result.policy, values, values, result.stats, problem.certification,
                                result.switching)
        stored_bound = float(point.bound)
        again = point_start(fresh, point.x0, dfa=point.dfa, horizon=point.horizon)
        recomputed = float(again.bound)
        if not abs(recomputed - stored_bound) <= tolerance or not stored_bound - recomputed <= margin:
            reasons.append(f"the point start's bound differs: stored {stored_bound:.10g}, recomputed {recomputed:.10g}"
                           + ("" if stored_bound <= recomputed else " (a stored bound above the recomputed one is not "
                                                                    "certified by it)"))
        same_input = (point.u is None and again.u is None) or (
            point.u is not None and again.u is not None and np.array_equal(point.u, again.u))
        if point.q != again.q or point.u_index != again.u_index or not same_input:
            reasons.append("the point start's first DFA state or first input is not the one its bound was computed "
                           f"for (stored input {None if point.u is None else point.u.tolist()}, recomputed "
                           f"{None if again.u is None else again.u.tolist()})")
    return VerifyReport(file, not reasons, diff, float(tolerance), stored_bound, recomputed, tuple(reasons), int(sweeps))

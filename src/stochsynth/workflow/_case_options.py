"""Case files: the ``[synthesis]`` and ``[simulate]`` sections (how a case is solved and simulated)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import cast

from .._options import DEFAULT_EVALUATION, EVALUATIONS, Evaluation
from ._config import SimulateConfig, SynthesisConfig
from ._schema import _SIMULATE, _SYNTHESIS, _choice, _positive_int, _read_section, _Where

__all__: list[str] = []  # the section parsers serve _case only


def _parse_synthesis(table: Mapping, where: _Where) -> SynthesisConfig:
    sec = _read_section(table, _SYNTHESIS, where)
    tolerance = float(sec.get("tolerance", SynthesisConfig.tolerance))
    if not tolerance > 0:
        raise where.error("tolerance", f"expected a number > 0, got {tolerance}")
    discount = sec.get("discount")
    if discount is not None and not 0.0 < float(discount) <= 1.0:
        raise where.error("discount", f"expected a number in (0, 1], got {discount}")
    return SynthesisConfig(
        tolerance=tolerance,
        max_iterations=_positive_int(sec, "max_iterations", where, SynthesisConfig.max_iterations),
        progress=sec.get("progress"),
        threads=_positive_int(sec, "threads", where, None),
        discount=None if discount is None else float(discount),
        evaluation=cast(Evaluation, _choice(sec, "evaluation", where, EVALUATIONS, DEFAULT_EVALUATION)),
        optimum_bound=bool(sec.get("optimum_bound", False)),
    )


def _parse_simulate(table: Mapping, where: _Where) -> SimulateConfig:
    sec = _read_section(table, _SIMULATE, where)
    return SimulateConfig(
        runs=_positive_int(sec, "runs", where, SimulateConfig.runs),
        horizon=_positive_int(sec, "horizon", where, SimulateConfig.horizon),
        seed=_positive_int(sec, "seed", where, SimulateConfig.seed, minimum=0),
    )

"""Case files: TOML descriptions of a system, its regions, a specification and the layers.

A case file is read into a frozen :class:`~stochsynth.workflow._config.Case` (the configuration
objects: ``_config``; the schema and its generic validator: ``_schema``; the section parsers:
``_case_system`` for ``[system]``, ``[regions]``, ``[spec]`` and ``x0``, ``_case_grid``,
``_case_waypoints``, ``_case_options`` for ``[synthesis]`` and ``[simulate]``).  Every mistake raises
:class:`~stochsynth.errors.CaseFileError` whose message starts with the file, then the section
and key, then what was expected (``cases/mine.toml: [system] B: B must have shape (2, *), got
shape (3, 2)``).  Sections, keys and defaults: ``docs/case_files.md``.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any, cast

from ..errors import CaseFileError
from ..model import LinearStochasticSystem, NonlinearStochasticSystem
from ._case_grid import _parse_grid
from ._case_options import _parse_simulate, _parse_synthesis
from ._case_system import _check_formula, _parse_regions, _parse_spec, _parse_system, _parse_x0
from ._case_waypoints import _parse_waypoints
from ._config import Case, ShippedCase
from ._schema import _TOP, _read_section, _Where

__all__ = [
    "DEFAULT_CASE",
    "load_case",
    "parse_case",
    "shipped_cases",
    "shipped_case_path",
]

#: The case that ``stochsynth run`` runs when no CASE is given.
DEFAULT_CASE = "car_park"


# --------------------------------------------------------------------------------------------
# Public entry points
# --------------------------------------------------------------------------------------------


def parse_case(data: Mapping[str, Any], *, source: str = "<string>", path: Path | None = None) -> Case:
    """Validate a case given as a dict (as read from TOML) and build a :class:`Case`.

    Parameters
    ----------
    data : mapping
        The decoded TOML document.
    source : str, optional
        Name of the origin used in error messages.
    path : pathlib.Path, optional
        Stored as ``Case.path``.

    Raises
    ------
    CaseFileError
        Naming the source, the section and key, and what was expected.
    """
    top = _Where(source)
    doc = _read_section(data, _TOP, top)
    system = _parse_system(doc["system"], top.sub("system"))
    regions = _parse_regions(doc["regions"], top.sub("regions"), dim=system.p)
    formula, horizon = _parse_spec(doc["spec"], top.sub("spec"))
    _check_formula(formula, regions, top.sub("spec"))
    if "grid" not in doc and "waypoints" not in doc:
        raise top.error(None, "expected at least one of the sections [grid] and [waypoints]")
    grid = _parse_grid(doc["grid"], top.sub("grid"), system) if "grid" in doc else None
    if isinstance(system, NonlinearStochasticSystem):
        if "waypoints" in doc:
            raise top.error("waypoints", "not available for a nonlinear system (f): its tubes need a linear model")
        if grid is None:
            raise top.error(None, "a nonlinear system (f) needs a [grid] section (its robust abstraction)")
    waypoints = (
        _parse_waypoints(doc["waypoints"], top.sub("waypoints"), cast(LinearStochasticSystem, system),
                         has_grid="grid" in doc)
        if "waypoints" in doc
        else None
    )
    x0 = _parse_x0(doc.get("x0"), top, system)
    simulate = _parse_simulate(doc["simulate"], top.sub("simulate")) if "simulate" in doc else None
    if simulate is not None and x0 is None:
        raise top.error("x0", "required by the [simulate] section (the initial state of the runs)")
    if grid is not None and grid.start == "point":
        if x0 is None:
            raise top.error("x0", "required by [grid] start = 'point' (the first step is taken from x0)")
        if horizon is not None and horizon < 1:
            raise top.sub("spec").error("horizon", "[grid] start = 'point' needs a horizon of at least 1 step")
        if waypoints is not None:
            raise top.sub("grid").error("start", "'point' is for grid layers only, not with [waypoints]")
    return Case(
        name=doc["name"],
        path=path,
        x0=x0,
        system=system,
        regions=regions,
        formula=formula,
        horizon=horizon,
        grid=grid,
        waypoints=waypoints,
        synthesis=_parse_synthesis(doc.get("synthesis", {}), top.sub("synthesis")),
        simulate=simulate,
        description=doc.get("description", ""),
    )


def _cases_dir():
    return resources.files("stochsynth").joinpath("cases")


def _normalise_name(name: str) -> str:
    stem = name[:-5] if name.endswith(".toml") else name
    return stem.replace("-", "_")


def shipped_case_path(name: str) -> Path | None:
    """Path of the shipped case ``name`` (``car_park`` or ``car-park``), ``None`` if unknown.

    Parameters
    ----------
    name : str
        Case name, with or without ``.toml``; ``-`` and ``_`` are the same.
    """
    candidate = _cases_dir().joinpath(_normalise_name(name) + ".toml")
    return Path(str(candidate)) if candidate.is_file() else None


def shipped_cases() -> list[ShippedCase]:
    """The cases shipped with stochsynth, sorted by name.

    Returns
    -------
    list of ShippedCase
        ``name`` (file stem, usable with :func:`load_case`), ``description``, ``path``.
    """
    found = []
    for entry in sorted(_cases_dir().iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".toml"):
            try:
                description = tomllib.loads(entry.read_text(encoding="utf-8")).get("description", "")
            except tomllib.TOMLDecodeError:
                description = "(invalid TOML)"
            found.append(ShippedCase(entry.name[:-5], str(description), Path(str(entry))))
    return found


def _resolve(path_or_name) -> Path:
    path = Path(path_or_name)
    if path.is_file():
        return path
    shipped = None if isinstance(path_or_name, Path) else shipped_case_path(str(path_or_name))
    if shipped is not None:
        return shipped
    names = ", ".join(c.name for c in shipped_cases())
    raise CaseFileError(
        f"{path_or_name}: no such case file, and not a shipped case (shipped: {names})"
    )


def load_case(path_or_name) -> Case:
    """Read and validate a case file.

    Parameters
    ----------
    path_or_name : str or os.PathLike
        A path to a TOML file, or the name of a shipped case (``"car_park"``, ``"car-park"``).

    Returns
    -------
    Case

    Raises
    ------
    CaseFileError
        When the file does not exist, is not valid TOML (the message has the line number) or
        does not follow the schema.
    """
    path = _resolve(path_or_name)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CaseFileError(f"{path}: cannot read the case file: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise CaseFileError(f"{path}: not a UTF-8 text file (byte {exc.start}); a case file is TOML text") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CaseFileError(f"{path}: invalid TOML: {exc}") from exc
    return parse_case(data, source=str(path), path=path)

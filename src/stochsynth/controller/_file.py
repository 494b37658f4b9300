"""Controller files: reading one back, checked (format, version, checksum, header), and the
result and the controller it holds rebuilt without the kernel."""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ControllerFileError, StochsynthError, one_line
from ..synthesis import (
    Certification,
    PointStart,
    StationaryPolicy,
    SynthesisProblem,
    SynthesisResult,
    TimeVaryingPolicy,
)
from ._controller import RefinedController
from ._file_format import _HEADER, CONTROLLER_FORMAT, CONTROLLER_FORMAT_VERSION, _checksum
from ._file_members import _Reader
from ._file_problem import _restore_dfa, _restore_layers, _restore_regions, _restore_system
from ._file_roadmap import _restore_roadmap
from ._file_solution import _check_decisions, _check_value_shapes, _restore_decisions, _restore_stats, _restore_values
from ._point_start import PointStartController

__all__ = ["ControllerFile", "load_controller", "read_controller_file", "restore_result"]


@dataclass(frozen=True, eq=False)
class ControllerFile:
    """What a controller file says about itself.

    Attributes
    ----------
    path : pathlib.Path
    header : dict
        The whole JSON header.
    format_version : int
    package_version : str
        The stochsynth that wrote it.
    commit : str or None
        Its git commit (``None`` when it was not run from a checkout).
    start : {"cell", "point"}
    certified : bool
        Whether the stored bound was certified when the file was written.
    """

    path: Path
    header: dict

    @property
    def format_version(self) -> int:
        return int(self.header["format_version"])

    @property
    def package_version(self) -> str:
        return str(self.header["written_by"]["version"])

    @property
    def commit(self) -> str | None:
        return self.header["written_by"]["commit"]

    @property
    def start(self) -> str:
        return str(self.header["start"])

    @property
    def certified(self) -> bool:
        return not self.header["certification"]

    def __str__(self) -> str:
        wb = self.header["written_by"]
        commit = "" if wb["commit"] is None else f", commit {wb['commit'][:12]}{' (dirty)' if wb['dirty'] else ''}"
        return (f"{self.path}: stochsynth controller (format {self.format_version}, written by stochsynth "
                f"{wb['version']}{commit} on {self.header['created']}), {self.header['kind']}, start "
                f"{self.start}, {'certified' if self.certified else 'NOT certified'}")


def read_controller_file(path) -> tuple[ControllerFile, dict[str, np.ndarray]]:
    """The header and the arrays of a controller file, checked (format, version, checksum).

    Parameters
    ----------
    path : path-like

    Raises
    ------
    ControllerFileError
        A missing, foreign, damaged, altered or newer-format file (one line, naming the file).
    """
    path = Path(path)
    if not path.is_file():
        raise ControllerFileError(f"{path}: no such controller file")
    arrays = _read_members(path)
    header = _decode_header(path, arrays.pop(_HEADER))
    _check_format(path, header)
    _check_checksum(path, header, arrays)
    _check_header(path, header)
    return ControllerFile(path, header), arrays


def _is_zip_archive(path: Path) -> bool:
    """Whether the file starts as a zip archive does (an .npz is one); unreadable files pass, for
    the error of the reader itself."""
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == b"PK\x03\x04"
    except OSError:
        return True


def _read_members(path: Path) -> dict[str, np.ndarray]:
    """Every member of the archive at ``path``, the header included (refused: not an archive, no header, no arrays)."""
    if not _is_zip_archive(path):  # numpy would read it as a pickle and suggest allow_pickle
        raise ControllerFileError(f"{path}: not a stochsynth controller file (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as archive:
            if _HEADER not in archive.files:
                raise ControllerFileError(f"{path}: not a stochsynth controller file (no header)")
            arrays = {name: archive[name] for name in archive.files}
    except ControllerFileError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, AttributeError, TypeError) as exc:
        raise ControllerFileError(f"{path}: not a stochsynth controller file, or a damaged one ({exc})") from None
    if not all(isinstance(a, np.ndarray) for a in arrays.values()):
        raise ControllerFileError(f"{path}: damaged controller file: a member is not an array")
    return arrays


def _decode_header(path: Path, raw: np.ndarray):
    """The JSON document of the ``header`` member (any JSON value: :func:`_check_format` checks it is a dict)."""
    try:
        return json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, AttributeError) as exc:
        raise ControllerFileError(f"{path}: damaged controller file: its header is not JSON ({exc})") from None


def _check_format(path: Path, header) -> None:
    """The header names this format, in a version this stochsynth reads."""
    if not isinstance(header, dict) or header.get("format") != CONTROLLER_FORMAT:
        what = header.get("format") if isinstance(header, dict) else type(header).__name__
        raise ControllerFileError(f"{path}: not a stochsynth controller file (format {what!r})")
    version = header.get("format_version")
    if not isinstance(version, int) or version < 1:
        raise ControllerFileError(f"{path}: damaged controller file: format_version {version!r}")
    if version > CONTROLLER_FORMAT_VERSION:
        written_by = header.get("written_by")
        by = written_by.get("version", "?") if isinstance(written_by, dict) else "?"
        raise ControllerFileError(f"{path}: written in controller-file format {version} (stochsynth {by}); this "
                                  f"stochsynth reads format {CONTROLLER_FORMAT_VERSION} and older: upgrade it")


def _check_checksum(path: Path, header: dict, arrays: dict[str, np.ndarray]) -> None:
    """The stored checksum is the one of the header and the arrays (it stays in ``header``, as its last key)."""
    stored = header.pop("checksum", None)
    try:
        computed = _checksum(header, arrays)
    except (ValueError, TypeError) as exc:  # e.g. NaN in the header, which JSON cannot hold
        raise ControllerFileError(f"{path}: damaged controller file: its header cannot be checked ({exc})") from None
    if stored != computed:
        raise ControllerFileError(f"{path}: checksum mismatch: the file was damaged or edited after it was written")
    header["checksum"] = stored


#: Keys of the header and their JSON types (checked before anything is read from them).
_HEADER_KEYS = {"written_by": dict, "created": str, "start": str, "kind": str, "certification": list, "result": dict}


def _check_header(path: Path, header: dict) -> None:
    for key, kind in _HEADER_KEYS.items():
        if not isinstance(header.get(key), kind):
            raise ControllerFileError(f"{path}: damaged controller file: header key {key!r} is missing or not a "
                                      f"{kind.__name__}")
    wb = header["written_by"]
    if not isinstance(wb.get("version"), str) or not all(k in wb for k in ("commit", "dirty")):
        raise ControllerFileError(f"{path}: damaged controller file: header key 'written_by' lacks version/commit/dirty")
    if header["start"] not in ("cell", "point") or (header["start"] == "point") != isinstance(header.get("point_start"), dict):
        raise ControllerFileError(f"{path}: damaged controller file: start {header['start']!r} without its point_start")
    if not all(isinstance(r, str) for r in header["certification"]):
        raise ControllerFileError(f"{path}: damaged controller file: certification must be a list of reasons")


def restore_result(file: ControllerFile, arrays: dict[str, np.ndarray]) -> SynthesisResult | PointStart:
    """The result a controller file holds, rebuilt without the transition kernel.

    Parameters
    ----------
    file : ControllerFile
    arrays : dict of str to ndarray
        From :func:`read_controller_file`.
    """
    r = _Reader(file.path, arrays)
    try:
        return _restore(r, file.header)
    except ControllerFileError:
        raise
    except StochsynthError as exc:  # the stored model is refused where it is rebuilt
        raise ControllerFileError(f"{file.path}: the stored model is invalid: {one_line(str(exc))}") from None
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise ControllerFileError(f"{file.path}: damaged controller file: {type(exc).__name__} {exc}") from None


def _restore(r: _Reader, header: dict) -> SynthesisResult | PointStart:
    spec = header["result"]
    system = _restore_system(r, header.get("system", {"type": "linear"}))
    regions = _restore_regions(r, spec["regions"])
    dfa = _restore_dfa(r, spec["dfa"])
    grid = None if "grid" not in spec else _restore_layers(r, spec, system)
    roadmap = None if "roadmap" not in spec else _restore_roadmap(r, spec["roadmap"], system, regions)
    problem = SynthesisProblem(system, dfa, regions, grid=grid, roadmap=roadmap, horizon=spec["horizon"],
                               waypoint_operator=spec["waypoint_operator"])
    pol = spec["policy"]
    policy = (StationaryPolicy(_restore_decisions(r, "policy", pol["fields"])) if pol["type"] == "stationary" else
              TimeVaryingPolicy(_restore_decisions(r, "policy/by_step", pol["fields"], timed=True), pol["horizon"],
                                _restore_decisions(r, "policy/after", pol["after"])))
    accepting = np.asarray(dfa.accepting_mask, dtype=bool)
    values = _restore_values(r, "values", spec["values"], accepting)
    fixed = values if spec["fixed_point_is_values"] else _restore_values(r, "fixed_point", spec["fixed_point"],
                                                                             accepting)
    _check_decisions(r.path, policy, problem)
    _check_value_shapes(r.path, "values", values, problem)
    _check_value_shapes(r.path, "fixed_point", fixed, problem)
    # what the file claims, and what the rebuilt problem finds itself (a relation below the
    # kernel's deviation, an input outside the relation's box, ...)
    certification = Certification(tuple(spec["certification"])).extended(*problem.certification.reasons)
    stats = _restore_stats(spec["stats"], waypoints=problem.roadmap is not None)
    result = SynthesisResult(problem, policy, values, fixed, stats, certification, spec["switching"])
    if header["start"] != "point":
        return result
    ps = header["point_start"]
    u = r.maybe("point_start/u")
    bound, u_index = float(ps["bound"]), int(ps["u_index"])
    points = None if problem.grid is None else problem.grid.abstraction.inputs.points
    if not 0.0 <= bound <= 1.0 or (u is not None and (points is None or not 0 <= u_index < points.shape[0]
                                                      or not np.array_equal(u, points[u_index]))):
        raise ControllerFileError(f"{r.path}: damaged controller file: the point start's bound or first input")
    point_cert = Certification(tuple(header["certification"])).extended(*problem.certification.reasons)
    return PointStart(bound=bound, q=int(ps["q"]), u=u, u_index=u_index,
                      first_masses_total=ps["first_masses_total"], x0=r.get("point_start/x0"), horizon=ps["horizon"],
                      sub_result=result, dfa=dfa.rerooted(ps["dfa_initial"]), certification=point_cert)


def load_controller(path) -> RefinedController | PointStartController:
    """The controller a file holds, ready to run (``reset``, ``step``, ``bound``; :func:`stochsynth.simulate`).

    Needs no kernel: the grid, the inputs, the relation and the policy are read back.  The
    controller's ``result`` is the stored result; ``file`` says what the file says of itself.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    RefinedController or PointStartController

    Raises
    ------
    ControllerFileError
        A missing, foreign, damaged, altered or newer-format file (one line).
    """
    file, arrays = read_controller_file(path)
    result = restore_result(file, arrays)
    controller = result.controller()
    controller.file = file
    return controller

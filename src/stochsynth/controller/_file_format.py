"""Controller files: one self-contained, versioned file per result, read back without the kernel.

The file is a NumPy ``.npz`` archive.  Its member ``header`` holds a JSON document (the format
and its version, the package version and commit, every scalar parameter and a SHA-256 checksum
over the header and all arrays); the other members are arrays named by path (``system/A``,
``policy/grid_input``, ...).  Rows of the DFA-state axis that hold their default (a state whose
values a bounded problem never computes) are left out and restored.  Layout and guarantees:
``docs/controller_files.md``.

Here: the format's name and version, the checksum and the header's JSON form.  Writing a file:
``_file_write``; reading one back: ``_file``; the arrays by name: ``_file_members``; the parts:
``_file_problem``, ``_file_roadmap``, ``_file_solution``.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

__all__ = ["CONTROLLER_FORMAT", "CONTROLLER_FORMAT_VERSION"]

CONTROLLER_FORMAT = "stochsynth-controller"
#: The layout this version writes and the newest it reads.
CONTROLLER_FORMAT_VERSION = 1
_HEADER = "header"


def _checksum(header: dict, arrays: dict[str, np.ndarray]) -> str:
    """The SHA-256 of ``header`` (without its checksum) and of every array with its name, dtype and shape."""
    digest = hashlib.sha256(json.dumps(header, sort_keys=True, allow_nan=False).encode("utf-8"))
    for name in sorted(arrays):
        a = arrays[name]
        digest.update(f"{name}|{a.dtype.str}|{a.shape}".encode())
        digest.update(a.tobytes())
    return digest.hexdigest()


def _json_document(header: dict) -> dict:
    """``header`` with numpy scalars made plain and non-finite floats ``None`` (JSON has no NaN)."""
    out = _jsonable(header)
    assert isinstance(out, dict)  # a dict stays a dict
    return out


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return None if not np.isfinite(obj) else float(obj)  # JSON has no NaN
    if isinstance(obj, (np.integer, np.bool_)):
        return obj.item()
    return obj

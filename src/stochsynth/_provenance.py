"""Where a result came from: the package version and, in a git checkout, the commit and a dirty flag."""

from __future__ import annotations

import subprocess
from functools import cache
from importlib import metadata
from pathlib import Path

__all__ = ["package_version", "provenance"]


def package_version() -> str:
    """The installed distribution's version (the one source: ``pyproject.toml``)."""
    try:
        return metadata.version("stochsynth")
    except metadata.PackageNotFoundError:  # run from a source tree that is not installed
        return "unknown"


@cache
def _git(*args: str) -> str | None:
    root = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def provenance() -> dict:
    """``{"version", "commit", "dirty"}``; ``commit`` and ``dirty`` are ``None`` outside a git checkout."""
    commit = _git("rev-parse", "HEAD")
    status = None if commit is None else _git("status", "--porcelain", "--untracked-files=no")
    return {"version": package_version(), "commit": commit, "dirty": None if status is None else bool(status)}

"""Progress bars of the long stages: one rule for when they show, one way to make them."""

from __future__ import annotations

import sys

__all__ = ["progress_bar", "wants_progress"]


def wants_progress(progress: bool | None) -> bool:
    """``progress`` as asked; ``None``: when standard error is a terminal.

    Parameters
    ----------
    progress : bool or None
    """
    return bool(sys.stderr.isatty()) if progress is None else bool(progress)


def progress_bar(total: int, *, enabled: bool, desc: str, unit: str):
    """A ``tqdm`` bar on standard error that disappears when done, or ``None`` when not enabled.

    Parameters
    ----------
    total : int
        Units of work expected (a stage may update it as it learns more).
    enabled : bool
    desc, unit : str
        The stage and its unit of work.
    """
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, file=sys.stderr, leave=False, unit=unit)

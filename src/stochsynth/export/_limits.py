"""What an export may write: the smallest probability it lists, the size of its files, the cells
of a chunk (:class:`ExportLimits`, shared by :func:`export_prism` and :func:`export_imdp`)."""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .._options import DEFAULT_EXPORT_THRESHOLD
from .._validation import as_int, check_threshold
from ..errors import InvalidValueError

__all__ = ["ExportLimits", "check_chunk_cells", "check_limits", "check_threshold", "parse_size"]

_SIZE_UNITS = {"": 1, "B": 1, "K": 10**3, "KB": 10**3, "M": 10**6, "MB": 10**6, "G": 10**9, "GB": 10**9,
               "T": 10**12, "TB": 10**12, "KIB": 2**10, "MIB": 2**20, "GIB": 2**30, "TIB": 2**40}


def parse_size(value) -> int | None:
    """Bytes of a size given as an int or a string like ``"2GB"``, ``"500 MB"``, ``"1.5GiB"``.

    ``K``/``KB``, ``M``/``MB``, ``G``/``GB``, ``T``/``TB`` are powers of 1000, ``KiB`` ...
    ``TiB`` powers of 1024 (case-insensitive).  ``None`` stays ``None`` (no limit).

    Parameters
    ----------
    value : int, str or None
    """
    if value is None:
        return None
    if isinstance(value, bool):
        raise InvalidValueError(f"max_size must be a size like 2GB or a number of bytes, got {value!r}")
    if isinstance(value, (int, np.integer)):
        if value <= 0:
            raise InvalidValueError(f"max_size must be positive, got {value!r}")
        return int(value)
    match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([A-Za-z]*)\s*", str(value))
    unit = match.group(2).upper() if match else None
    if match is None or unit not in _SIZE_UNITS:
        raise InvalidValueError(
            f"max_size must be a size like 2GB, 500MB or 1.5GiB (units B, KB, MB, GB, TB, KiB, MiB, "
            f"GiB, TiB) or a number of bytes, got {value!r}"
        )
    size = int(float(match.group(1)) * _SIZE_UNITS[unit])
    if size <= 0:
        raise InvalidValueError(f"max_size must be positive, got {value!r}")
    return size


def check_chunk_cells(chunk_cells) -> int | None:
    """``chunk_cells`` as a positive int (``None`` stays ``None``: chosen by the memory).

    Parameters
    ----------
    chunk_cells : int or None
    """
    if chunk_cells is None:
        return None
    return as_int("chunk_cells", chunk_cells, minimum=1)


@dataclass(frozen=True)
class ExportLimits:
    """What an export may write: the smallest probability it lists, the largest size of its
    files, and the cells it reads and writes at a time.

    Parameters
    ----------
    threshold : float
        Transition probabilities (for :func:`export_imdp`, upper bounds) ``<= threshold`` are not
        written; their mass goes to the sink.  In ``[0, 1)``; ``0`` writes every transition.
    max_size : int or str, optional
        Largest total size of the files, estimated (an upper bound) before anything is written:
        bytes, or a size like ``"2GB"`` (see :func:`parse_size`); held as bytes.  ``None``: no
        limit but the free disk space.
    chunk_cells : int, optional
        Cells per chunk (``>= 1``; still checked against the available memory).  ``None``: as
        many as fit ``CHUNK_BYTES`` of working memory and a quarter of the free memory.
    """

    threshold: float = DEFAULT_EXPORT_THRESHOLD
    max_size: int | str | None = None
    chunk_cells: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "threshold", check_threshold(self.threshold))
        object.__setattr__(self, "max_size", parse_size(self.max_size))
        object.__setattr__(self, "chunk_cells", check_chunk_cells(self.chunk_cells))

    @property
    def max_bytes(self) -> int | None:
        """``max_size`` in bytes (``None``: no limit)."""
        return parse_size(self.max_size)


def check_limits(limits) -> ExportLimits:
    """``limits`` of an exporter: an :class:`ExportLimits`, ``None`` giving the defaults.

    Parameters
    ----------
    limits : ExportLimits or None
    """
    if limits is None:
        return ExportLimits()
    if not isinstance(limits, ExportLimits):
        raise InvalidValueError(f"limits must be an ExportLimits, got {type(limits).__name__}")
    return limits

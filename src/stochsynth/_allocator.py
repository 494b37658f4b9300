"""The heap of the hot loops: memory a sweep frees is kept for the next sweep (glibc only).

glibc gives the free top of its heap back to the system once it exceeds the trim threshold; a
sweep's temporaries of a few MB then grow the heap again on the next sweep, and every page faults
in anew.  Inside :func:`retained_heap` the trim threshold is raised, and it is restored when the
outermost block ends, which then hands the free memory back (``malloc_trim``).  Elsewhere (another
C library) nothing changes.  Measured: ``docs/performance.md``.
"""

from __future__ import annotations

import ctypes
import os
import platform
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["MMAP_THRESHOLD_BYTES", "RESTORED_TRIM_BYTES", "RETAINED_TRIM_BYTES", "retained_heap"]

#: glibc's ``mallopt`` parameters (malloc.h).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: The trim threshold inside the block: free memory at the top of the heap is kept up to this.
RETAINED_TRIM_BYTES = 1 << 30
#: The trim threshold after it (twice the mmap threshold, what glibc's own adjustment reaches),
#: unless ``MALLOC_TRIM_THRESHOLD_`` is set, whose value is restored.
RESTORED_TRIM_BYTES = 64 << 20
#: Blocks below this come from the heap (glibc's largest dynamic threshold on 64-bit systems);
#: setting the trim threshold ends glibc's own adjustment, so this one is set with it, unless
#: ``MALLOC_MMAP_THRESHOLD_`` is set.
MMAP_THRESHOLD_BYTES = 32 << 20

_depth = 0
_libc: ctypes.CDLL | None | bool = False  # False: not looked up yet; None: not glibc


def _glibc() -> ctypes.CDLL | None:
    global _libc
    if _libc is False:
        _libc = None
        if platform.libc_ver()[0] == "glibc":
            try:
                libc = ctypes.CDLL(None)
                libc.mallopt.argtypes, libc.malloc_trim.argtypes = [ctypes.c_int, ctypes.c_int], [ctypes.c_size_t]
                _libc = libc
            except (OSError, AttributeError):
                _libc = None
    return _libc if isinstance(_libc, ctypes.CDLL) else None


def _env_bytes(name: str) -> int | None:
    try:
        return int(os.environ[name])
    except (KeyError, ValueError):
        return None


@contextmanager
def retained_heap() -> Iterator[None]:
    """Keep the memory freed inside the block for reuse (glibc), and hand it back at the end.

    Nested blocks are part of the outermost one.
    """
    global _depth
    libc = _glibc()
    if libc is None or _depth:
        _depth += 1
        try:
            yield
        finally:
            _depth -= 1
        return
    if _env_bytes("MALLOC_MMAP_THRESHOLD_") is None:
        libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
    libc.mallopt(_M_TRIM_THRESHOLD, RETAINED_TRIM_BYTES)
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        restored = _env_bytes("MALLOC_TRIM_THRESHOLD_")
        libc.mallopt(_M_TRIM_THRESHOLD, RESTORED_TRIM_BYTES if restored is None else restored)
        libc.malloc_trim(0)

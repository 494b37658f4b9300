"""BLAS threads of the hot loops, chosen by the library (``threads`` overrides).

The hot loops are memory-bound small matrix products and gathers; on the 2-core machine this
project is measured on, one BLAS thread is never slower and two lose several-fold as soon as
anything else runs (``benchmarks/bench_threads.py``, ``docs/performance.md``).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from threadpoolctl import threadpool_limits

from ._allocator import retained_heap
from ._validation import as_int

__all__ = ["DEFAULT_THREADS", "blas_threads", "get_threads", "set_threads"]

#: BLAS threads used when nothing else is asked for.
DEFAULT_THREADS = 1
_threads: int | None = None
_depth = 0


def _check(n) -> int | None:
    if n is None:
        return None
    return as_int("threads", n, minimum=1, expected="an integer >= 1")


def set_threads(n: int | None) -> None:
    """Set the BLAS threads of the hot loops for this process (``None``: the default).

    Parameters
    ----------
    n : int or None
    """
    global _threads
    _threads = _check(n)


def get_threads() -> int:
    """The BLAS threads the hot loops use now."""
    return DEFAULT_THREADS if _threads is None else _threads


@contextmanager
def blas_threads(n: int | None = None) -> Iterator[int]:
    """Limit BLAS to ``n`` threads (default :func:`get_threads`) inside the block, and keep the
    heap's freed memory for the next sweep (:func:`stochsynth._allocator.retained_heap`).

    Nested blocks without ``n`` keep the enclosing limit (a library call inside a run keeps the
    run's choice).

    Parameters
    ----------
    n : int, optional
    """
    global _depth
    if _check(n) is None and _depth:
        yield get_threads()
        return
    limit = get_threads() if n is None else n
    _depth += 1
    try:
        with retained_heap(), threadpool_limits(limits=limit, user_api="blas"):
            yield limit
    finally:
        _depth -= 1

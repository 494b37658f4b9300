"""Memory budget: estimate what an abstraction or a synthesis needs *before* allocating it.

A grid abstraction and its value iteration allocate a handful of arrays proportional to the
number of cells.  On a machine without swap an oversized request ends with the process being
killed (or, with swap, with the machine thrashing).  :func:`check_memory` turns that into a
clear :class:`~stochsynth.errors.MemoryBudgetError` that names the estimate and the memory
available, raised before anything large is allocated.

The estimates are upper-bound style sums of the arrays the code allocates (float64 values,
bool successor tables, int policies, the blurred value array and the buffers of the separable
max); they deliberately leave out the interpreter and the imported libraries (about 150 MB).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._options import KERNELS
from .errors import InvalidValueError, MemoryBudgetError

__all__ = [
    "available_memory_bytes",
    "estimate_abstraction_bytes",
    "estimate_synthesis_bytes",
    "SynthesisSizes",
    "check_memory",
    "MB",
]

#: Bytes per megabyte used in the messages (MiB).
MB = 2**20
_FLOAT = 8
_INDEX = 8


def _meminfo_available(path: str = "/proc/meminfo") -> int | None:
    """``MemAvailable`` of ``/proc/meminfo`` in bytes, or None when not readable."""
    try:
        text = Path(path).read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("MemAvailable:"):
            parts = line.split()
            if len(parts) >= 2 and parts[1].isdigit():
                return int(parts[1]) * 1024
    return None


def _cgroup_available(root: str = "/sys/fs/cgroup") -> int | None:
    """Room left under a cgroup v2 memory limit (``memory.max - memory.current``), or None."""
    try:
        limit = Path(root, "memory.max").read_text().strip()
        current = Path(root, "memory.current").read_text().strip()
    except OSError:
        return None
    if not limit.isdigit() or not current.isdigit():
        return None  # "max": no limit
    return max(0, int(limit) - int(current))


def _sysconf_available() -> int | None:
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def available_memory_bytes() -> int:
    """Memory that can be allocated without swapping, in bytes.

    ``MemAvailable`` from ``/proc/meminfo`` (free memory plus reclaimable caches), lowered to
    the room left under a cgroup v2 limit when there is one; falls back to
    ``os.sysconf("SC_AVPHYS_PAGES") * SC_PAGE_SIZE`` (free pages only) where ``/proc`` is not
    available.

    Returns
    -------
    int
        Bytes; ``0`` only when nothing can be read (then every check fails loudly).
    """
    candidates = [v for v in (_meminfo_available() or _sysconf_available(), _cgroup_available()) if v is not None]
    return int(min(candidates)) if candidates else 0


def _check_count(name: str, value) -> int:
    try:
        v = int(value)
    except (TypeError, ValueError):
        raise InvalidValueError(f"{name} must be a non-negative integer, got {value!r}") from None
    if v != value or v < 0:
        raise InvalidValueError(f"{name} must be a non-negative integer, got {value!r}")
    return v


def _check_kernel(kernel) -> None:
    if kernel not in KERNELS:
        raise InvalidValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")


def _input_index_bytes(n_inputs: int) -> int:
    return 1 if n_inputs < 256 else (2 if n_inputs < 65536 else 4)


def estimate_abstraction_bytes(n_cells, n_inputs, dim, *, kernel: str, window: int = 1,
                               gather_cache: bool = False, kronecker_entries: int = 0) -> int:
    """Bytes :func:`~stochsynth.abstraction.build_abstraction` allocates.

    Parameters
    ----------
    n_cells, n_inputs, dim : int
        Grid cells N, abstract inputs M, state dimension d.
    kernel : {"tensor", "exact"}
    window : int
        Exact kernel with a general A or correlated noise: entries per row (``prod(2 L_i + 1)``).
    gather_cache : bool
        Tensor kernel with non-diagonal dynamics: the ``(M, N)`` gather-index cache is stored.
    kronecker_entries : int
        Exact Kronecker path: entries of the cached dense per-axis matrices.

    Returns
    -------
    int
    """
    N, M, d = (_check_count(k, v) for k, v in (("n_cells", n_cells), ("n_inputs", n_inputs), ("dim", dim)))
    _check_kernel(kernel)
    total = 2 * N * d * _FLOAT  # cell centres and A x (or one mean) per cell
    if kernel == "tensor":
        if gather_cache:
            total += N * M * _INDEX
    else:
        total += kronecker_entries * _FLOAT
        if window > 1:
            # stored CSR (value + int32 column) plus the per-input construction temporaries
            total += N * M * window * (_FLOAT + 4) + N * window * (3 * _INDEX + _FLOAT + 1)
    return int(total)


@dataclass(frozen=True)
class SynthesisSizes:
    """The sizes of one synthesis, as :func:`estimate_synthesis_bytes` counts them.

    Checked by the estimate (non-negative integers), not here.

    Parameters
    ----------
    n_cells, n_inputs, n_layers, n_dfa_states : int
        Grid cells N, abstract inputs M, layers NR, DFA states |Q|.
    n_live : int, optional
        DFA states that are neither accepting nor traps (default: all, an upper bound).
    batch : int, optional
        DFA states a sweep computes (``SynthesisProblem.states_by_step``; default: the live
        ones); the others are filled in afterwards.
    """

    n_cells: int
    n_inputs: int
    n_layers: int
    n_dfa_states: int
    n_live: int | None = None
    batch: int | None = None


def estimate_synthesis_bytes(sizes: SynthesisSizes, *, kernel: str, blurred_shape, horizon=None, argmax: bool = True,
                             expectation_bytes=None, evaluation_bytes: int = 0) -> int:
    """Bytes the robust value iteration (:func:`~stochsynth.synthesis.synthesize`) allocates.

    Parameters
    ----------
    sizes : SynthesisSizes
        Cells, inputs, layers, DFA states (live ones, computed ones).
    kernel : {"tensor", "exact"}
    blurred_shape : sequence of int
        Shape of one blurred value array (tensor kernel; the grid cells for the exact kernel).
    horizon : int, optional
        Finite horizon: the time-varying policy is stored for every step.
    argmax : bool
        Whether policy sweeps (argmax per stage of the separable max) are part of the run.
    expectation_bytes : int, optional
        The kernel's own peak of one batched ``max_expectation`` over the states a sweep
        computes (``TensorKernel.max_expectation_bytes``), replacing the generic count of
        blurred arrays.
    evaluation_bytes : int
        Arrays of the stored policy's evaluation beside the values (the accelerated window).

    Returns
    -------
    int
        Persistent arrays (values, policies, successor tables) plus the largest set of
        temporaries alive during one sweep (including the evaluation of the stored policy).
    """
    N = _check_count("n_cells", sizes.n_cells)
    M = _check_count("n_inputs", sizes.n_inputs)
    R = _check_count("n_layers", sizes.n_layers)
    S = _check_count("n_dfa_states", sizes.n_dfa_states)
    live = S if sizes.n_live is None else min(S, _check_count("n_live", sizes.n_live))
    rows = live if sizes.batch is None else min(live, _check_count("batch", sizes.batch))
    _check_kernel(kernel)
    shape = tuple(_check_count("blurred_shape entry", v) for v in np.atleast_1d(blurred_shape))
    B = int(np.prod(shape, dtype=object)) if kernel == "tensor" else N
    d = max(1, len(shape))
    cell_state = R * S * N
    persistent = cell_state * (_FLOAT + _input_index_bytes(M) + 1)  # values, policy input, layer
    persistent += cell_state * S  # successor tables Q+_eps (bool)
    if horizon is not None:
        persistent += _check_count("horizon", horizon) * cell_state * (_input_index_bytes(M) + 1)
    persistent += int(evaluation_bytes)
    per_live = rows * N * _FLOAT
    # worst-case successor values, M_j stack, switching (out, best, candidate), change
    sweep = per_live * (1 + R + 3 + 2 * R)
    if rows < live:  # the computed rows scattered into full arrays (values, inputs, layers)
        sweep += R * live * N * (_FLOAT + _input_index_bytes(M) + 1)
    if kernel == "tensor" and expectation_bytes is not None:
        sweep += int(expectation_bytes)
        sweep += R * live * N * _INDEX  # stored-policy evaluation: one gather index per cell
    elif kernel == "tensor":
        # the blurred array and the product of the first axes, the two stage buffers
        sweep += rows * B * _FLOAT * 4
        if argmax:
            sweep += rows * B * (_INDEX * d + 1) + per_live * 2 * R  # stage argmaxes, chosen inputs
        sweep += R * live * N * _INDEX  # stored-policy evaluation: one gather index per cell
    else:
        sweep += per_live * (3 + (1 if argmax else 0))
    # successor tables are built through the possible letters (one bool per cell and letter)
    build = N * max(2, S) + cell_state * S
    return int(persistent + max(sweep, build))


def check_memory(estimate, *, what: str, available=None) -> int:
    """Raise :class:`MemoryBudgetError` when ``estimate`` bytes exceed the available memory.

    Parameters
    ----------
    estimate : int
        Bytes needed (from an ``estimate_*`` function).
    what : str
        What needs it, for the message (e.g. ``"synthesize on 80089 cells"``).
    available : int, optional
        Bytes available; default :func:`available_memory_bytes`.

    Returns
    -------
    int
        The available bytes (the check passed).

    Raises
    ------
    MemoryBudgetError
        Naming the estimate and the available amount in MB.
    """
    avail = available_memory_bytes() if available is None else int(available)
    if int(estimate) > avail:
        raise MemoryBudgetError(
            f"{what} needs an estimated {int(estimate) / MB:,.1f} MB, but only {avail / MB:,.1f} MB "
            "of memory are available (MemAvailable); coarsen the grid, use fewer inputs, layers or "
            "DFA states, or free memory"
        )
    return avail

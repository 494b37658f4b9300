"""Constants of the floating-point arithmetic that the sound roundings use."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["UNIT_ROUNDOFF", "c_strides", "unit_scale"]

#: The unit round-off of IEEE double precision, ``2**-53``: a computed ``a op b`` equals the exact
#: result times ``(1 + d)`` with ``|d| <= UNIT_ROUNDOFF`` (no underflow).
UNIT_ROUNDOFF = 2.0**-53


def c_strides(shape) -> np.ndarray:
    """Element strides of a C-order array of ``shape`` (flat index ``sum_i idx_i stride_i``).

    Parameters
    ----------
    shape : sequence of int
    """
    return np.cumprod((1,) + tuple(shape)[::-1], dtype=np.int64)[::-1][1:]


def unit_scale(x: float) -> float:
    """The power of two ``s`` with ``s x`` in ``[1/2, 1)`` (1 for 0, inf or nan): multiplying by it is
    exact, as long as the result neither underflows nor overflows.

    Parameters
    ----------
    x : float
        ``>= 0``.
    """
    return 2.0 ** -math.frexp(x)[1] if x > 0.0 and math.isfinite(x) else 1.0

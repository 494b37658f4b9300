"""Constants of the floating-point arithmetic that the sound roundings use."""

from __future__ import annotations

import numpy as np

__all__ = ["UNIT_ROUNDOFF", "c_strides"]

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

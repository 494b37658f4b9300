"""Constants of the floating-point arithmetic that the sound roundings use."""

from __future__ import annotations

__all__ = ["UNIT_ROUNDOFF"]

#: The unit round-off of IEEE double precision, ``2**-53``: a computed ``a op b`` equals the exact
#: result times ``(1 + d)`` with ``|d| <= UNIT_ROUNDOFF`` (no underflow).
UNIT_ROUNDOFF = 2.0**-53

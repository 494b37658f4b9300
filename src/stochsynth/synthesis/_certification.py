"""What a bound rests on: the reasons, if any, why it is not certified."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Certification"]


@dataclass(frozen=True)
class Certification:
    """Whether every number entering a bound was computed or verified by the tool.

    Attributes
    ----------
    reasons : tuple of str
        Why the bound is not certified (empty when it is).
    """

    reasons: tuple[str, ...] = ()

    @property
    def certified(self) -> bool:
        """True when no reason was recorded."""
        return not self.reasons

    def extended(self, *reasons: str) -> Certification:
        """A certification with ``reasons`` added (duplicates dropped, order kept).

        Parameters
        ----------
        *reasons : str
            Why the bound is not certified.
        """
        out = list(self.reasons)
        for r in reasons:
            if r not in out:
                out.append(r)
        return Certification(tuple(out))

    def __str__(self) -> str:
        if self.certified:
            return "certified lower bound"
        return "NOT certified: " + "; ".join(self.reasons)

"""Exceptions raised by stochsynth.

Every user mistake raises a subclass of :class:`ValueError` or :class:`TypeError` with a
message naming the offending object and what was expected.
"""

from __future__ import annotations


class StochsynthError(Exception):
    """Base class of every error raised on purpose by stochsynth."""


class ShapeError(StochsynthError, ValueError):
    """A matrix or vector has the wrong shape (the message names it and both shapes)."""


class InvalidValueError(StochsynthError, ValueError):
    """A value is out of its allowed range (NaN, inf, lower > upper, not PSD, ...)."""


class SpecificationError(StochsynthError, ValueError):
    """A formula or automaton is malformed or outside the supported fragment."""


class ScLTLSyntaxError(SpecificationError):
    """A formula does not parse; ``position`` is the 0-based offset of the problem."""

    def __init__(self, message: str, *, formula: str, position: int, expected: str):
        self.formula = formula
        self.position = position
        self.expected = expected
        pointer = " " * position + "^"
        super().__init__(
            f"{message} at position {position}: expected {expected}\n  {formula}\n  {pointer}"
        )


class NotCoSafeError(SpecificationError):
    """The formula uses an operator outside scLTL (syntactically co-safe LTL)."""


class InfeasiblePrecisionError(StochsynthError, ValueError):
    """No delta < 1 achieves the requested precision; ``smallest_feasible`` says which does."""

    def __init__(self, message: str, *, eps: float, smallest_feasible: float):
        self.eps = eps
        self.smallest_feasible = smallest_feasible
        super().__init__(message)


class SolverError(StochsynthError, RuntimeError):
    """A numerical solver failed; the message carries the solver's status."""


class CaseFileError(StochsynthError, ValueError):
    """A case file is invalid; the message names the file, the key and what was expected."""


class MemoryBudgetError(StochsynthError, MemoryError):
    """A computation would need more memory than is available."""


class AbstractionSizeError(MemoryBudgetError):
    """The requested abstraction would exceed a documented size budget (the message says which)."""


class UnknownAtomError(SpecificationError):
    """A formula uses an atomic proposition that is not among the known atoms."""


class NoiseRecoveryError(InvalidValueError):
    """The noise cannot be recovered from an observed step (``Bw`` lacks full column rank)."""


class InputMarginError(InvalidValueError):
    """An interface gain ``K`` leaves no input margin: its reach fills the input box (the message gives both)."""


class ExportSizeError(StochsynthError, ValueError):
    """The files of an export would exceed ``max_size`` or the free disk space (the message gives the estimate)."""


class ControllerFileError(StochsynthError, ValueError):
    """A controller file that cannot be honoured: missing, foreign, damaged, altered or of a newer format."""


def one_line(message: str) -> str:
    """``message`` on one line: its lines stripped and joined, caret-only pointer lines dropped.

    Parameters
    ----------
    message : str
        An error message, e.g. a :class:`ScLTLSyntaxError`'s (formula and ``^`` pointer lines).
    """
    lines = [line.strip() for line in message.splitlines()]
    return " ".join(line for line in lines if line and set(line) != {"^"})

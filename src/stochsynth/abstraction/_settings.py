"""The option object of the tensor kernel: how it snaps the successor means and how it blurs
(:class:`TensorSettings`, the ``tensor=`` of :func:`~stochsynth.abstraction.build_abstraction`)."""

from __future__ import annotations

from dataclasses import dataclass

from .._options import CONVOLUTIONS, DEFAULT_CONVOLUTION, DEFAULT_SUBLATTICE, Convolution
from .._validation import as_int
from ..errors import InvalidValueError

__all__ = ["DEFAULT_TENSOR", "TensorSettings", "check_tensor"]


@dataclass(frozen=True)
class TensorSettings:
    """The tensor kernel's own settings: the sub-lattice of its snap and its convolution.

    Parameters
    ----------
    sublattice : int
        Snap the successor means to spacing ``h / sublattice`` (``sublattice**d`` blurs; deviation
        ``h/2 + h/(2 sublattice)``); ``>= 1``, ``1`` is the paper's kernel.
    convolution : {"auto", "separable", "fft"}
        Per-axis blur (needs a diagonal noise covariance) or n-D FFT blur; ``"auto"`` picks
        separable when the covariance is diagonal.

    Raises
    ------
    InvalidValueError
        A sub-lattice that is not an integer ``>= 1``, or an unknown convolution.
    """

    sublattice: int = DEFAULT_SUBLATTICE
    convolution: Convolution = DEFAULT_CONVOLUTION

    def __post_init__(self):
        object.__setattr__(self, "sublattice", as_int("sublattice", self.sublattice, minimum=1))
        if not isinstance(self.convolution, str) or self.convolution not in CONVOLUTIONS:
            raise InvalidValueError(f"convolution must be 'auto', 'separable' or 'fft', got {self.convolution!r}")


#: The settings of a build that gives none (the paper's kernel, the blur chosen by the covariance).
DEFAULT_TENSOR = TensorSettings()


def check_tensor(tensor) -> TensorSettings:
    """``tensor``, or InvalidValueError when it is not a :class:`TensorSettings`.

    Parameters
    ----------
    tensor : TensorSettings
    """
    if not isinstance(tensor, TensorSettings):
        raise InvalidValueError(f"tensor must be a TensorSettings(sublattice=..., convolution=...), got {tensor!r}")
    return tensor

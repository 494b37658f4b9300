"""The one place that chooses the transition kernel of a grid abstraction (docs/notes/method.md section 2)."""

from __future__ import annotations

from ._base import TransitionKernel
from ._kronecker import KroneckerKernel
from ._sparse import SparseKernel
from ._tensor import TensorKernel

__all__ = ["select_kernel"]


def select_kernel(kernel: str, *, diagonal_A: bool, diagonal_noise: bool) -> type[TransitionKernel]:
    """The kernel class implementing ``kernel`` for the given structure.

    ``"tensor"``: :class:`TensorKernel`.  ``"exact"``: :class:`KroneckerKernel` when A and the
    noise covariance are diagonal (and no custom dynamics), else :class:`SparseKernel`.

    Parameters
    ----------
    kernel : {"tensor", "exact"}
    diagonal_A : bool
        A is diagonal and the dynamics are the linear model.
    diagonal_noise : bool
        The noise covariance ``Bw Bw^T`` is diagonal.
    """
    if kernel == "tensor":
        return TensorKernel
    if diagonal_A and diagonal_noise:
        return KroneckerKernel
    return SparseKernel

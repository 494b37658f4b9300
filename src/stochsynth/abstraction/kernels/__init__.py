"""Transition kernels of grid abstractions behind one protocol (docs/notes/method.md section 2).

:class:`TransitionKernel` is the protocol; :func:`select_kernel` chooses the implementation:
:class:`TensorKernel` (snap and blur), :class:`KroneckerKernel` (exact, A and noise diagonal)
and :class:`SparseKernel` (exact, general A or correlated noise).
"""

from ..._options import KERNELS
from ._base import MATRIX_BUDGET, FixedInputOperator, TransitionKernel, kernel_deviation, snap_to_sublattice
from ._fft_blur import ND_KERNEL_BUDGET
from ._kronecker import KRONECKER_CACHE_BUDGET, KroneckerKernel, row_kron_index
from ._means import SuccessorMeans
from ._select import select_kernel
from ._sparse import EXACT_BIVARIATE_BUDGET, EXACT_SPARSE_BUDGET, EXACT_STREAM_BUDGET, SparseKernel
from ._tensor import CONVOLUTIONS, GATHER_CACHE_BUDGET, TensorKernel

__all__ = [
    "TransitionKernel",
    "FixedInputOperator",
    "SuccessorMeans",
    "TensorKernel",
    "KroneckerKernel",
    "SparseKernel",
    "select_kernel",
    "kernel_deviation",
    "snap_to_sublattice",
    "KERNELS",
    "CONVOLUTIONS",
    "MATRIX_BUDGET",
    "EXACT_SPARSE_BUDGET",
    "EXACT_STREAM_BUDGET",
    "EXACT_BIVARIATE_BUDGET",
    "GATHER_CACHE_BUDGET",
    "ND_KERNEL_BUDGET",
    "KRONECKER_CACHE_BUDGET",
    "row_kron_index",
]

"""Models from other tools: discrete-time state-space objects, and the exact discretisation of a
continuous model with white noise (Van Loan 1978, "Computing integrals involving the matrix
exponential", IEEE TAC 23(3)).

For ``dx = (A x + B u) dt + G dW`` with ``E[dW dW^T] = Qc dt`` and a zero-order hold of ``u``
over a step ``dt``: ``x+ = Ad x + Bd u + w``, ``Ad = e^{A dt}``,
``Bd = int_0^dt e^{A s} ds B`` and ``Cov(w) = int_0^dt e^{A s} G Qc G^T e^{A^T s} ds``.  The noise
is not held: a zero-order hold of ``G dW`` (``Bd``-like) would be a different, wrong covariance.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from .._validation import as_matrix
from ..errors import InvalidValueError, ShapeError
from ._system import LinearStochasticSystem

__all__ = ["discretise", "from_state_space"]


def discretise(A, B, G, Qc, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Ad, Bd, Qd)``: the exact discrete model of a continuous one over a step ``dt``.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
        The input, held constant over the step.
    G : array_like, shape (n, k)
        The noise input of ``dx = (A x + B u) dt + G dW``.
    Qc : array_like, shape (k, k)
        The intensity of ``W`` (``E[dW dW^T] = Qc dt``).
    dt : float
        The step, ``> 0``.

    Returns
    -------
    Ad, Bd : ndarray
    Qd : ndarray, shape (n, n)
        The covariance of the discrete noise (Van Loan's integral), symmetric.

    Examples
    --------
    >>> Ad, Bd, Qd = discretise([[-1.0]], [[1.0]], [[1.0]], [[2.0]], 0.5)
    >>> round(float(Qd[0, 0]), 12) == round(1 - np.exp(-1.0), 12)   # 2 (1 - e^{-2 dt}) / 2
    True
    """
    A = as_matrix("A", A)
    n = A.shape[0]
    if A.shape != (n, n):
        raise ShapeError(f"A must be square, got shape {A.shape}")
    B = as_matrix("B", B, (n, None))
    G = as_matrix("G", G, (n, None))
    Qc = as_matrix("Qc", Qc, (G.shape[1], G.shape[1]))
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise InvalidValueError(f"dt must be a finite step > 0, got {dt}")
    m = B.shape[1]
    block = np.zeros((n + m, n + m))  # e^{[[A, B], [0, 0]] dt} = [[Ad, Bd], [0, I]]
    block[:n, :n], block[:n, n:] = A * dt, B * dt
    E = expm(block)
    Ad, Bd = E[:n, :n], E[:n, n:]
    return Ad, Bd, _noise_covariance(A, G @ Qc @ G.T, dt)


def _noise_covariance(A: np.ndarray, W: np.ndarray, dt: float) -> np.ndarray:
    """``int_0^dt e^{A s} W e^{A^T s} ds`` by Van Loan's exponential on a short step, then doubling.

    Van Loan's block ``e^{[[-A, W], [0, A^T]] h}`` holds ``e^{-A h}``, which overflows the
    accuracy for a stiff ``A`` and a long step; on ``h = dt / 2^k`` with ``||A|| h <= 1/2`` it is
    accurate, and ``Q(2h) = Q(h) + e^{A h} Q(h) e^{A^T h}`` doubles it back (exact in real
    arithmetic: the integral over ``[h, 2h]`` is the first one moved by ``e^{A h}``).
    """
    n = A.shape[0]
    norm = float(np.linalg.norm(A, 1)) * dt
    k = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    h = dt / 2.0**k
    vl = np.zeros((2 * n, 2 * n))  # Van Loan: e^{[[-A, W], [0, A^T]] h}
    vl[:n, :n], vl[:n, n:], vl[n:, n:] = -A * h, W * h, A.T * h
    F = expm(vl)
    step = F[n:, n:].T  # e^{A h}
    Q = step @ F[:n, n:]
    for _ in range(k):
        Q = Q + step @ Q @ step.T
        step = step @ step
    return 0.5 * (Q + Q.T)


def _attribute(model, name: str):
    value = getattr(model, name, None)
    if value is None:
        raise InvalidValueError(f"the state-space model has no {name!r}: give a control.StateSpace or a "
                                "scipy.signal.StateSpace / dlti")
    return np.asarray(value, dtype=float)


def from_state_space(model, *, states, inputs, Bw=None, noise_cov=None, offset=None) -> LinearStochasticSystem:
    """A :class:`LinearStochasticSystem` from a discrete-time state-space object, plus its noise.

    Accepts a ``control.StateSpace`` (python-control) or a ``scipy.signal.StateSpace`` / ``dlti``
    in state-space form: ``x+ = A x + B u``, ``y = C x`` (``D`` must be zero: the regions are
    read on ``C x``).

    Parameters
    ----------
    model : control.StateSpace or scipy.signal.StateSpace
        Discrete time (``dt`` a positive step, or True).
    states, inputs : Box or dict or (lower, upper)
    Bw, noise_cov : array_like, optional
        The noise, as in :class:`LinearStochasticSystem` (exactly one).  For a continuous model,
        :func:`discretise` gives the exact discrete covariance.
    offset : array_like, shape (n,), optional

    Raises
    ------
    InvalidValueError
        A continuous-time model (with the hint to discretise it), a nonzero ``D``, or an object
        without ``A``, ``B``, ``C``.
    """
    dt = getattr(model, "dt", None)
    if dt is None or (not isinstance(dt, bool) and float(dt) == 0.0):
        raise InvalidValueError("the state-space model is continuous-time (dt = 0 or None): discretise it first, "
                                "e.g. control.c2d(sys, dt) or scipy.signal.cont2discrete, and its noise with "
                                "stochsynth.discretise(A, B, G, Qc, dt) (the exact covariance, Van Loan's integral)")
    A, B, C = _attribute(model, "A"), _attribute(model, "B"), _attribute(model, "C")
    D = getattr(model, "D", None)
    if D is not None and np.any(np.asarray(D, dtype=float) != 0):
        raise InvalidValueError("the state-space model has a feedthrough D u: stochsynth reads the regions on "
                                "y = C x, so D must be zero")
    return LinearStochasticSystem(A, B, Bw, C=C, noise_cov=noise_cov, states=states, inputs=inputs, offset=offset)

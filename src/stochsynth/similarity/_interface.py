"""The interface ``u = uh + K (x - xh)``: how far the feedback reaches on ``||x - xh||_D <= eps``
and the box left to the abstract inputs ``uh`` (support function of the ellipsoid, rounded to
the safe side)."""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular

from .._validation import as_matrix, as_positive_definite
from ..errors import InputMarginError, InvalidValueError, ShapeError
from ..model import Box
from ._verify import UNIT_ROUNDOFF

__all__ = ["box_left_to_uhat", "feedback_input_bound", "interface_input_box"]


def feedback_input_bound(K, D, eps) -> np.ndarray:
    """Largest ``|(K e)_k|`` over ``{e : e^T D e <= eps^2}``, per input axis, rounded up.

    The support function of the ellipsoid: ``eps * sqrt((K D^{-1} K^T)_kk)``, computed as
    ``eps ||L^{-1} K_k^T||_2`` with ``D = L L^T`` and increased by a relative
    ``1e-9 + 64 n u cond(D)`` (above the round-off of the triangular solve).

    Parameters
    ----------
    K : array_like, shape (m, n)
    D : array_like, shape (n, n), positive definite
    eps : float, > 0

    Returns
    -------
    numpy.ndarray, shape (m,)
    """
    K = np.asarray(K, dtype=float)
    D = np.asarray(D, dtype=float)
    n = D.shape[0]
    chol = np.linalg.cholesky(D)
    X = solve_triangular(chol, K.T, lower=True)  # columns L^{-1} K_k^T
    eigs = np.linalg.eigvalsh(D)
    slack = 1e-9 + 64 * n * UNIT_ROUNDOFF * float(eigs[-1] / eigs[0])
    return float(eps) * np.linalg.norm(X, axis=0) * (1.0 + slack)


def interface_input_box(inputs: Box, K, D, eps: float, *, input_share: float | None = None) -> Box:
    """The box of abstract inputs ``uh`` such that ``uh + K (x - xh)`` stays in ``inputs``.

    For every ``e = x - xh`` with ``||e||_D <= eps`` (the relation of the layer with the
    largest precision), ``|(K e)_k| <= reach_k`` (:func:`feedback_input_bound`, rounded up), so
    ``uh`` in ``[lower + reach, upper - reach]`` (rounded inwards) keeps ``u`` in U.

    Parameters
    ----------
    inputs : Box
        The input space U of the system.
    K : array_like, shape (m, n)
        Interface gain.
    D : array_like, shape (n, n)
        Weighting matrix of the relations.
    eps : float
        Largest precision of the relations, ``> 0``.
    input_share : float in [0, 1], optional
        Reserve the same fraction of every axis's half width for the feedback instead of
        exactly its reach: the box is U shrunk about its centre by ``1 - input_share`` and the
        reach must fit in the reserved part.

    Returns
    -------
    Box
        Named ``"abstract inputs"``; U itself when ``K = 0`` and no share is reserved.

    Raises
    ------
    InputMarginError
        When the feedback leaves no input margin (the message gives the reach and the
        half-widths per axis).
    InvalidValueError
        When the feedback does not fit in ``input_share``.
    ShapeError
        K or D of the wrong shape.
    """
    return _reserve(inputs, K, D, eps, input_share)[1]


def _reserve(inputs, K, D, eps, input_share) -> tuple[np.ndarray, Box]:
    """The part of each half width reserved for the feedback and the box left to ``uh``."""
    if not isinstance(inputs, Box):
        raise InvalidValueError(f"inputs must be a Box, got {type(inputs).__name__}")
    K = as_matrix("K", K, (inputs.dim, None))
    n = K.shape[1]
    try:
        D = as_positive_definite("D", D, n)
    except ShapeError as exc:
        raise ShapeError(f"D must have shape ({n}, {n}) to match K's {n} columns") from exc
    if not (np.isfinite(eps) and float(eps) > 0):
        raise InvalidValueError(f"eps must be a finite number > 0, got {eps!r}")
    reach = feedback_input_bound(K, D, float(eps))
    half = 0.5 * inputs.width
    if input_share is None:
        reserved = reach
    else:
        share = float(input_share)
        if not 0.0 <= share <= 1.0:
            raise InvalidValueError(f"input_share must lie in [0, 1], got {input_share!r}")
        reserved = share * half
        if np.any(reach > reserved):
            with np.errstate(divide="ignore", invalid="ignore"):
                needed = np.where(half > 0, reach / np.where(half > 0, half, 1.0), np.inf)
            k = int(np.argmax(np.where(reach > reserved, needed, -np.inf)))
            raise InvalidValueError(
                f"the feedback K (x - xh) needs {needed[k]:.6g} of the half width of input axis "
                f"{k} on ||x - xh||_D <= {float(eps):g}, but input_share is {share:g}"
            )
    return reserved, box_left_to_uhat(inputs, reserved, reach, f"||x - xh||_D <= {float(eps):g}")


def box_left_to_uhat(inputs: Box, reserved: np.ndarray, reach: np.ndarray, on: str) -> Box:
    """``inputs`` shrunk by ``reserved`` per axis (rounded inwards where it is > 0).

    Raises :class:`InputMarginError` naming the feedback's ``reach`` on the error set ``on``
    when nothing is left.
    """
    lower = np.asarray(inputs.lower, dtype=float) + reserved
    upper = np.asarray(inputs.upper, dtype=float) - reserved
    lower = np.where(reserved > 0, np.nextafter(lower, np.inf), lower)
    upper = np.where(reserved > 0, np.nextafter(upper, -np.inf), upper)
    if np.any(lower > upper):
        raise InputMarginError(
            f"K leaves no input margin: |K (x - xh)| reaches up to "
            f"{np.array2string(reach, precision=6)} per input axis on {on}, but U has half-width "
            f"{np.array2string(0.5 * inputs.width, precision=6)}"
        )
    return Box(lower, upper, name="abstract inputs")


def abstract_inputs(inputs: Box, K, D, eps: float, input_share: float | None) -> tuple[float, Box]:
    """The share of the half widths reserved and the abstract input box (for ``quantify``).

    Without K nothing is reserved unless ``input_share`` asks for it; the share reported is
    the largest ``reserved_k / half_width_k``, rounded up.
    """
    if K is None:
        K = np.zeros((inputs.dim, np.asarray(D).shape[0]))
    reserved, box = _reserve(inputs, K, D, eps, input_share)
    if input_share is not None:
        return float(input_share), box
    half = 0.5 * inputs.width
    ratios = reserved[half > 0] / half[half > 0]
    share = float(np.max(ratios)) if ratios.size else 0.0
    return (float(np.nextafter(share, np.inf)) if share > 0 else 0.0), box

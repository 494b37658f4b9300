"""Weighted norms and ellipsoids: the one place for the geometric tests.

Relations ``||x - xhat||_D <= eps`` (eq:LMI_D) and waypoint ellipsoids
``E(x_w) = {x : ||x - x_w||_Dw <= eps_w}`` (App. B) use the same few computations; every
containment test here errs on the safe side (radii are inflated by :data:`RADIUS_SLACK`
before a point or an ellipsoid is declared *inside*, shrunk before it is declared *outside*).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import as_positive_definite, readonly_array
from ..errors import InvalidValueError, ShapeError
from ._system import Box

__all__ = [
    "RADIUS_SLACK",
    "Ellipsoid",
    "axis_reach",
    "box_corner_offsets",
    "half_cell_norm",
    "norm_ratio",
    "weighted_norm",
    "weighted_norm_sq",
]

#: Relative inflation of a radius computed in floating point before it bounds a set from outside.
RADIUS_SLACK = 1e-12


def weighted_norm_sq(diff, D) -> np.ndarray:
    """``diff^T D diff`` over the last axis (batches allowed)."""
    diff = np.asarray(diff, dtype=float)
    return np.einsum("...i,ij,...j->...", diff, np.asarray(D, dtype=float), diff)


def weighted_norm(diff, D) -> np.ndarray:
    """``||diff||_D = sqrt(diff^T D diff)`` over the last axis."""
    return np.sqrt(np.maximum(weighted_norm_sq(diff, D), 0.0))


def axis_reach(radius, D) -> np.ndarray:
    """Half-widths of the bounding box of ``{e : ||e||_D <= radius}``, rounded outwards.

    ``radius * sqrt((D^-1)_kk)`` per axis ``k`` (the support function along the axes).
    """
    D = np.asarray(D, dtype=float)
    return float(radius) * np.sqrt(np.diag(np.linalg.inv(D))) * (1.0 + RADIUS_SLACK)


def box_corner_offsets(half_widths) -> np.ndarray:
    """The ``2**d`` corners ``(+-w_1, ..., +-w_d)`` of a centred box, shape ``(2**d, d)``."""
    w = np.asarray(half_widths, dtype=float)
    d = w.shape[0]
    bits = (np.arange(2**d)[:, None] >> np.arange(d)) & 1
    return np.where(bits == 1, w, -w)


def half_cell_norm(h, D) -> float:
    """``max ||x - c||_D`` over a cell of widths ``h`` around its centre ``c`` (rounded up).

    The D-norm is convex, so the maximum is at a corner.
    """
    corners = box_corner_offsets(0.5 * np.asarray(h, dtype=float))
    return float(np.sqrt(np.max(weighted_norm_sq(corners, D)))) * (1.0 + RADIUS_SLACK)


def _sqrtm_psd(M: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(M)
    return (V * np.sqrt(np.maximum(w, 0.0))) @ V.T


def norm_ratio(D, Dw) -> float:
    """``kappa = max_{e != 0} ||e||_Dw / ||e||_D = ||Dw^{1/2} D^{-1/2}||_2`` (rounded up)."""
    D = np.asarray(D, dtype=float)
    D_inv_half = np.linalg.inv(_sqrtm_psd(D))
    return float(np.linalg.norm(_sqrtm_psd(np.asarray(Dw, dtype=float)) @ D_inv_half, 2)) * (1.0 + RADIUS_SLACK)


@dataclass(frozen=True, eq=False, init=False)
class Ellipsoid:
    """Ellipsoids ``{x : ||x - c||_D <= radius}`` sharing one shape matrix and radius.

    Parameters
    ----------
    centers : array_like, shape (k, n) or (n,)
    shape : array_like, shape (n, n)
        Symmetric positive definite ``D``.
    radius : float
        ``> 0``.
    """

    centers: np.ndarray
    shape: np.ndarray
    radius: float

    def __init__(self, centers, shape, radius: float):
        c = np.atleast_2d(np.asarray(centers, dtype=float))
        if c.ndim != 2:
            raise ShapeError(f"ellipsoid centers must have shape (k, n), got shape {c.shape}")
        n = c.shape[1]
        D = as_positive_definite("ellipsoid shape matrix", shape, n)
        if not (float(radius) > 0.0 and np.isfinite(radius)):
            raise InvalidValueError(f"ellipsoid radius must be a finite number > 0, got {radius!r}")
        object.__setattr__(self, "centers", readonly_array(c))
        object.__setattr__(self, "shape", D)
        object.__setattr__(self, "radius", float(radius))

    @property
    def dim(self) -> int:
        """Dimension n."""
        return int(self.centers.shape[1])

    def __len__(self) -> int:
        return int(self.centers.shape[0])

    @property
    def reach(self) -> np.ndarray:
        """Half-widths of the bounding box of each ellipsoid (rounded outwards)."""
        return axis_reach(self.radius, self.shape)

    def contains(self, x, *, slack: float = 0.0) -> np.ndarray:
        """``(..., k)`` bool: point ``x[...]`` lies in ellipsoid ``k`` (radius times ``1 + slack``).

        Parameters
        ----------
        x : array_like, shape (..., n)
        slack : float
            Relative change of the radius (negative: a sound inner test against rounding).
        """
        x = np.asarray(x, dtype=float)
        if x.shape[-1] != self.dim:
            raise ShapeError(f"points must have last dimension {self.dim}, got shape {x.shape}")
        diff = x[..., None, :] - self.centers
        r = self.radius * (1.0 + slack)
        return weighted_norm_sq(diff, self.shape) <= r * r

    def inside_box(self, box: Box, *, margin: float = 0.0) -> np.ndarray:
        """``(k,)`` bool: ellipsoid ``k`` lies in ``box`` shrunk by ``margin`` (sound: reach rounded up).

        Parameters
        ----------
        box : Box
        margin : float
            Shrinks every face of the box inwards.
        """
        reach = self.reach
        lo = self.centers - reach >= np.asarray(box.lower) + margin
        hi = self.centers + reach <= np.asarray(box.upper) - margin
        return np.all(lo & hi, axis=-1)

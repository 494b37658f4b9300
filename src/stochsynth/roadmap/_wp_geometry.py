"""Well-posedness of waypoint ellipsoids and tubes: inside ``X``, one letter (section 3.2).

For a region ``{y : H y <= h}`` (boxes as their ``2 d`` faces), ``y = C x`` and the ellipsoid
``E(c) = {x : ||x - c||_Dw <= rho}``, ``C E(c)`` is *inside* iff
``H_i C c + rho ||Dw^{-1/2} C^T H_i^T|| <= h_i`` for every row (exact, support function) and
*disjoint* if one row separates; for a Euclidean-ball image of a box the exact distance test is
used.  All tests keep :data:`GEOMETRY_TOLERANCE` on the safe side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import as_matrix, as_positive_definite
from .._validation import readonly_array as _readonly
from ..errors import ShapeError
from ..model import Box, BoxRegion, Ellipsoid, RegionSet

__all__ = ["GEOMETRY_TOLERANCE", "ellipsoid_in_box", "ellipsoid_letters", "shrunk_input_box"]

#: Safety margin (absolute) of every geometric containment / disjointness test.
GEOMETRY_TOLERANCE = 1e-9


def check_shape_matrix(Dw, n: int) -> np.ndarray:
    return _readonly(np.eye(n)) if Dw is None else as_positive_definite("Dw", Dw, n)


def support_radius(directions: np.ndarray, Dw_inv: np.ndarray, eps: float) -> np.ndarray:
    """``eps ||Dw^{-1/2} a||`` for each row ``a`` of ``directions`` (support of ``E(0)``)."""
    quad = np.einsum("ij,jk,ik->i", directions, Dw_inv, directions)
    return eps * np.sqrt(np.maximum(quad, 0.0))


def ellipsoid_in_box(centers, eps: float, Dw: np.ndarray, box: Box) -> np.ndarray:
    """Whether each ellipsoid ``{x : (x - c)^T Dw (x - c) <= eps^2}`` lies in ``box`` (exact).

    Parameters
    ----------
    centers : array_like, shape (..., n)
    eps : float
    Dw : ndarray, shape (n, n), symmetric positive definite
    box : Box

    Returns
    -------
    ndarray of bool, shape (...)
    """
    c = np.asarray(centers, dtype=float)
    if c.size == 0:
        return np.zeros(c.shape[:-1], dtype=bool)
    inside = Ellipsoid(c.reshape(-1, c.shape[-1]), Dw, eps).inside_box(box, margin=GEOMETRY_TOLERANCE)
    return inside.reshape(c.shape[:-1])


def shrunk_input_box(inputs: Box, K: np.ndarray, eps: float, Dw: np.ndarray) -> Box | None:
    """``U`` shrunk by ``K E(0)`` per input axis: ``v`` in it gives ``v + K d`` in ``U`` for all
    ``d`` in ``E(0)``.  ``None`` when the shrunk box is empty.

    Parameters
    ----------
    inputs : Box
        ``U``.
    K : ndarray, shape (m, n)
    eps : float
        Radius of ``E(0)``.
    Dw : ndarray, shape (n, n)
    """
    margin = support_radius(K, np.linalg.inv(Dw), eps) * (1.0 + 1e-12) + GEOMETRY_TOLERANCE
    lower, upper = inputs.lower + margin, inputs.upper - margin
    if np.any(lower > upper):
        return None
    return Box(lower, upper, name="shrunk inputs")


@dataclass(frozen=True)
class RegionGeometry:
    """Half-space form of one region with its *unit* support radii in state coordinates."""

    slope: np.ndarray  # H C, shape (rows, n)
    offset: np.ndarray  # h, shape (rows,)
    unit_radius: np.ndarray  # ||Dw^{-1/2} C^T H_i^T||, shape (rows,)
    exact_box: BoxRegion | None  # region for the exact ball/box distance test
    unit_ball_radius: float  # sqrt(s) when C Dw^{-1} C^T = s I


def region_geometries(regions: RegionSet, C: np.ndarray, Dw: np.ndarray) -> tuple[RegionGeometry, ...]:
    Dw_inv = np.linalg.inv(Dw)
    out_shape = C @ Dw_inv @ C.T
    s = float(np.mean(np.diag(out_shape)))
    isotropic = np.allclose(out_shape, s * np.eye(C.shape[0]), rtol=1e-12, atol=1e-14)
    geoms = []
    for region in regions:
        if region.dim != C.shape[0]:
            raise ShapeError(
                f"region {region.name!r} has dimension {region.dim}, but the output y = C x has "
                f"dimension {C.shape[0]}"
            )
        poly = region.as_polytope() if isinstance(region, BoxRegion) else region
        slope = poly.H @ C
        geoms.append(
            RegionGeometry(
                slope=slope,
                offset=np.asarray(poly.h, float),
                unit_radius=support_radius(slope, Dw_inv, 1.0) * (1.0 + 1e-12),
                exact_box=region if (isotropic and isinstance(region, BoxRegion)) else None,
                unit_ball_radius=float(np.sqrt(s)) * (1.0 + 1e-12) if isotropic else np.nan,
            )
        )
    return tuple(geoms)


def letters_from_geometries(centers: np.ndarray, geoms, C: np.ndarray, eps):
    """Letters and one-letter flags of ``E(c)`` for centres ``(..., n)``.

    ``eps`` is a float or an array broadcasting against ``centers.shape[:-1]`` (per-tube radii).
    """
    c = np.asarray(centers, dtype=float)
    eps = np.asarray(eps, dtype=float)
    letters = np.zeros(c.shape[:-1], dtype=np.int64)
    well_posed = np.ones(c.shape[:-1], dtype=bool)
    for bit, g in enumerate(geoms):
        slack = c @ g.slope.T - g.offset  # <= 0 inside each half-space
        radius = eps[..., None] * g.unit_radius
        inside = np.all(slack + radius <= -GEOMETRY_TOLERANCE, axis=-1)
        if g.exact_box is not None:
            disjoint = g.exact_box.distance(c @ C.T) > eps * g.unit_ball_radius + GEOMETRY_TOLERANCE
        else:
            disjoint = np.any(slack - radius > GEOMETRY_TOLERANCE, axis=-1)
        letters |= inside.astype(np.int64) << bit
        well_posed &= inside | disjoint
    return letters, well_posed


def ellipsoid_letters(centers, eps: float, Dw, C, regions: RegionSet):
    """Letter of each ellipsoid ``E(c)`` and whether it carries one letter (module docstring).

    Parameters
    ----------
    centers : array_like, shape (..., n)
    eps : float
    Dw : array_like, shape (n, n)
    C : array_like, shape (p, n)
        Output matrix; the regions live in ``y = C x``.
    regions : RegionSet

    Returns
    -------
    letters : ndarray of int64, shape (...)
        Bit ``i`` set iff the ellipsoid's image lies in region ``i`` (meaningful where
        ``well_posed``).
    well_posed : ndarray of bool, shape (...)
        Every region contains the image or is provably disjoint from it.
    """
    C = as_matrix("C", C)
    Dw = check_shape_matrix(Dw, C.shape[1])
    return letters_from_geometries(centers, region_geometries(regions, C, Dw), C, eps)

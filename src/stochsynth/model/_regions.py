"""Output regions bound to atomic propositions: boxes, polytopes and their geometric tests.

A region is a closed set in the output space ``y = C x``; the atomic proposition of the same
name is true at ``y`` iff ``y`` lies in the region.  The ball tests round towards more possible
letters (``ball_meets`` over-, and ``ball_inside`` under-approximated), which is conservative
for the robust synthesis; the box tests (:class:`BoxMargin`, per-axis half-widths) do the same
for an axis-aligned error box.  The ordered set of regions and its letters: ``_region_set``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .._validation import as_matrix, as_vector
from ..errors import InvalidValueError, ShapeError
from ._system import Box

__all__ = ["BoxMargin", "BoxRegion", "PolytopeRegion", "Region", "as_radius", "region_from_spec"]

#: Relative rounding slack of the polytope tests, always on the conservative side.
_SLACK = 1e-12

_ATOM_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _ATOM_NAME.match(name) or name in {"true", "false"}:
        raise InvalidValueError(
            f"region name {name!r} is not a valid atomic proposition "
            "(letters, digits and _, not starting with a digit, not 'true'/'false')"
        )
    if len(name) == 1 and name in "XUFGRWM":
        raise InvalidValueError(f"region name {name!r} clashes with a temporal operator")
    return name


def _points(name: str, y, dim: int) -> np.ndarray:
    p = np.asarray(y, dtype=float)
    if p.ndim == 0 or p.shape[-1] != dim:
        raise ShapeError(
            f"points for region {name!r} must have last dimension {dim}, got shape {p.shape}"
        )
    return p


def as_radius(eps) -> np.ndarray:
    """The ball radius ``eps`` as a float array, checked finite and ``>= 0``.

    Parameters
    ----------
    eps : float or array_like
    """
    e = np.asarray(eps, dtype=float)
    if np.any(e < 0) or not np.all(np.isfinite(e)):
        raise InvalidValueError(f"eps must be finite and >= 0, got {eps!r}")
    return e


@dataclass(frozen=True, eq=False)
class BoxMargin:
    """The error box ``{e : |e_k| <= half_widths_k}`` around each output point.

    Passed instead of a ball radius to :meth:`RegionSet.possibly_true` / ``possibly_false``
    (the label margins of the reach relation).

    Parameters
    ----------
    half_widths : array_like, shape (p,)
        Finite and ``>= 0``.
    """

    half_widths: np.ndarray

    def __post_init__(self):
        r = as_vector("half_widths", self.half_widths)
        if not np.all(np.isfinite(r)) or np.any(r < 0):
            raise InvalidValueError(f"half_widths must be finite and >= 0, got {r.tolist()}")
        object.__setattr__(self, "half_widths", r)

    def check(self, dim: int) -> np.ndarray:
        """The half-widths, checked against the output dimension ``dim``.

        Parameters
        ----------
        dim : int
            Output dimension of the regions.
        """
        if self.half_widths.shape != (dim,):
            raise ShapeError(f"the error box has {self.half_widths.shape[0]} half-widths, "
                             f"but the regions have output dimension {dim}")
        return self.half_widths


def _interval_meets(p, e, lower, upper) -> np.ndarray:
    """Per coordinate: ``[p - e, p + e]`` meets ``[lower, upper]``."""
    return (p + e >= lower) & (p - e <= upper)


def _interval_inside(p, e, lower, upper) -> np.ndarray:
    """Per coordinate: ``[p - e, p + e]`` lies in ``[lower, upper]``."""
    return (p - e >= lower) & (p + e <= upper)


def _margin(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Half-widths rounded up, plus the coordinate-relative rounding slack."""
    return r * (1.0 + _SLACK) + _SLACK * (1.0 + np.abs(p))


@dataclass(frozen=True, eq=False)
class BoxRegion:
    """The box ``{y : lower <= y <= upper}`` bound to the proposition ``name``.

    Parameters
    ----------
    name : str
        The atomic proposition (letters, digits and ``_``; not ``true``/``false`` nor a
        temporal operator).
    lower, upper : array_like, shape (p,)
        Corners in the output space; ``lower <= upper``.
    """

    name: str
    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self):
        _check_name(self.name)
        box = Box(self.lower, self.upper, name=f"region {self.name!r}")
        object.__setattr__(self, "lower", box.lower)
        object.__setattr__(self, "upper", box.upper)

    @property
    def dim(self) -> int:
        """Output dimension p."""
        return int(self.lower.shape[0])

    def contains(self, y) -> np.ndarray:
        """Whether each point lies in the (closed) box.

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.
        """
        p = _points(self.name, y, self.dim)
        return np.all((p >= self.lower) & (p <= self.upper), axis=-1)

    def distance(self, y) -> np.ndarray:
        """Euclidean distance from each point to the box (0 inside).

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.
        """
        p = _points(self.name, y, self.dim)
        gap = np.maximum(np.maximum(self.lower - p, p - self.upper), 0.0)
        return np.sqrt(np.sum(gap * gap, axis=-1))

    def ball_meets(self, y, eps) -> np.ndarray:
        """Whether the closed ball of radius ``eps`` around each point meets the box.

        Exact up to rounding, which is put on the outer side (more letters is conservative).

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.
        eps : float or array_like, shape (...)
            Ball radius (Euclidean, ``>= 0``), broadcast against the points.
        """
        p = _points(self.name, y, self.dim)
        e = as_radius(eps)
        slack = _SLACK * (1.0 + np.max(np.abs(p), axis=-1))
        # eps = 0 is the point itself: its exact label (the relation is x = xhat)
        return np.where(e == 0, self.contains(p), self.distance(p) <= e * (1.0 + _SLACK) + slack)

    def ball_inside(self, y, eps) -> np.ndarray:
        """Whether the closed ball of radius ``eps`` around each point lies inside the box.

        Under-approximated (a ball declared inside is inside): rounding slack on the inner side.

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.
        eps : float or array_like, shape (...)
            Ball radius (Euclidean, ``>= 0``), broadcast against the points.
        """
        p = _points(self.name, y, self.dim)
        e0 = as_radius(eps)
        return np.where(e0 == 0, self.contains(p), self._holds_box(p, _margin(p, e0[..., None])))

    def _holds_box(self, p: np.ndarray, e: np.ndarray) -> np.ndarray:
        """``[p - e, p + e]`` inside the box (``e`` already rounded up)."""
        return np.all(_interval_inside(p, e, self.lower, self.upper), axis=-1)

    def box_meets(self, y, margin: BoxMargin) -> np.ndarray:
        """Whether the error box around each point meets the box (exact, rounded outwards).

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.
        margin : BoxMargin
        """
        p = _points(self.name, y, self.dim)
        e = _margin(p, margin.check(self.dim))
        return np.all(_interval_meets(p, e, self.lower, self.upper), axis=-1)

    def box_inside(self, y, margin: BoxMargin) -> np.ndarray:
        """Whether the error box around each point lies inside the box (exact, rounded inwards).

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.
        margin : BoxMargin
        """
        p = _points(self.name, y, self.dim)
        return self._holds_box(p, _margin(p, margin.check(self.dim)))

    def box_tests_per_axis(self, values, margin: BoxMargin, *, inside: bool) -> list[np.ndarray]:
        """:meth:`box_meets` (or :meth:`box_inside`) per output axis, for a product lattice of points.

        A point of the lattice passes when it passes on every axis; the per-coordinate tests and
        their rounding are those of :meth:`box_meets` and :meth:`box_inside`, so the combined
        result is the same bit for bit.

        Parameters
        ----------
        values : sequence of array_like, one 1-D array per output axis
            The coordinates the lattice takes on each axis.
        margin : BoxMargin
        inside : bool
            The inside test instead of the meets test.
        """
        if len(values) != self.dim:
            raise ShapeError(f"lattice values for region {self.name!r} need {self.dim} axes, got {len(values)}")
        r = margin.check(self.dim)
        test = _interval_inside if inside else _interval_meets
        out = []
        for k, v in enumerate(values):
            p = np.asarray(v, dtype=float).ravel()
            out.append(test(p, _margin(p, r[k]), self.lower[k], self.upper[k]))
        return out

    def as_polytope(self) -> PolytopeRegion:
        """The same set as a :class:`PolytopeRegion` ``{y : H y <= h}``."""
        d = self.dim
        H = np.vstack([np.eye(d), -np.eye(d)])
        h = np.concatenate([self.upper, -self.lower])
        return PolytopeRegion(self.name, H, h)

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)``."""
        return self.lower, self.upper


@dataclass(frozen=True, eq=False)
class PolytopeRegion:
    """The convex polytope ``{y : H y <= h}`` bound to the proposition ``name``.

    Parameters
    ----------
    name : str
        The atomic proposition (as for :class:`BoxRegion`).
    H : array_like, shape (rows, p)
        Half-space normals (no zero row).
    h : array_like, shape (rows,)
        Half-space offsets.
    """

    name: str
    H: np.ndarray
    h: np.ndarray

    def __post_init__(self):
        _check_name(self.name)
        H = as_matrix(f"region {self.name!r} H", self.H)
        h = as_vector(f"region {self.name!r} h", self.h, H.shape[0])
        norms = np.linalg.norm(H, axis=1)
        if np.any(norms == 0):
            raise InvalidValueError(f"region {self.name!r}: H has a zero row")
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "h", h)

    @property
    def dim(self) -> int:
        """Output dimension p."""
        return int(self.H.shape[1])

    @property
    def _row_norms(self) -> np.ndarray:
        return np.linalg.norm(self.H, axis=1)

    def _slack(self, y) -> np.ndarray:
        p = _points(self.name, y, self.dim)
        return p @ self.H.T - self.h  # <= 0 inside each half-space

    def contains(self, y) -> np.ndarray:
        """Whether each point satisfies every half-space (closed).

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.
        """
        return np.all(self._slack(y) <= 0.0, axis=-1)

    def ball_meets(self, y, eps) -> np.ndarray:
        """Whether the closed ball of radius ``eps`` may meet the polytope.

        Over-approximated (the ball meets every half-space, which does not imply it meets their
        intersection), with rounding slack on the outer side: more letters is conservative.

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.
        eps : float or array_like, shape (...)
            Ball radius (Euclidean, ``>= 0``), broadcast against the points.
        """
        e0 = as_radius(eps)
        meets = self._meets_half_spaces(y, e0[..., None] * self._row_norms)
        return np.where(e0 == 0, self.contains(y), meets)  # eps = 0: the exact label

    def ball_inside(self, y, eps) -> np.ndarray:
        """Whether the closed ball of radius ``eps`` lies inside the polytope.

        Exact up to rounding, which is put on the inner side (a ball declared inside is inside).

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.
        eps : float or array_like, shape (...)
            Ball radius (Euclidean, ``>= 0``), broadcast against the points.
        """
        e0 = as_radius(eps)
        inside = self._inside_half_spaces(y, e0[..., None] * self._row_norms)
        return np.where(e0 == 0, self.contains(y), inside)  # eps = 0: the exact label

    def box_meets(self, y, margin: BoxMargin) -> np.ndarray:
        """Whether the error box may meet the polytope (every half-space met: over-approximated).

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.
        margin : BoxMargin
        """
        reach = np.abs(self.H) @ margin.check(self.dim)  # support of the box along each normal
        return self._meets_half_spaces(y, reach * (1.0 + _SLACK))

    def box_inside(self, y, margin: BoxMargin) -> np.ndarray:
        """Whether the error box lies inside the polytope (exact, rounded inwards).

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.
        margin : BoxMargin
        """
        reach = np.abs(self.H) @ margin.check(self.dim)
        return self._inside_half_spaces(y, reach * (1.0 + _SLACK))

    def _meets_half_spaces(self, y, reach) -> np.ndarray:
        """Every half-space met by a set of support ``reach`` along its normal (slack outwards)."""
        return np.all(self._slack(y) <= reach + _SLACK * self._scale, axis=-1)

    def _inside_half_spaces(self, y, reach) -> np.ndarray:
        """A set of support ``reach`` inside every half-space (slack inwards)."""
        return np.all(self._slack(y) + reach <= -_SLACK * self._scale, axis=-1)

    @property
    def _scale(self) -> np.ndarray:
        return 1.0 + np.abs(self.h)

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (by LP); infinite where unbounded."""
        from scipy.optimize import linprog  # lazy: scipy.optimize, ~55 ms of every start-up (docs/architecture.md)

        d = self.dim
        lo, hi = np.full(d, -np.inf), np.full(d, np.inf)
        for k in range(d):
            c = np.zeros(d)
            c[k] = 1.0
            for sign, store in ((1.0, lo), (-1.0, hi)):
                res = linprog(sign * c, A_ub=self.H, b_ub=self.h, bounds=[(None, None)] * d)
                if res.status == 0:
                    store[k] = sign * res.fun
        return lo, hi


Region = BoxRegion | PolytopeRegion


def region_from_spec(name: str, spec) -> Region:
    """Build a region from a mapping with ``lower``/``upper`` or ``H``/``h``."""
    if isinstance(spec, (BoxRegion, PolytopeRegion)):
        return spec
    if not isinstance(spec, Mapping):
        raise InvalidValueError(
            f"region {name!r} must be a mapping with keys lower/upper or H/h, got {spec!r}"
        )
    keys = set(spec)
    if keys == {"lower", "upper"}:
        return BoxRegion(name, spec["lower"], spec["upper"])
    if keys == {"H", "h"}:
        return PolytopeRegion(name, spec["H"], spec["h"])
    raise InvalidValueError(
        f"region {name!r} has keys {sorted(keys)}; expected ['lower', 'upper'] or ['H', 'h']"
    )

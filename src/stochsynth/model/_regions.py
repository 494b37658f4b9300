"""Output regions bound to atomic propositions.

A region is a closed set in the output space ``y = C x``; the atomic proposition of the same
name is true at ``y`` iff ``y`` lies in the region.  A *letter* is the set of true propositions,
in vectorised code an integer bit mask over ``RegionSet.atoms`` (bit ``i`` set iff ``atoms[i]``
is true).  The ball tests round towards more possible letters (``ball_meets`` over-, and
``ball_inside`` under-approximated), which is conservative for the robust synthesis; the
box tests (:class:`BoxMargin`, per-axis half-widths) do the same for an axis-aligned error box.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from .._validation import as_matrix, as_vector
from ..errors import InvalidValueError, ShapeError
from ._system import Box

__all__ = ["MAX_ATOMS", "BoxMargin", "BoxRegion", "PolytopeRegion", "RegionSet", "Region"]

MAX_ATOMS = 16
"""Largest number of atomic propositions (a DFA table has ``2**n_atoms`` columns)."""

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


def _eps(eps) -> np.ndarray:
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
        e = _eps(eps)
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
        e0 = _eps(eps)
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
        e0 = _eps(eps)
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
        e0 = _eps(eps)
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
        from scipy.optimize import linprog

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


@dataclass(frozen=True, eq=False, init=False)
class RegionSet:
    """An ordered set of regions; ``atoms[i]`` is bit ``i`` of a letter mask.

    Parameters
    ----------
    regions : iterable of BoxRegion / PolytopeRegion, or mapping name -> region spec
    dim : int, optional
        Output dimension to check every region against.
    """

    regions: tuple[Region, ...]
    atoms: tuple[str, ...] = field(default=())

    def __init__(self, regions, *, dim: int | None = None):
        if isinstance(regions, Mapping):
            regs = tuple(region_from_spec(k, v) for k, v in regions.items())
        else:
            regs = tuple(regions)
        names = [r.name for r in regs]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise InvalidValueError(f"duplicate region names: {dup}")
        if len(regs) > MAX_ATOMS:
            raise InvalidValueError(f"at most {MAX_ATOMS} atomic propositions are supported, got {len(regs)}")
        dims = {r.dim for r in regs}
        if dim is not None:
            for r in regs:
                if r.dim != dim:
                    raise ShapeError(
                        f"region {r.name!r} has dimension {r.dim}, but the output space has "
                        f"dimension {dim}"
                    )
        elif len(dims) > 1:
            raise ShapeError(f"regions have different dimensions: { {r.name: r.dim for r in regs} }")
        object.__setattr__(self, "regions", regs)
        object.__setattr__(self, "atoms", tuple(names))

    def __len__(self):
        return len(self.regions)

    def __iter__(self):
        return iter(self.regions)

    def __getitem__(self, name: str) -> Region:
        for r in self.regions:
            if r.name == name:
                return r
        raise KeyError(f"no region named {name!r}; regions are {list(self.atoms)}")

    @property
    def n_letters(self) -> int:
        """Number of letters, ``2**len(regions)``."""
        return 1 << len(self.regions)

    def same_regions(self, other) -> bool:
        """Whether ``other`` has the same atoms, in the same order, with the same geometry.

        Parameters
        ----------
        other : RegionSet
        """
        if other is self:
            return True
        if not isinstance(other, RegionSet) or other.atoms != self.atoms:
            return False
        for a, b in zip(self.regions, other.regions):
            if type(a) is not type(b):
                return False
            fields = ("lower", "upper") if isinstance(a, BoxRegion) else ("H", "h")
            if not all(np.array_equal(getattr(a, f), getattr(b, f)) for f in fields):
                return False
        return True

    def label(self, y) -> np.ndarray:
        """Letter mask (int) of each point: bit i set iff the point is in region i.

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.

        Returns
        -------
        ndarray of int64, shape (...)
        """
        y = np.asarray(y, dtype=float)
        boxes = self._box_corners
        if boxes is not None:  # every region a box: one comparison for all (the same closed tests)
            if y.ndim == 0 or y.shape[-1] != boxes[0].shape[1]:
                return self._label_each(y)  # the regions name the bad shape
            inside = ((y[..., None, :] >= boxes[0]) & (y[..., None, :] <= boxes[1])).all(axis=-1)
            return inside.astype(np.int64) @ boxes[2]
        return self._label_each(y)

    def _label_each(self, y: np.ndarray) -> np.ndarray:
        mask = np.zeros(y.shape[:-1], dtype=np.int64)
        for i, r in enumerate(self.regions):
            mask |= r.contains(y).astype(np.int64) << i
        return mask

    @functools.cached_property
    def _box_corners(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(lower (R, p), upper (R, p), bits (R,))`` when every region is a box, else ``None``."""
        boxes = [r for r in self.regions if isinstance(r, BoxRegion)]
        if not boxes or len(boxes) != len(self.regions):
            return None
        lower = np.stack([r.lower for r in boxes])
        upper = np.stack([r.upper for r in boxes])
        return lower, upper, (np.int64(1) << np.arange(len(self.regions), dtype=np.int64))

    def letter_to_set(self, mask: int) -> frozenset:
        """The atom names of a letter mask.

        Parameters
        ----------
        mask : int
            Letter bit mask over :attr:`atoms`.
        """
        return frozenset(a for i, a in enumerate(self.atoms) if (int(mask) >> i) & 1)

    def set_to_letter(self, letter: Iterable[str]) -> int:
        """The letter mask of a set of atom names.

        Parameters
        ----------
        letter : iterable of str
            Names of the true atomic propositions.

        Raises
        ------
        InvalidValueError
            For a name that is not a region of the set.
        """
        mask = 0
        for a in letter:
            try:
                mask |= 1 << self.atoms.index(a)
            except ValueError:
                raise InvalidValueError(
                    f"unknown atomic proposition {a!r}; known are {list(self.atoms)}"
                ) from None
        return mask

    def possibly_true(self, y, eps) -> np.ndarray:
        """Bool array (..., n_atoms): the eps-ball around y meets region i (over-approximated).

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.
        eps : float or array_like, shape (...), or BoxMargin
            Ball radius (Euclidean, ``>= 0``), broadcast against the points, or an error box.
        """
        return self._each_region(y, eps, inside=False)

    def possibly_false(self, y, eps) -> np.ndarray:
        """Bool array (..., n_atoms): the eps-ball around y is not inside region i.

        Parameters
        ----------
        y : array_like, shape (..., p)
            Output points.
        eps : float or array_like, shape (...), or BoxMargin
            Ball radius (Euclidean, ``>= 0``), broadcast against the points, or an error box.
        """
        return ~self._each_region(y, eps, inside=True)

    def _each_region(self, y, eps, *, inside: bool) -> np.ndarray:
        """``meets`` or ``inside`` of every region for a ball radius or an error box, (..., n_atoms)."""
        if not self.regions:
            return _no_atoms(y, eps)
        boxed = isinstance(eps, BoxMargin)
        if inside:
            tests = [r.box_inside if boxed else r.ball_inside for r in self.regions]
        else:
            tests = [r.box_meets if boxed else r.ball_meets for r in self.regions]
        return np.stack([test(y, eps) for test in tests], axis=-1)


def _no_atoms(y, eps) -> np.ndarray:
    """The (..., 0) bool array of a RegionSet without regions (eps is still checked)."""
    if not isinstance(eps, BoxMargin):
        _eps(eps)
    p = np.asarray(y, dtype=float)
    if p.ndim == 0:
        raise ShapeError(f"points must have a last axis of coordinates, got shape {p.shape}")
    return np.zeros(p.shape[:-1] + (0,), dtype=bool)

"""The ordered set of output regions (:class:`RegionSet`): its atoms, letters and labels.

A *letter* is the set of true propositions, in vectorised code an integer bit mask over
``RegionSet.atoms`` (bit ``i`` set iff ``atoms[i]`` is true).  The labels under a precision
are the regions' own ball or box tests (``_regions``), one per atom.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from ..errors import InvalidValueError, ShapeError
from ._regions import BoxMargin, BoxRegion, Region, as_radius, region_from_spec

__all__ = ["MAX_ATOMS", "RegionSet"]

MAX_ATOMS = 16
"""Largest number of atomic propositions (a DFA table has ``2**n_atoms`` columns)."""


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
        as_radius(eps)
    p = np.asarray(y, dtype=float)
    if p.ndim == 0:
        raise ShapeError(f"points must have a last axis of coordinates, got shape {p.shape}")
    return np.zeros(p.shape[:-1] + (0,), dtype=bool)

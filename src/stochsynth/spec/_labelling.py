"""Labels of output points under a precision ``eps`` and DFA successor sets (eq:Qplus-orig).

:func:`possible_letters` over-approximates, atom by atom, the letters of the eps-ball around
a point; :func:`successor_sets` turns them into ``Q+_eps(q, yhat)``.  Why the atom-wise
combination is sound: ``docs/theory/scltl.md``, *Labels under a precision*.
"""

from __future__ import annotations

import numpy as np

from ..errors import ShapeError, SpecificationError
from ._atoms import check_same_atoms
from ._dfa import DFA

__all__ = [
    "possible_letters",
    "possible_letters_of_boxes",
    "possible_letters_on_lattice",
    "true_letters",
    "successor_sets",
    "successor_sets_at",
]


def _combine_atom_bounds(may_be_true: np.ndarray, may_be_false: np.ndarray) -> np.ndarray:
    """All letters compatible with per-atom possibilities, shape (..., 2**k).

    Built by doubling: after atom ``i`` the last axis indexes the masks over atoms ``0..i``,
    the masks with bit ``i`` clear coming first.
    """
    possible = np.ones(may_be_true.shape[:-1] + (1,), dtype=bool)
    for i in range(may_be_true.shape[-1]):
        bit_clear = possible & may_be_false[..., i, None]
        bit_set = possible & may_be_true[..., i, None]
        possible = np.concatenate([bit_clear, bit_set], axis=-1)
    return possible


def _as_points(regions, y) -> np.ndarray:
    points = np.asarray(y, dtype=float)
    if points.ndim == 0:
        raise ShapeError(f"points y must have a last axis of coordinates, got a scalar {y!r}")
    dims = {r.dim for r in regions}
    if dims and points.shape[-1] not in dims:
        raise ShapeError(
            f"points y must have last dimension {dims.pop()} (the output dimension of the "
            f"regions), got shape {points.shape}"
        )
    return points


def possible_letters(regions, y, eps) -> np.ndarray:
    """Letters possible within the closed eps-ball around each point.

    Parameters
    ----------
    regions : RegionSet
        The labelled regions (one per atom).
    y : array_like, shape (N, p) (or any (..., p))
        Output points.
    eps : float or array_like broadcastable to (N,), or BoxMargin
        Ball radius (>= 0), or an error box (:class:`~stochsynth.model.BoxMargin`).

    Returns
    -------
    numpy.ndarray of bool, shape (N, 2**k)
        ``[n, mask]`` is True iff the letter ``mask`` may be the label of some point of the
        ball around ``y[n]`` (a sound over-approximation; exact for ``eps = 0``).
    """
    points = _as_points(regions, y)
    may_be_true = regions.possibly_true(points, eps)
    may_be_false = regions.possibly_false(points, eps)
    return _combine_atom_bounds(may_be_true, may_be_false)


def possible_letters_on_lattice(regions, values, margin) -> np.ndarray:
    """:func:`possible_letters` of the points of a product lattice, axis by axis (box regions only).

    The box tests separate over the output axes, so each is made on the values of one axis
    and combined by broadcasting: the result equals ``possible_letters(regions, points,
    margin)`` for the lattice points in C order, without forming them.

    Parameters
    ----------
    regions : RegionSet
        Every region a :class:`~stochsynth.model.BoxRegion`.
    values : sequence of 1-D array_like, one per output axis
        The output coordinates the lattice takes on each axis.
    margin : BoxMargin

    Returns
    -------
    numpy.ndarray of bool, shape (prod(len(v)), 2**k)
    """
    shape = tuple(int(np.size(v)) for v in values)
    if not regions.regions:
        return np.ones((int(np.prod(shape, dtype=np.int64)), 1), dtype=bool)
    true, false = [], []
    for region in regions.regions:
        meets = region.box_tests_per_axis(values, margin, inside=False)
        inside = region.box_tests_per_axis(values, margin, inside=True)
        true.append(_outer_and(meets, shape))
        false.append(~_outer_and(inside, shape))
    return _combine_atom_bounds(np.stack(true, axis=-1), np.stack(false, axis=-1))


def possible_letters_of_boxes(regions, lower, upper) -> np.ndarray:
    """Letters possible in the closed boxes of a product lattice (box regions only), exactly.

    Box ``i`` is ``[lower[k][i_k], upper[k][i_k]]`` on each output axis ``k``; a region is possibly
    true where it meets the box and possibly false where the box is not inside it, both tested on
    the floats as given (no margin: the boxes are the sets themselves).

    Parameters
    ----------
    regions : RegionSet
        Every region a :class:`~stochsynth.model.BoxRegion`.
    lower, upper : sequence of 1-D array_like, one per output axis
        The boxes' ends on each axis.

    Returns
    -------
    numpy.ndarray of bool, shape (prod(len(lower[k])), 2**k)
    """
    lows = [np.asarray(v, dtype=float).ravel() for v in lower]
    highs = [np.asarray(v, dtype=float).ravel() for v in upper]
    shape = tuple(v.size for v in lows)
    if not regions.regions:
        return np.ones((int(np.prod(shape, dtype=np.int64)), 1), dtype=bool)
    true, false = [], []
    for region in regions.regions:
        meets = [(lo <= region.upper[k]) & (hi >= region.lower[k]) for k, (lo, hi) in enumerate(zip(lows, highs))]
        inside = [(lo >= region.lower[k]) & (hi <= region.upper[k]) for k, (lo, hi) in enumerate(zip(lows, highs))]
        true.append(_outer_and(meets, shape))
        false.append(~_outer_and(inside, shape))
    return _combine_atom_bounds(np.stack(true, axis=-1), np.stack(false, axis=-1))


def _outer_and(per_axis: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
    """``all_k per_axis[k][i_k]`` over the lattice, flattened in C order."""
    out = np.ones(shape, dtype=bool)
    for k, test in enumerate(per_axis):
        view = [1] * len(shape)
        view[k] = shape[k]
        out &= test.reshape(view)
    return out.ravel()


def true_letters(regions, y) -> np.ndarray:
    """The exact letter mask (int) of each point: ``regions.label(y)``.

    Parameters
    ----------
    regions : RegionSet
    y : array_like, shape (..., p)
        Output points.
    """
    return regions.label(_as_points(regions, y))


def successor_sets(dfa: DFA, possible, *, regions=None, states=None) -> np.ndarray:
    """DFA successor sets from possible letters.

    Parameters
    ----------
    dfa : DFA
    possible : bool array, shape (N, 2**n_atoms) (or (..., 2**n_atoms))
        Output of :func:`possible_letters` with the same atom order as the DFA.
    regions : RegionSet, optional
        When given, ``dfa.atoms == regions.atoms`` is checked (:func:`check_same_atoms`).
    states : array_like of int, optional
        Fill only the rows ``q`` of these states (the others stay empty); default all.

    Returns
    -------
    numpy.ndarray of bool, shape (n_states, N, n_states)
        ``[q, n, q']`` is True iff ``q'`` is ``tau(q, a)`` for a possible letter ``a`` of
        point ``n``, i.e. ``q' in Q+_eps(q, y_n)``.
    """
    if regions is not None:
        check_same_atoms(dfa, regions)
    possible = np.asarray(possible)
    if possible.dtype != bool:
        raise SpecificationError(f"possible letters must be a bool array, got dtype {possible.dtype}")
    if possible.ndim == 0 or possible.shape[-1] != dfa.n_letters:
        raise ShapeError(
            f"possible letters must have last dimension 2**n_atoms = {dfa.n_letters} for the "
            f"DFA's atoms {list(dfa.atoms)}, got shape {possible.shape}"
        )
    batch = possible.shape[:-1]
    result = np.zeros((dfa.n_states,) + batch + (dfa.n_states,), dtype=bool)
    for qi in range(dfa.n_states) if states is None else np.unique(np.asarray(states, dtype=np.int64)):
        row = dfa.table[qi]
        for target in np.unique(row):
            letters_to_target = row == target
            result[qi, ..., target] = possible[..., letters_to_target].any(axis=-1)
    return result


def successor_sets_at(dfa: DFA, regions, y, eps) -> np.ndarray:
    """:func:`successor_sets` of :func:`possible_letters`, checking the atoms agree.

    Parameters
    ----------
    dfa : DFA
        Built over ``regions.atoms``.
    regions : RegionSet
    y : array_like, shape (N, p)
        Output points.
    eps : float or array_like broadcastable to (N,), or BoxMargin
        Ball radius (>= 0), or an error box (:class:`~stochsynth.model.BoxMargin`).
    """
    check_same_atoms(dfa, regions)
    return successor_sets(dfa, possible_letters(regions, y, eps))

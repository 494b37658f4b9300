"""Controller files: the arrays of one file by name, and the DFA-state rows left out and restored."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from ..errors import ControllerFileError

__all__: list[str] = []  # the writer and reader of the controller-file modules


class _Writer:
    """The arrays a file will hold, by member name."""

    def __init__(self):
        self.arrays: dict[str, np.ndarray] = {}

    def put(self, name: str, value) -> None:
        self.arrays[name] = np.ascontiguousarray(value)


def _row_view(arr: np.ndarray, q_axis: int, timed: bool) -> np.ndarray:
    """``arr`` with its DFA-state axis first, or (``timed``) its (time, state) pairs as one axis."""
    if not timed:
        return np.moveaxis(arr, q_axis, 0)
    moved = np.moveaxis(arr, q_axis, 1)  # (T, Q, ...)
    return moved.reshape((moved.shape[0] * moved.shape[1],) + moved.shape[2:])


def _put_rows(w: _Writer, name: str, arr: np.ndarray, default: np.ndarray, q_axis: int, timed: bool = False) -> None:
    """``arr`` with the rows of the DFA-state axis ``q_axis`` (per time step when ``timed``) that
    equal ``default`` left out."""
    rows = _row_view(arr, q_axis, timed)
    base = _row_view(np.broadcast_to(default, arr.shape), q_axis, timed)
    keep = np.array([not np.array_equal(rows[k], base[k]) for k in range(rows.shape[0])], dtype=bool)
    w.put(f"{name}/rows", np.flatnonzero(keep).astype(np.int64))
    w.put(f"{name}/data", rows[keep])
    w.put(f"{name}/shape", np.asarray(arr.shape, dtype=np.int64))


#: The dtypes the data of rows may have (array kinds), and how a message names them: values are
#: written as float64, decisions as integers.
_DATA_KINDS = {"float": ("f", "a floating-point dtype (float64)"), "int": ("iu", "an integer dtype")}


class _Reader:
    """The arrays of a file read back; a missing or malformed one is refused in one line."""

    def __init__(self, path: Path, arrays: dict[str, np.ndarray]):
        self.path, self.arrays = path, arrays

    def get(self, name: str) -> np.ndarray:
        try:
            return self.arrays[name]
        except KeyError:
            raise ControllerFileError(f"{self.path}: damaged controller file: member {name!r} is missing") from None

    def maybe(self, name: str) -> np.ndarray | None:
        return self.arrays.get(name)

    def shape(self, name: str) -> tuple[int, ...]:
        raw = self.get(f"{name}/shape")
        if raw.ndim != 1 or raw.dtype.kind not in "iu" or np.any(raw < 0):
            raise ControllerFileError(f"{self.path}: damaged controller file: {name!r} has a bad shape")
        return tuple(int(s) for s in raw)

    def data(self, name: str, kind: Literal["float", "int"]) -> np.ndarray:
        """The member ``{name}/data``, refused in one line naming it unless its dtype is of ``kind``
        (``"float"`` or ``"int"``)."""
        data = self.get(f"{name}/data")
        kinds, expected = _DATA_KINDS[kind]
        if data.dtype.kind not in kinds:
            raise ControllerFileError(f"{self.path}: damaged controller file: member '{name}/data' has dtype "
                                      f"{data.dtype}, expected {expected}")
        return data

    def rows(self, name: str, default: np.ndarray, q_axis: int, timed: bool = False, *,
             kind: Literal["float", "int"]) -> np.ndarray:
        """The array ``name`` with its left-out rows restored to ``default`` (:func:`_put_rows`);
        its data must be of ``kind`` (:meth:`data`)."""
        shape = self.shape(name)
        data = self.data(name, kind)
        index = self.get(f"{name}/rows")
        count = shape[q_axis] * (shape[0] if timed else 1)
        row_shape = tuple(s for k, s in enumerate(shape) if k != q_axis and not (timed and k == 0))
        if (index.ndim != 1 or index.dtype.kind not in "iu" or np.any(index < 0) or np.any(index >= count)
                or np.unique(index).size != index.size or data.shape != (index.size,) + row_shape):
            raise ControllerFileError(f"{self.path}: damaged controller file: {name!r} has rows that do not fit")
        full = np.empty(shape, dtype=data.dtype)
        np.copyto(full, np.broadcast_to(default, shape))
        if timed:  # row k is (time k // Q, state k % Q)
            n_q = shape[q_axis]
            np.moveaxis(full, q_axis, 1)[index // n_q, index % n_q] = data
        else:
            np.moveaxis(full, q_axis, 0)[index] = data
        full.setflags(write=False)
        return full

"""Linear stochastic systems ``x+ = A x + B u + c + Bw w``, ``y = C x``, ``w ~ N(0, I)``.

The paper's model eq:model_MLLTI, with an optional affine term ``c`` (``offset``; the BAS
benchmark has one).  State and input spaces are axis-aligned boxes.
All data types are immutable: arrays are copied at construction and made read-only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._validation import as_matrix, as_vector, readonly_array
from ..errors import InvalidValueError, ShapeError

__all__ = ["AdditiveGaussianNoise", "Box", "LinearStochasticSystem"]


@dataclass(frozen=True, eq=False)
class Box:
    """An axis-aligned box ``{x : lower <= x <= upper}``.

    Parameters
    ----------
    lower, upper : array_like, shape (d,)
        Corner coordinates; ``lower <= upper`` entrywise.
    name : str, optional
        Used in error messages (``"states"``, ``"inputs"``).
    """

    lower: np.ndarray
    upper: np.ndarray
    name: str = field(default="box", compare=False)

    def __post_init__(self):
        lower = as_vector(f"{self.name}.lower", self.lower)
        upper = as_vector(f"{self.name}.upper", self.upper)
        if lower.shape != upper.shape:
            raise ShapeError(
                f"{self.name}: lower has dimension {lower.shape[0]} but upper has "
                f"dimension {upper.shape[0]}"
            )
        bad = np.flatnonzero(lower > upper)
        if bad.size:
            i = int(bad[0])
            raise InvalidValueError(
                f"{self.name}: lower[{i}] = {lower[i]} is greater than upper[{i}] = {upper[i]}"
            )
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    @property
    def dim(self) -> int:
        """Dimension d."""
        return int(self.lower.shape[0])

    @property
    def width(self) -> np.ndarray:
        """``upper - lower``."""
        return self.upper - self.lower

    @property
    def center(self) -> np.ndarray:
        """``(lower + upper) / 2``."""
        return 0.5 * (self.lower + self.upper)

    def vertices(self) -> np.ndarray:
        """All ``2**d`` corners, shape ``(2**d, d)``."""
        d = self.dim
        bits = (np.arange(2**d)[:, None] >> np.arange(d)) & 1
        return np.where(bits == 1, self.upper, self.lower)

    def contains(self, points, *, margin=0.0) -> np.ndarray:
        """Whether each point (last axis = coordinates) lies in the box shrunk by ``margin``.

        Parameters
        ----------
        points : array_like, shape (..., d)
        margin : float or array_like, shape (d,)
            Shrinks every face inwards (a negative margin enlarges the box).

        Returns
        -------
        ndarray of bool, shape (...)
        """
        p = np.asarray(points, dtype=float)
        if p.shape[-1] != self.dim:
            raise ShapeError(
                f"points for {self.name} must have last dimension {self.dim}, got shape {p.shape}"
            )
        if isinstance(margin, float) and margin == 0.0:
            return np.logical_and.reduce((p >= self.lower) & (p <= self.upper), axis=-1)
        return np.logical_and.reduce((p >= self.lower + margin) & (p <= self.upper - margin), axis=-1)

    def sub_box_of(self, other: Box) -> bool:
        """Whether this box lies inside ``other`` (faces may touch).

        Parameters
        ----------
        other : Box
        """
        return bool(np.all(self.lower >= other.lower) and np.all(self.upper <= other.upper))

    def __eq__(self, other):
        return (
            isinstance(other, Box)
            and np.array_equal(self.lower, other.lower)
            and np.array_equal(self.upper, other.upper)
        )

    def __hash__(self):
        return hash((self.lower.tobytes(), self.upper.tobytes()))

    def __repr__(self):
        return f"Box(lower={self.lower.tolist()}, upper={self.upper.tolist()})"

    @classmethod
    def coerce(cls, value, *, name: str = "box", dim: int | None = None) -> Box:
        """A Box from a Box, a dict with ``lower``/``upper`` or a pair ``(lower, upper)``.

        Parameters
        ----------
        value : Box, dict or (lower, upper)
        name : str
            The name the errors give the value.
        dim : int, optional
            The dimension it must have.

        Raises
        ------
        ShapeError
            Another kind of value, or another dimension.
        """
        if isinstance(value, Box):
            box = cls(value.lower, value.upper, name=name)
        elif isinstance(value, dict):
            try:
                box = cls(value["lower"], value["upper"], name=name)
            except KeyError as exc:
                raise ShapeError(f"{name} must have keys 'lower' and 'upper'") from exc
        else:
            try:
                lower, upper = value
            except (TypeError, ValueError) as exc:
                raise ShapeError(
                    f"{name} must be a Box, a dict with lower/upper or a pair (lower, upper), got {value!r}"
                ) from exc
            box = cls(lower, upper, name=name)
        if dim is not None and box.dim != dim:
            raise ShapeError(f"{name} must have dimension {dim}, got dimension {box.dim}")
        return box


def _noise_matrix_from_covariance(cov: np.ndarray) -> np.ndarray:
    """A factor ``Bw`` with ``Bw Bw^T = cov`` (Cholesky, or eigen-factor when singular)."""
    if not np.allclose(cov, cov.T, rtol=1e-10, atol=1e-12):
        raise InvalidValueError("noise_cov must be symmetric, got an asymmetric matrix")
    eigvals, eigvecs = np.linalg.eigh(cov)
    tol = 1e-12 * max(1.0, float(np.max(np.abs(eigvals))))
    if eigvals.min() < -tol:
        raise InvalidValueError(
            f"noise_cov must be positive semi-definite, its smallest eigenvalue is {eigvals.min():.3g}"
        )
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        keep = eigvals > tol
        return eigvecs[:, keep] * np.sqrt(eigvals[keep])


class AdditiveGaussianNoise:
    """What every system ``x+ = mean_next(x, u) + Bw w``, ``y = C x`` shares (the subclass gives
    ``Bw``, ``C`` and :meth:`mean_next`)."""

    Bw: np.ndarray
    C: np.ndarray

    def mean_next(self, x, u) -> np.ndarray:
        """The mean of the successor.

        Parameters
        ----------
        x : array_like, shape (..., n)
        u : array_like, shape (..., m)
        """
        raise NotImplementedError

    @property
    def nw(self) -> int:
        """Noise dimension."""
        return int(self.Bw.shape[1])

    @property
    def p(self) -> int:
        """Output dimension."""
        return int(self.C.shape[0])

    @property
    def noise_cov(self) -> np.ndarray:
        """Covariance ``Bw Bw^T`` of the additive noise."""
        return self.Bw @ self.Bw.T

    def step(self, x, u, w) -> np.ndarray:
        """``mean_next(x, u) + Bw w`` for batches.

        Parameters
        ----------
        x : array_like, shape (..., n)
        u : array_like, shape (..., m)
        w : array_like, shape (..., nw)
            Standard normal noise.
        """
        return self.mean_next(x, u) + np.asarray(w, float) @ self.Bw.T

    def output(self, x) -> np.ndarray:
        """``C x`` for batches.

        Parameters
        ----------
        x : array_like, shape (..., n)
        """
        return np.asarray(x, float) @ self.C.T


@dataclass(frozen=True, eq=False, init=False)
class LinearStochasticSystem(AdditiveGaussianNoise):
    """``x+ = A x + B u + c + Bw w``, ``y = C x`` with ``w ~ N(0, I)`` i.i.d. (eq:model_MLLTI).

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    Bw : array_like, shape (n, nw), optional
        Noise input matrix.  Give either ``Bw`` or ``noise_cov``.
    C : array_like, shape (p, n), optional
        Output matrix; identity by default.
    noise_cov : array_like, shape (n, n), optional
        Covariance of the additive noise ``Bw w``; converted to ``Bw`` by Cholesky.
    states, inputs : Box or dict or (lower, upper)
        State space X and input space U.
    offset : array_like, shape (n,), optional
        Affine term ``c`` of the dynamics (zero by default).  It enters every mean
        ``A x + B u + c`` (kernels, controller, nominal paths, simulation); the LMIs of
        Lemma A.1 act on differences of states and do not see it.

    Raises
    ------
    ShapeError, InvalidValueError
        With the matrix's name and the expected and actual shapes.
    """

    A: np.ndarray
    B: np.ndarray
    Bw: np.ndarray
    C: np.ndarray
    states: Box
    inputs: Box
    offset: np.ndarray

    def __init__(self, A, B, Bw=None, *, C=None, noise_cov=None, states, inputs, offset=None):
        A = as_matrix("A", A)
        if A.shape[0] != A.shape[1]:
            raise ShapeError(f"A must be square, got shape {A.shape}")
        n = A.shape[0]
        B = as_matrix("B", B, (n, None))
        if (Bw is None) == (noise_cov is None):
            raise InvalidValueError("give exactly one of Bw and noise_cov")
        if Bw is not None:
            Bw = as_matrix("Bw", Bw, (n, None))
        else:
            cov = as_matrix("noise_cov", noise_cov, (n, n))
            Bw = readonly_array(_noise_matrix_from_covariance(cov))
        C = readonly_array(np.eye(n)) if C is None else as_matrix("C", C, (None, n))
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "Bw", Bw)
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "states", Box.coerce(states, name="states", dim=n))
        object.__setattr__(self, "inputs", Box.coerce(inputs, name="inputs", dim=B.shape[1]))
        c = np.zeros(n) if offset is None else as_vector("offset", offset, n)
        object.__setattr__(self, "offset", readonly_array(c))

    @property
    def n(self) -> int:
        """State dimension."""
        return int(self.A.shape[0])

    @property
    def m(self) -> int:
        """Input dimension."""
        return int(self.B.shape[1])

    @property
    def has_offset(self) -> bool:
        """Whether the affine term ``c`` is nonzero."""
        return bool(np.any(self.offset))

    def mean_next(self, x, u) -> np.ndarray:
        """``A x + B u + c`` for batches (last axis = coordinates).

        Parameters
        ----------
        x : array_like, shape (..., n)
        u : array_like, shape (..., m)
        """
        return np.asarray(x, float) @ self.A.T + np.asarray(u, float) @ self.B.T + self.offset

    def same_model(self, other) -> bool:
        """Whether ``other`` has the same matrices, offset, state and input boxes.

        Parameters
        ----------
        other : LinearStochasticSystem
        """
        if other is self:
            return True
        if not isinstance(other, LinearStochasticSystem):
            return False
        names = ("A", "B", "Bw", "C", "offset")
        return (all(getattr(self, k).shape == getattr(other, k).shape and np.array_equal(getattr(self, k), getattr(other, k))
                    for k in names) and self.states == other.states and self.inputs == other.inputs)

    def __repr__(self):
        return (
            f"LinearStochasticSystem(n={self.n}, m={self.m}, nw={self.nw}, p={self.p}, "
            f"states={self.states!r}, inputs={self.inputs!r})"
        )


def check_linear_system(system) -> LinearStochasticSystem:
    """``system`` itself when it is a :class:`LinearStochasticSystem`, else InvalidValueError naming its type.

    Parameters
    ----------
    system : object
    """
    if not isinstance(system, LinearStochasticSystem):
        raise InvalidValueError(f"system must be a LinearStochasticSystem, got {type(system).__name__}")
    return system

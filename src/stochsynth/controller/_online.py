"""Running a controller on a real system, one measured state at a time: ``reset``, ``step``, ``bound``.

The steps are those of the simulation protocol (``start``, ``control``, ``observe``) for a single
run, so the online controller and the Monte Carlo share one implementation.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validation import as_vector
from ..errors import InvalidValueError

if TYPE_CHECKING:
    from ..model._system import LinearStochasticSystem
    from ..spec._dfa import DFA
    from ._file import ControllerFile

__all__ = ["OnlineStepping"]


@dataclass(eq=False)
class _Run:
    state: Any
    x0: np.ndarray
    rng: np.random.Generator
    t: int = 0
    x: np.ndarray | None = None
    u: np.ndarray | None = None


class OnlineStepping(abc.ABC):
    """``reset(x0)``, then ``u = step(x)`` per measured state; ``bound(x)`` the certified bound.

    The base of the refined controllers, which supply the simulation protocol (``start``,
    ``control``, ``observe``), ``system``, ``dfa`` and ``_bound``.
    """

    system: LinearStochasticSystem
    dfa: DFA
    #: What the controller file said of itself (set by :func:`load_controller`), else ``None``.
    file: ControllerFile | None = None
    _online: _Run | None = None

    @abc.abstractmethod
    def start(self, x0, *, rng: np.random.Generator | None = None) -> Any:
        """Memory for runs starting at ``x0`` (the simulation protocol).

        Parameters
        ----------
        x0 : array_like, shape (runs, n)
        rng : numpy.random.Generator, optional
        """

    @abc.abstractmethod
    def control(self, state, idx, t: int, x) -> np.ndarray:
        """Inputs of the runs ``idx`` at time ``t`` (the simulation protocol).

        Parameters
        ----------
        state
            The memory of :meth:`start`.
        idx : ndarray of int
        t : int
        x : ndarray, shape (len(idx), n)
        """

    @abc.abstractmethod
    def observe(self, state, idx, t: int, x, u, x_next, *, rng: np.random.Generator) -> None:
        """Advance the memory after a step (the simulation protocol).

        Parameters
        ----------
        state
            The memory of :meth:`start`.
        idx : ndarray of int
        t : int
        x, u, x_next : ndarray
        rng : numpy.random.Generator
        """

    @abc.abstractmethod
    def _bound(self, x: np.ndarray) -> float:
        """The certified bound from ``x``."""

    def reset(self, x0, *, rng: np.random.Generator | None = None) -> None:
        """Start a run at the measured initial state ``x0``.

        Parameters
        ----------
        x0 : array_like, shape (n,)
        rng : numpy.random.Generator, optional
            Draws of the coupling kernel (relations with a noise shift); default a fresh one.
        """
        x = self._measured("x0", x0)
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise InvalidValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        generator = np.random.default_rng() if rng is None else rng
        self._online = _Run(state=self.start(x[None, :]), x0=x, rng=generator)

    def step(self, x) -> np.ndarray:
        """The input to apply at the measured state ``x`` (the DFA and the abstract state advance inside).

        The first call after :meth:`reset` takes ``x0`` itself.

        Parameters
        ----------
        x : array_like, shape (n,)

        Returns
        -------
        ndarray, shape (m,)

        Raises
        ------
        InvalidValueError
            Before :meth:`reset`, or a first state other than ``x0``.
        """
        run = self._online
        if run is None:
            raise InvalidValueError("call reset(x0) before step(x)")
        x = self._measured("x", x)
        idx = np.zeros(1, dtype=np.int64)
        if run.t == 0:
            if not np.array_equal(x, run.x0):
                raise InvalidValueError(f"the first step must be at the x0 given to reset ({run.x0.tolist()}), "
                                        f"got {x.tolist()}")
        else:
            assert run.x is not None and run.u is not None  # set by the previous step
            self.observe(run.state, idx, run.t - 1, run.x[None, :], run.u[None, :], x[None, :], rng=run.rng)
        u = np.asarray(self.control(run.state, idx, run.t, x[None, :]), dtype=float)[0]
        run.x, run.u, run.t = x, u, run.t + 1
        return u.copy()

    @property
    def current_dfa_state(self) -> str | None:
        """The DFA state of the online run after the last measured state (``None`` before :meth:`reset`)."""
        if self._online is None:
            return None
        return self.dfa.states[int(self._online.state.q[0])]

    @property
    def decided(self) -> bool:
        """Whether the online run's specification is decided (accepted or trapped)."""
        if self._online is None:
            return False
        q = int(self._online.state.q[0])
        return bool(self.dfa.accepting_mask[q] or self.dfa.trap_mask[q])

    def bound(self, x) -> float:
        """The certified lower bound on the satisfaction probability from the state ``x``.

        Parameters
        ----------
        x : array_like, shape (n,)
        """
        return float(self._bound(self._measured("x", x)))

    def _measured(self, name: str, x) -> np.ndarray:
        return as_vector(name, x, int(self.system.n))

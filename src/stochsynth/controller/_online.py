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
    from ..model import LinearStochasticSystem, NonlinearStochasticSystem
    from ..spec import DFA
    from ._file import ControllerFile

__all__ = ["OnlineStepping", "ProtocolRun"]


class ProtocolRun:
    """One online run through the simulation protocol (``start``, ``control``, ``observe``).

    The general path of :meth:`OnlineStepping.step`; a controller may offer a faster run of its
    own (:meth:`OnlineStepping._single_run`) with the same interface and the same inputs.

    Parameters
    ----------
    controller : OnlineStepping
    x0 : ndarray, shape (n,)
    rng : numpy.random.Generator
    """

    def __init__(self, controller: OnlineStepping, x0: np.ndarray, rng: np.random.Generator):
        self._controller = controller
        self._rng = rng
        self._idx = np.zeros(1, dtype=np.int64)
        self.state = controller.start(x0[None, :])

    @property
    def q(self) -> int:
        """The DFA state after the last measured state."""
        return int(self.state.q[0])

    def control(self, t: int, x: np.ndarray) -> np.ndarray:
        """The input ``(1, m)`` at time ``t`` in the state ``x`` ``(1, n)``."""
        return np.asarray(self._controller.control(self.state, self._idx, t, x), dtype=float)

    def observe(self, t: int, x: np.ndarray, u: np.ndarray, x_next: np.ndarray) -> None:
        """Advance the memory after the step ``x -> x_next`` under ``u`` (all ``(1, .)``)."""
        self._controller.observe(self.state, self._idx, t, x, u, x_next, rng=self._rng)


@dataclass(eq=False)
class _Run:
    run: Any
    x0: np.ndarray
    t: int = 0
    x: np.ndarray | None = None
    u: np.ndarray | None = None


class OnlineStepping(abc.ABC):
    """``reset(x0)``, then ``u = step(x)`` per measured state; ``bound(x)`` the certified bound.

    The base of the refined controllers, which supply the simulation protocol (``start``,
    ``control``, ``observe``), ``system``, ``dfa`` and ``_bound``.
    """

    system: LinearStochasticSystem | NonlinearStochasticSystem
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
        self._online = _Run(run=self._single_run(x, generator), x0=x)

    def _single_run(self, x0: np.ndarray, rng: np.random.Generator) -> Any:
        """The memory of one online run from ``x0`` (``control``, ``observe``, ``q``); overridable."""
        return ProtocolRun(self, x0, rng)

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
        x = self._measured("x", x)[None, :]
        if run.t == 0:
            if not np.array_equal(x[0], run.x0):
                raise InvalidValueError(f"the first step must be at the x0 given to reset ({run.x0.tolist()}), "
                                        f"got {x[0].tolist()}")
        else:
            assert run.x is not None and run.u is not None  # set by the previous step
            run.run.observe(run.t - 1, run.x, run.u, x)
        u = run.run.control(run.t, x)
        run.x, run.u, run.t = x, u, run.t + 1
        return u[0].copy()

    @property
    def current_dfa_state(self) -> str | None:
        """The DFA state of the online run after the last measured state (``None`` before :meth:`reset`)."""
        if self._online is None:
            return None
        return self.dfa.states[self._online.run.q]

    @property
    def decided(self) -> bool:
        """Whether the online run's specification is decided (accepted or trapped)."""
        if self._online is None:
            return False
        q = self._online.run.q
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

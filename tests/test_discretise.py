"""Models from python-control and scipy, and the exact discretisation of a continuous model with noise.

References: closed forms (scalar), numerical quadrature of Van Loan's integral, and the
zero-order hold of python-control and scipy for A and B.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import quad_vec
from scipy.linalg import expm

from stochsynth import InvalidValueError, discretise, from_state_space

BOX = dict(states=([-1, -1], [1, 1]), inputs=([-1], [1]))
A2 = np.array([[0.0, 1.0], [-2.0, -0.3]])
B2 = np.array([[0.0], [1.0]])
G2 = np.array([[0.1, 0.0], [0.2, 0.5]])
Q2 = np.array([[1.0, 0.3], [0.3, 2.0]])


def test_scalar_closed_form():
    a, b, g, q, dt = -0.7, 2.0, 0.4, 3.0, 0.25
    Ad, Bd, Qd = discretise([[a]], [[b]], [[g]], [[q]], dt)
    assert Ad[0, 0] == pytest.approx(np.exp(a * dt), rel=1e-13)
    assert Bd[0, 0] == pytest.approx((np.exp(a * dt) - 1) / a * b, rel=1e-13)
    assert Qd[0, 0] == pytest.approx(g * g * q * (np.exp(2 * a * dt) - 1) / (2 * a), rel=1e-12)


def test_noise_covariance_is_the_integral_not_a_hold():
    dt = 0.2
    _, _, Qd = discretise(A2, B2, G2, Q2, dt)
    integral, _ = quad_vec(lambda s: expm(A2 * s) @ G2 @ Q2 @ G2.T @ expm(A2.T * s), 0.0, dt, epsabs=1e-14)
    np.testing.assert_allclose(Qd, integral, rtol=1e-10, atol=1e-14)
    held = expm(A2 * dt) @ G2  # what a zero-order hold of the noise would suggest: a different covariance
    assert not np.allclose(Qd, held @ Q2 @ held.T * dt, rtol=1e-3)
    assert np.all(np.linalg.eigvalsh(Qd) > 0) and np.array_equal(Qd, Qd.T)


@pytest.mark.parametrize("A", [[[-1.0, 1.0], [0.0, -30.0]], [[-1.0, 1.0], [0.0, -60.0]], [[-200.0, 3.0], [1.0, -0.5]]])
def test_stiff_models_keep_their_accuracy(A):
    """Van Loan's exponential of a stiff A over a long step is short of digits: short steps, doubled."""
    A = np.asarray(A)
    Q = np.array([[1.0, 0.2], [0.2, 2.0]])
    _, _, Qd = discretise(A, np.zeros((2, 1)), np.eye(2), Q, 1.0)
    ref, _ = quad_vec(lambda s: expm(A * s) @ Q @ expm(A.T * s), 0.0, 1.0, epsabs=1e-15, epsrel=1e-13, limit=500)
    np.testing.assert_allclose(Qd, ref, rtol=1e-11)


def test_A_and_B_match_the_zero_order_holds_of_scipy_and_python_control():
    control = pytest.importorskip("control")
    dt = 0.1
    Ad, Bd, _ = discretise(A2, B2, G2, Q2, dt)
    ref = signal.cont2discrete((A2, B2, np.eye(2), np.zeros((2, 1))), dt, method="zoh")
    np.testing.assert_allclose(Ad, ref[0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Bd, ref[1], rtol=1e-12, atol=1e-14)
    cd = control.c2d(control.ss(A2, B2, np.eye(2), np.zeros((2, 1))), dt, method="zoh")
    np.testing.assert_allclose(Ad, cd.A, rtol=1e-12, atol=1e-14)


def test_state_space_objects_become_systems():
    control = pytest.importorskip("control")
    Ad, Bd, Qd = discretise(A2, B2, G2, Q2, 0.1)
    for model in (control.ss(Ad, Bd, [[1.0, 0.0]], 0, dt=0.1),
                  signal.StateSpace(Ad, Bd, [[1.0, 0.0]], [[0.0]], dt=0.1), control.ss(Ad, Bd, np.eye(2), 0, True)):
        s = from_state_space(model, noise_cov=Qd, **BOX)
        np.testing.assert_array_equal(s.A, Ad)
        np.testing.assert_array_equal(s.B, Bd)
        np.testing.assert_allclose(s.noise_cov, Qd, rtol=1e-12, atol=1e-15)
    with pytest.raises(InvalidValueError, match="continuous-time.*discretise") as info:
        from_state_space(control.ss(A2, B2, np.eye(2), 0), noise_cov=Qd, **BOX)
    assert "\n" not in str(info.value)
    with pytest.raises(InvalidValueError, match="continuous-time"):
        from_state_space(signal.StateSpace(A2, B2, np.eye(2), np.zeros((2, 1))), noise_cov=Qd, **BOX)
    with pytest.raises(InvalidValueError, match="feedthrough D"):
        from_state_space(control.ss(Ad, Bd, np.eye(2), [[1.0], [0.0]], dt=0.1), noise_cov=Qd, **BOX)
    with pytest.raises(InvalidValueError, match="no 'A'"):
        from_state_space(type("Model", (), {"dt": 0.1})(), noise_cov=Qd, **BOX)


def test_bad_discretisation_input_is_named():
    with pytest.raises(InvalidValueError, match="dt must be a finite step > 0"):
        discretise(A2, B2, G2, Q2, 0.0)
    with pytest.raises(Exception, match="Qc"):
        discretise(A2, B2, G2, np.eye(3), 0.1)

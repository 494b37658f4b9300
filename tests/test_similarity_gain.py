"""Interface u = uh + K (x - xh): the gain K (interface_gain) and the abstract input box.

Integrator chain n = 2 (notes/benchmarks.md): A has eigenvalue 1, noise variance 0.01 I,
U = [-1, 1]; grid width h = 0.02 with the tensor kernel gives the deviation 0.02 per axis.
"""

import math

import numpy as np
import pytest

from lemma_a1_reference import check_result
from stochsynth import InfeasiblePrecisionError, InvalidValueError, LinearStochasticSystem
from stochsynth.errors import InputMarginError
from stochsynth.model._system import Box
from stochsynth.similarity import (
    GainSearch,
    interface_gain,
    interface_input_box,
    quantify,
)
from stochsynth.similarity._interface import feedback_input_bound

CHAIN = LinearStochasticSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]],
                               noise_cov=0.01 * np.eye(2), states=([-10, -10], [10, 10]),
                               inputs=([-1.0], [1.0]))
DEV = np.array([0.02, 0.02])
EPS = 0.2
HAND_K = np.array([[-1.0, -2.0]])


def _boundary_points(D, eps, count, rng):
    """Points e with ||e||_D = eps (uniform directions in the whitened space)."""
    v = rng.standard_normal((count, D.shape[0]))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    L = np.linalg.cholesky(D)
    return eps * np.linalg.solve(L.T, v.T).T  # e^T D e = eps^2 v^T v


@pytest.fixture(scope="module")
def chain_lmi():
    return interface_gain(CHAIN, DEV, EPS, input_share=0.5)


def test_lmi_gain_beats_no_gain_and_the_hand_gain(chain_lmi):
    """Lemma A.1 with K: the computed K gives delta <= K = 0 (0.153) and <= K = [-1 -2] (0.093)."""
    K, res = chain_lmi
    assert K.shape == (1, 2)
    np.testing.assert_array_equal(res.K, K)
    without = quantify(CHAIN, DEV, EPS).delta
    hand = quantify(CHAIN, DEV, EPS, K=HAND_K).delta
    assert without == pytest.approx(0.153, abs=1e-3) and hand == pytest.approx(0.093, abs=1e-3)
    assert res.delta <= hand - 1e-3 and res.delta < without
    check_result(CHAIN, res, DEV)  # both LMIs at the returned (F, lambda, r), independently


def test_lmi_gain_respects_the_input_budget(chain_lmi):
    """|K e| <= share * half width on ||e||_D <= eps (support function, computed here)."""
    K, res = chain_lmi
    D = np.asarray(res.D)
    reach = EPS * math.sqrt((K @ np.linalg.inv(D) @ K.T).item())
    assert reach <= 0.5 * 1.0 * (1 + 1e-9)
    assert res.input_share == pytest.approx(reach, rel=1e-6)
    box = res.abstract_inputs
    e = _boundary_points(D, EPS, 4000, np.random.default_rng(1))
    for uh in (box.lower, box.upper):
        u = uh + e @ K.T
        assert np.all(u >= -1.0) and np.all(u <= 1.0)
    assert box.upper[0] == pytest.approx(1.0 - reach, abs=1e-8)  # tight, not wasteful


def test_lqr_gain_is_certified_and_not_worse_than_none():
    K, res = interface_gain(CHAIN, DEV, EPS, search=GainSearch(method="lqr"), input_share=0.5)
    assert res.delta < quantify(CHAIN, DEV, EPS).delta
    check_result(CHAIN, res, DEV)
    reach = EPS * math.sqrt((K @ np.linalg.inv(res.D) @ K.T).item())
    assert reach <= 0.5 * (1 + 1e-9)


def test_gain_for_several_layers():
    """One K for both layers; every switch certified independently; the stays beat K = 0."""
    eps = [0.3, 0.2]
    K, res = interface_gain(CHAIN, DEV, eps, input_share=0.5)
    assert res.delta.shape == (2, 2)
    check_result(CHAIN, res, DEV)
    base = quantify(CHAIN, DEV, eps)
    assert np.all(np.diag(res.delta) < np.diag(base.delta))
    reach = 0.3 * math.sqrt((K @ np.linalg.inv(res.D) @ K.T).item())  # the larger relation
    assert reach <= 0.5 * (1 + 1e-9)


def test_gain_with_optimised_D_dominates_the_output():
    """eq:LMI_D holds for the jointly optimised D; not worse than the fixed-D gain."""
    K, res = interface_gain(CHAIN, DEV, EPS, input_share=0.5, optimize_D=True)
    check_result(CHAIN, res, DEV)
    fixed = interface_gain(CHAIN, DEV, EPS, input_share=0.5)[1]
    assert res.delta <= fixed.delta + 1e-9


def test_gain_errors():
    with pytest.raises(InvalidValueError, match="method"):
        GainSearch(method="pole")
    with pytest.raises(InvalidValueError, match="input_share"):
        interface_gain(CHAIN, DEV, EPS, input_share=1.0)
    with pytest.raises(InfeasiblePrecisionError) as info:
        interface_gain(CHAIN, DEV, 0.02)  # below ||beta||_2 = 0.0283: no K helps
    err = info.value
    assert err.smallest_feasible >= 0.02 * math.sqrt(2)
    assert "smallest precision" in str(err) and f"{err.smallest_feasible:.4g}" in str(err)
    K, res = interface_gain(CHAIN, DEV, err.smallest_feasible * 1.001)
    assert res.delta < 1


# ------------------------------------------------------------------ interface_input_box
def test_input_box_is_the_support_function():
    """|K e| <= eps sqrt(K D^-1 K^T) on ||e||_D <= eps: D = I, K = [-1 -2] gives 0.2 sqrt(5)."""
    box = interface_input_box(CHAIN.inputs, HAND_K, np.eye(2), EPS)
    reach = EPS * math.sqrt(5.0)
    assert box.upper[0] <= 1.0 - reach and box.lower[0] >= -1.0 + reach  # rounded inwards
    assert box.upper[0] == pytest.approx(1.0 - reach, abs=1e-8)
    assert feedback_input_bound(HAND_K, np.eye(2), EPS)[0] >= reach
    D = np.array([[2.0, 0.5], [0.5, 1.0]])
    e = _boundary_points(D, EPS, 20000, np.random.default_rng(0))
    sampled = float(np.max(np.abs(e @ HAND_K.T)))
    bound = feedback_input_bound(HAND_K, D, EPS)[0]
    assert sampled <= bound <= sampled * 1.001


def test_input_box_per_axis_and_share():
    inputs = Box([-1.0, 0.0], [1.0, 4.0])
    K = np.array([[0.5, 0.0], [0.0, -1.0]])
    box = interface_input_box(inputs, K, np.eye(2), 0.5)
    np.testing.assert_allclose(box.lower, [-0.75, 0.5], atol=1e-8)
    np.testing.assert_allclose(box.upper, [0.75, 3.5], atol=1e-8)
    shared = interface_input_box(inputs, K, np.eye(2), 0.5, input_share=0.3)
    np.testing.assert_allclose(shared.lower, [-0.7, 0.6], atol=1e-12)
    with pytest.raises(InvalidValueError, match="input axis 0"):
        interface_input_box(inputs, K, np.eye(2), 0.5, input_share=0.2)


def test_input_box_empty_names_the_margin():
    with pytest.raises(InvalidValueError, match="K leaves no input margin.*half-width"):
        interface_input_box(CHAIN.inputs, 10 * HAND_K, np.eye(2), EPS)
    with pytest.raises(InvalidValueError, match="K leaves no input margin"):
        quantify(CHAIN, DEV, EPS, K=10 * HAND_K)


def test_no_input_margin_has_its_own_error_class_and_a_share_that_is_too_small_not():
    with pytest.raises(InputMarginError):
        quantify(CHAIN, DEV, EPS, K=10 * HAND_K)
    with pytest.raises(InvalidValueError) as info:
        interface_input_box(Box([-1.0, 0.0], [1.0, 4.0]), np.array([[0.5, 0.0], [0.0, 0.5]]), np.eye(2), 0.5,
                            input_share=0.2)
    assert not isinstance(info.value, InputMarginError)


def test_quantify_uses_the_same_box():
    res = quantify(CHAIN, DEV, [0.3, 0.2], K=HAND_K)
    assert res.abstract_inputs == interface_input_box(CHAIN.inputs, HAND_K, res.D, 0.3)
    assert res.input_share == pytest.approx(0.3 * math.sqrt(5.0), rel=1e-6)

"""The option objects of the LMI functions (issue 24): ``LmiSettings`` (solvers, margin, infeasible
switches) and ``GainSearch`` (interface_gain's method and LQR weights).

Each is checked when it is made (one-line messages naming the field); the functions called with
them give the numbers the old keywords gave, recorded before the keywords moved (``solver=``,
``margin=``, ``infeasible_switch=``, ``method=``, ``lqr_weights=``).
"""

import math

import numpy as np
import pytest

import stochsynth
from stochsynth import InvalidValueError, LinearStochasticSystem, _options
from stochsynth.similarity import (
    GainSearch,
    LmiSettings,
    interface_gain,
    optimize_weighting,
    precision_for_delta,
    quantify,
    smallest_feasible_precision,
)

I2 = np.eye(2)
X = {"lower": [-5, -5], "upper": [5, 5]}
U = {"lower": [-1, -1], "upper": [1, 1]}
DEV = np.full(2, 10 / 283)
CAR_PARK = LinearStochasticSystem(0.9 * I2, 0.5 * I2, math.sqrt(0.5) * I2, states=X, inputs=U)
ONE_OUTPUT = LinearStochasticSystem(0.9 * I2, 0.5 * I2, math.sqrt(0.5) * I2, C=[[1.0, 0.0]], states=X, inputs=U)
ONE_NOISE = LinearStochasticSystem(0.9 * I2, 0.5 * I2, np.array([[1.0], [0.0]]), states=X, inputs=U)
CHAIN = LinearStochasticSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], noise_cov=0.01 * I2,
                               states=([-10, -10], [10, 10]), inputs=([-1.0], [1.0]))
CHAIN_DEV = np.array([0.02, 0.02])


# ------------------------------------------------------------------ checked when made
@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(solver=3), "solver must be a solver name or a non-empty sequence of them, got 3"),
        (dict(solver=[]), "solver must be a solver name or a non-empty sequence of them, got []"),
        (dict(solver=["CLARABEL", 1]), "solver must be a solver name"),
        (dict(margin=-1e-7), "margin must be a finite number >= 0, got -1e-07"),
        (dict(margin=math.nan), "margin must be a finite number >= 0, got nan"),
        (dict(margin=math.inf), "margin must be a finite number >= 0, got inf"),
        (dict(margin="1e-7"), "margin must be a finite number >= 0, got '1e-7'"),
        (dict(margin=True), "margin must be a finite number >= 0, got True"),
        (dict(infeasible_switch="two"), "infeasible_switch must be 'raise' or 'one', got 'two'"),
    ],
)
def test_lmi_settings_refuse_a_bad_field_in_one_line(kwargs, message):
    with pytest.raises(InvalidValueError) as info:
        LmiSettings(**kwargs)
    assert str(info.value).startswith(message) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(method="pole"), "method must be 'lmi' or 'lqr', got 'pole'"),
        (dict(lqr_weights=[]), "lqr_weights must be numbers > 0, got []"),
        (dict(lqr_weights=[1.0, -1.0]), "lqr_weights must be numbers > 0, got [1.0, -1.0]"),
        (dict(method="lqr", lqr_weights=[0.0]), "lqr_weights must be numbers > 0, got [0.0]"),
        (dict(lqr_weights=[math.nan]), "lqr_weights must be numbers > 0, got [nan]"),
        (dict(lqr_weights=["heavy"]), "lqr_weights must be numbers > 0, got ['heavy']"),
        (dict(lqr_weights=1.0), "lqr_weights must be numbers > 0, got 1.0"),
    ],
)
def test_gain_search_refuses_a_bad_field_in_one_line(kwargs, message):
    with pytest.raises(InvalidValueError) as info:
        GainSearch(**kwargs)
    assert str(info.value) == message


def test_the_objects_keep_normalised_values_and_the_project_defaults():
    assert LmiSettings() == LmiSettings(None, _options.DEFAULT_LMI_MARGIN, _options.DEFAULT_INFEASIBLE_SWITCH)
    assert LmiSettings(solver=["clarabel", "SCS"]).solver == ("clarabel", "SCS")
    assert LmiSettings(solver="SCS").solver == "SCS"
    zero = LmiSettings(margin=0)
    assert zero.margin == 0.0 and isinstance(zero.margin, float)
    assert GainSearch() == GainSearch(_options.DEFAULT_GAIN_METHOD, _options.DEFAULT_LQR_WEIGHTS)
    assert GainSearch(lqr_weights=np.array([1, 2])).lqr_weights == (1.0, 2.0)
    assert len({LmiSettings(solver=["SCS"]), LmiSettings(solver=("SCS",))}) == 1  # frozen, hashable
    with pytest.raises(AttributeError):
        LmiSettings().margin = 1.0
    assert stochsynth.LmiSettings is LmiSettings


def test_the_functions_refuse_what_is_not_the_object_and_the_old_keywords():
    with pytest.raises(InvalidValueError, match="^lmi must be an LmiSettings, got 'CLARABEL'$"):
        quantify(CAR_PARK, DEV, 0.3, lmi="CLARABEL")
    with pytest.raises(InvalidValueError, match="^search must be a GainSearch, got 'lqr'$"):
        interface_gain(CHAIN, CHAIN_DEV, 0.2, search="lqr")
    with pytest.raises(InvalidValueError, match="^lmi must be an LmiSettings"):
        smallest_feasible_precision(CAR_PARK, DEV, lmi={"margin": 1e-6})
    with pytest.raises(TypeError):
        quantify(CAR_PARK, DEV, 0.3, margin=1e-6)
    with pytest.raises(InvalidValueError, match="solver 'NOPE' is not installed"):
        quantify(CAR_PARK, DEV, 0.3, lmi=LmiSettings(solver="NOPE"))


# ------------------------------------------------------------------ the numbers of the old keywords
def test_quantify_with_the_settings_gives_the_recorded_numbers():
    """Recorded with ``margin=1e-6``, ``solver=["clarabel", "SCS"]`` and ``infeasible_switch="one"``."""
    res = quantify(CAR_PARK, DEV, 0.3, lmi=LmiSettings(margin=1e-6))
    assert res.delta == 0.011267994649636251
    res = quantify(CAR_PARK, DEV, 0.3, lmi=LmiSettings(solver=["clarabel", "SCS"]))
    assert res.delta == 0.011267766175886594 and res.solver == (("CLARABEL",),)
    res = quantify(ONE_NOISE, [0.01, 0.01], [0.5, 0.2], lmi=LmiSettings(infeasible_switch="one"))
    assert res.delta.tolist() == [[0.0, 1.0], [0.0, 0.0]]
    assert res.solver == (("CLARABEL", ""), ("CLARABEL", "CLARABEL"))


def test_interface_gain_with_the_search_gives_the_recorded_gains():
    """Recorded with ``method="lqr", lqr_weights=[0.1, 1.0, 10.0]`` and with the defaults."""
    K, res = interface_gain(CHAIN, CHAIN_DEV, 0.2, search=GainSearch(method="lqr", lqr_weights=[0.1, 1.0, 10.0]))
    assert K.tolist() == [[-0.9170745631140975, -1.635596185046635]]
    assert res.delta == 0.09241772621484427 and res.D_source == "C^T C"
    K, res = interface_gain(CHAIN, CHAIN_DEV, 0.2)
    assert K.tolist() == [[-0.6728155505519059, -2.407759598496861]]
    assert res.delta == 0.0877596062027127


def test_the_single_layer_and_weighting_functions_with_the_settings_give_the_recorded_numbers():
    """Recorded with ``margin=1e-6`` (precision_for_delta, optimize_weighting) and ``solver="CLARABEL"``."""
    assert precision_for_delta(CAR_PARK, DEV, 0.05, lmi=LmiSettings(margin=1e-6)) == 0.04997526074624895
    assert smallest_feasible_precision(CAR_PARK, DEV, lmi=LmiSettings(solver="CLARABEL")) == 0.049972591942272576
    D = optimize_weighting(ONE_OUTPUT, DEV, [0.5, 0.3], lam_grid=(0.2, 0.6), rounds=2,
                           lmi=LmiSettings(solver="CLARABEL", margin=1e-6))
    assert D.tolist() == [[1.0000043477866087, 5.73777195557332e-14], [5.73777195557332e-14, 0.969885883242908]]

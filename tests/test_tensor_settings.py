"""The tensor kernel's option object (issue 25): ``TensorSettings`` carries its sub-lattice and
its convolution, checked when it is made.
"""

import numpy as np
import pytest

import stochsynth as ss
from stochsynth.abstraction import Grid, InputGrid, TensorSettings, build_abstraction
from stochsynth.errors import InvalidValueError
from stochsynth.model import LinearStochasticSystem
from stochsynth.workflow import load_case
from stochsynth.workflow._run import _build_abstraction
from support import car_park_toml


def _coupled():
    """A coupled A and diagonal noise: the tensor kernel's separable blur and gather cache loop over the inputs."""
    system = LinearStochasticSystem([[1.0, 0.1], [0.0, 0.9]], 0.5 * np.eye(2), 0.3 * np.eye(2),
                                    states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
    return system, Grid(system.states, (21, 19)), InputGrid.from_box(system.inputs, 3)


# -- TensorSettings -----------------------------------------------------------------------------

@pytest.mark.parametrize("options, message", [
    ({"sublattice": 0}, "sublattice must be a positive int, got 0"),
    ({"sublattice": 1.5}, "sublattice must be a positive int, got 1.5"),
    ({"sublattice": True}, "sublattice must be a positive int, got True"),
    ({"convolution": "FFT"}, "convolution must be 'auto', 'separable' or 'fft', got 'FFT'"),
    ({"convolution": ["fft"]}, "convolution must be 'auto', 'separable' or 'fft', got ['fft']"),
])
def test_tensor_settings_refuse_bad_values_in_one_line(options, message):
    with pytest.raises(InvalidValueError) as info:
        TensorSettings(**options)
    assert str(info.value) == message and "\n" not in str(info.value)


def test_tensor_settings_are_frozen_and_keep_an_int():
    settings = TensorSettings(sublattice=np.int64(2), convolution="fft")
    assert type(settings.sublattice) is int and settings == TensorSettings(2, "fft")
    with pytest.raises(AttributeError):
        settings.sublattice = 3  # type: ignore[misc]
    assert ss.TensorSettings is TensorSettings


def test_build_abstraction_takes_only_tensor_settings_and_the_default_with_the_exact_kernel():
    system, grid, inputs = _coupled()
    with pytest.raises(InvalidValueError, match=r"^tensor must be a TensorSettings\(sublattice=\.\.\., "
                                                r"convolution=\.\.\.\), got 'fft'$"):
        build_abstraction(system, grid, inputs, tensor="fft")  # type: ignore[arg-type]
    with pytest.raises(InvalidValueError, match=r"^convolution applies to kernel='tensor' only, got "
                                                r"TensorSettings\(sublattice=1, convolution='fft'\) with kernel='exact'$"):
        build_abstraction(system, grid, inputs, kernel="exact", tensor=TensorSettings(convolution="fft"))
    ab = build_abstraction(system, grid, inputs, tensor=TensorSettings(sublattice=3, convolution="fft"))
    assert ab.sublattice == 3 and ab.transition_kernel.convolution == "fft"
    np.testing.assert_array_equal(ab.deviation, np.asarray(grid.h) / 2 + np.asarray(grid.h) / 6)


def test_the_case_file_sublattice_becomes_the_tensor_settings(tmp_path):
    path = tmp_path / "car.toml"
    path.write_text(car_park_toml(name="car-sub", x0=[-4, 4], grid='cells = [20, 20]\ninputs = [3, 3]\n'
                                                                  'kernel = "tensor"\nsublattice = 2'))
    case = load_case(path)
    assert case.grid.tensor_settings() == TensorSettings(sublattice=2)
    ab = _build_abstraction(case)
    assert ab.sublattice == 2 and ab.transition_kernel.k == 2
    np.testing.assert_array_equal(ab.deviation, 0.75 * np.asarray(ab.grid.h))


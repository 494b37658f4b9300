"""The shared validation helper: integers (``as_int``)."""

import numpy as np
import pytest

from stochsynth._validation import as_int
from stochsynth.errors import InvalidValueError


def test_as_int_accepts_python_and_numpy_integers():
    assert as_int("n", 3, minimum=1) == 3
    value = as_int("n", np.int32(4), minimum=0)
    assert value == 4 and type(value) is int


@pytest.mark.parametrize("bad", [True, 2.0, "3", None])
def test_as_int_rejects_non_integers_with_the_name(bad):
    with pytest.raises(InvalidValueError, match=r"^steps must be a positive int, got "):
        as_int("steps", bad, minimum=1)


def test_as_int_messages_name_the_bound():
    with pytest.raises(InvalidValueError, match=r"^horizon must be an int >= 0, got -1$"):
        as_int("horizon", -1, minimum=0)
    with pytest.raises(InvalidValueError, match=r"^k must be an even number, got 3$"):
        as_int("k", 3, minimum=4, expected="an even number")


def test_the_integer_arguments_of_threads_and_exports_keep_their_messages():
    from stochsynth._threads import get_threads, set_threads
    from stochsynth.export._limits import check_chunk_cells

    before = get_threads()
    for bad in (0, True, 1.5):
        with pytest.raises(InvalidValueError, match=rf"^threads must be an integer >= 1, got {bad!r}$"):
            set_threads(bad)
    assert get_threads() == before
    assert check_chunk_cells(np.int64(7)) == 7 and check_chunk_cells(None) is None
    with pytest.raises(InvalidValueError, match=r"^chunk_cells must be a positive int, got -2$"):
        check_chunk_cells(-2)

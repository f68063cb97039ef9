"""The argument checks every module uses: what they accept, what they refuse, and the one line they say."""

import numpy as np
import pytest

from sb3_rmarl.common.validation import (
    check_bool,
    check_integer,
    check_number,
    check_probability,
    describe,
    is_integer,
    is_number,
    require,
)


def test_bools_are_not_numbers_but_numpy_scalars_are():
    assert [is_integer(v) for v in (3, np.int64(3), True, np.bool_(True), 3.0, "3")] == [1, 1, 0, 0, 0, 0]
    assert [is_number(v) for v in (3, 2.5, np.float32(2.5), np.int8(1), False, None, "2.5")] == [1, 1, 1, 1, 0, 0, 0]


def test_checks_return_plain_python_values():
    assert check_integer("n", np.int64(4), 1) == 4 and type(check_integer("n", np.int64(4), 1)) is int
    assert check_number("lr", np.float32(0.5), positive=True) == 0.5
    assert check_probability("p", 1) == 1.0 and check_bool("flag", False) is False


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: check_integer("gda_steps", 0, 1), "gda_steps must be an integer >= 1, got 0"),
        (lambda: check_integer("n_workers", True), "n_workers must be an integer, got True"),
        (lambda: check_integer("steps", 2.0, 1), "steps must be an integer >= 1, got 2.0"),
        (lambda: check_number("radius", -0.5, minimum=0), "radius must be a number >= 0, got -0.5"),
        (lambda: check_number("radius", float("nan"), minimum=0), "radius must be a number >= 0, got nan"),
        (lambda: check_number("lr", 0.0, positive=True), "lr must be a positive number, got 0.0"),
        (lambda: check_number("lr", "fast", positive=True), "lr must be a positive number, got 'fast'"),
        (lambda: check_number("x", None), "x must be a number, got None"),
        (lambda: check_probability("p", 1.5), r"p must be a probability in \[0, 1\], got 1.5"),
        (lambda: check_bool("flag", 1), "flag must be True or False, got 1"),
        (lambda: require(False, "gamma", "a number in [0, 1)", np.ones((4, 4))), r"got <ndarray of shape \(4, 4\)>$"),
    ],
)
def test_each_refusal_is_one_line_naming_the_argument(call, message):
    with pytest.raises(ValueError, match=message) as error:
        call()
    assert "\n" not in str(error.value)


def test_describe_keeps_short_inputs_and_summarises_long_ones():
    assert describe("abc") == "'abc'" and describe(0.5) == "0.5"
    assert describe(list(range(40))) == "<list>"
    assert describe(np.zeros((2, 3))) == "<ndarray of shape (2, 3)>"

"""The shared argument checks: numpy integers count as ints, bools and fractions do not."""

import numpy as np
import pytest

from envs.checks import non_negative_int, positive_int, positive_number


def test_integers_of_any_kind_pass_and_come_back_as_int():
    assert positive_int("n", np.int64(3)) == 3 and type(positive_int("n", np.int64(3))) is int
    assert non_negative_int("seed", 0) == 0
    assert positive_number("eps", np.float32(0.5)) == 0.5 and positive_number("eps", 2) == 2.0


@pytest.mark.parametrize("check, value, message", [
    (positive_int, 0, "n must be a positive int, got 0"),
    (positive_int, True, "n must be a positive int, got True"),
    (positive_int, 2.0, "n must be a positive int, got 2.0"),
    (non_negative_int, -1, "n must be a non-negative int, got -1"),
    (positive_number, 0.0, "n must be a number > 0, got 0.0"),
    (positive_number, float("nan"), "n must be a number > 0, got nan"),
    (positive_number, "1e-3", "n must be a number > 0, got '1e-3'"),
])
def test_bad_values_are_named_in_the_error(check, value, message):
    with pytest.raises(ValueError, match=message):
        check("n", value)

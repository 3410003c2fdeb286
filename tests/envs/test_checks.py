"""The shared argument checks: numpy integers count as ints, bools and fractions do not; their command-line twin."""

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


def test_require_turns_a_failed_check_into_a_usage_error_with_the_same_message(capsys):
    import argparse

    from envs.checks import positive_int, require

    parser = argparse.ArgumentParser(prog="tool")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--action-chunk", type=int, default=10)
    require(parser, positive_int, parser.parse_args(["--workers", "2"]), "--workers", "--action-chunk")
    with pytest.raises(SystemExit) as exit_info:
        require(parser, positive_int, parser.parse_args(["--action-chunk", "0"]), "--workers", "--action-chunk")
    assert exit_info.value.code == 2
    assert "--action-chunk must be a positive int, got 0" in capsys.readouterr().err

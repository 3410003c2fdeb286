"""The benchmark's argument checks, and ``require`` for the command-line tools: a ValueError (or argparse error) that
names the argument and its value."""

from __future__ import annotations

import numbers


def positive_int(name: str, value) -> int:
    """``value`` as an int if it is an integer >= 1 (bools are refused: ``True`` is not a count)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def non_negative_int(name: str, value) -> int:
    """``value`` as an int if it is an integer >= 0, e.g. a seed."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ValueError(f"{name} must be a non-negative int, got {value!r}")
    return int(value)


def positive_number(name: str, value) -> float:
    """``value`` as a float if it is a real number > 0."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not value > 0:
        raise ValueError(f"{name} must be a number > 0, got {value!r}")
    return float(value)


def require(parser, check, args, *options: str) -> None:
    """``parser.error`` (usage, exit 2) for the first of ``options`` (e.g. ``"--workers"``) whose parsed value fails
    ``check`` (one of the checks above): a command-line twin of the library's ValueError, with the same message."""
    for option in options:
        try:
            check(option, getattr(args, option.lstrip("-").replace("-", "_")))
        except ValueError as error:
            parser.error(str(error))

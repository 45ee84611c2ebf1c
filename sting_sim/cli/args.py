"""Parsing of command-line values into validated numbers (raising InputError, never a traceback)."""

import math

from planner.errors import InputError
from planner.limits import MAX_SEED


def parse_floats(text: str, count: int, what: str) -> tuple[float, ...]:
    """'1,2,3' -> (1.0, 2.0, 3.0); exactly `count` finite numbers or InputError naming `what`."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != count:
        raise InputError(f"{what} needs {count} comma-separated numbers, got {text!r}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise InputError(f"{what}: not a number in {text!r}") from None
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{what}: NaN or infinite value in {text!r}")
    return values


def finite_or_none(values):
    """Floats with NaN/inf replaced by None, for JSON (which has no infinity)."""
    return [float(v) if math.isfinite(v) else None for v in values]


def integer(text: str) -> int:
    """An argparse type: an integer, also written as '1e6' or '1000.0' (argparse reports a
    ValueError as one line, 'invalid integer value'). Range checks come after parsing."""
    try:
        return int(text)
    except ValueError:
        pass
    value = float(text)  # ValueError for text that is not a number
    if not (math.isfinite(value) and value == int(value)):
        raise ValueError(text)
    return int(value)


def check_seed(seed: int, what: str = "--seed") -> None:
    """InputError unless 0 <= seed <= MAX_SEED."""
    if not 0 <= seed <= MAX_SEED:
        raise InputError(f"{what} must lie in 0..{MAX_SEED}, got {seed}")


def path(text: str) -> str:
    """An argparse type for file and folder names: refuses an empty one ('' would mean the
    current folder); argparse reports it as 'invalid path value'."""
    if not text.strip():
        raise ValueError(text)
    return text

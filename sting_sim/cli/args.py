"""Parsing of command-line values into validated numbers (raising InputError, never a traceback)."""

import math

from planner.errors import InputError
from planner.limits import MAX_NOISE_MM, MAX_SEED, check_at_most, fmt_number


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
        raise InputError(f"{what} must lie in 0..{MAX_SEED}, got {fmt_number(seed)}")


def path(text: str) -> str:
    """An argparse type for file and folder names: refuses an empty one ('' would mean the
    current folder); argparse reports it as 'invalid path value'."""
    if not text.strip():
        raise ValueError(text)
    return text


def check_replanning(every_mm, observe_every_mm: float, sigma_mm: float, speed_mm_s: float, period_s: float) -> None:
    """InputError (naming the option) unless the replanning spacings `every_mm` [mm] are each 0
    (off) or at least the insertion of one controller period, speed x period [mm]; imaging every
    `observe_every_mm` at least that too; and the imaging noise `sigma_mm` finite, >= 0 and within
    the tracker-noise limit. Images and replans are taken only at the controller's samples, so a
    finer spacing is no finer: it only piles up images at one sample (1e-6 mm took 50 000 a
    period, without end)."""
    values = [("--replan-every", e) for e in every_mm] + [("--observe-every", observe_every_mm),
                                                          ("--target-sigma", sigma_mm)]
    for name, v in values:
        if not (math.isfinite(v) and v >= 0):
            raise InputError(f"{name} must be a finite number >= 0 mm, got {v}")
    if observe_every_mm <= 0:
        raise InputError(f"--observe-every must be > 0 mm, got {observe_every_mm}")
    check_at_most("--target-sigma", sigma_mm, MAX_NOISE_MM, "mm")
    step = speed_mm_s * period_s
    for name, v in values[:-1]:
        if 0 < v < step * (1 - 1e-9):  # (a spacing of exactly one period, speed x period, rounded)
            raise InputError(f"{name} {v:g} mm is finer than the {step:g} mm inserted in one controller period "
                             f"({speed_mm_s:g} mm/s x {period_s:g} s): images and replans are taken at most "
                             f"once a period")


IMAGING_OPTIONS = (("--observe-every", "observe_every"), ("--target-sigma", "target_sigma"),
                   ("--replan-start", "replan_start"))


def idle_imaging_options(args, replanning: bool) -> list[str]:
    """The options of on-line replanning's imaging and branching (IMAGING_OPTIONS) that `args`
    gives (not None) although no run replans on line: they would do nothing."""
    return [] if replanning else [option for option, name in IMAGING_OPTIONS if getattr(args, name, None) is not None]

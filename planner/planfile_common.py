"""What the readers of plan.json (planner.planfile) and plan3d.json (planner.planfile3d) share,
so that both refuse a bad file with the same one-line errors: typed getters that name the file
and the field (`Fields`), the schema, the candidates and the selected one, the constraints and
the weights, and the re-check of the selected path against what the plan records of it
(`check_bounds`: its exact curvature bounds within the recorded constraints, and within a
probe's limits). Neutral ground: neither reader imports the other.

Every field a follower reads is checked; fields no follower reads (units, scenario, probe,
timings_s, the sampled `path`, which is the selected candidate's polynomial sampled) are not, and
unknown fields are ignored (a later version may add some).
"""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.errors import InputError
from planner.io import check_weights, finite_float, read_json, short_repr
from planner.limits import (MAX_ANGLE_RAD, MAX_CONTROL_ERROR_MM, MAX_COORDINATE_MM, MAX_PATH_COEFFS,
                            MAX_PATH_LENGTH_MM, MAX_PLAN_CANDIDATES, MAX_PROBE_DIAMETER_MM, MAX_PROBE_KAPPA_PER_MM)
from planner.names import FEASIBLE, STATUSES

PATH_SPACING_MM = 0.5  # the selected path is written sampled every <= this
# The selected path must still be what the plan says it is (a hand edit shows here): its exact
# curvature bounds within the recorded constraints to BOUND_RTOL (the planner's verdict has no
# tolerance, and coefficients round-trip JSON exactly), its start curvature the recorded one and
# its end at the recorded target (the planner solves both to 1e-9 mm; the tracker errs by 0.5 mm).
BOUND_RTOL = 1e-9
KAPPA_TOL = 1e-9  # 1/mm
END_TOL_MM = 1e-3
END_HEADING_TOL_RAD = 1e-6


def number_or_null(v):
    """A finite number as a float, anything else (None, NaN, inf) as None: JSON has no infinity."""
    return None if v is None or not math.isfinite(v) else float(v)


@dataclass(frozen=True)
class Fields:
    """Typed getters for a plan file's fields; each error is one line naming the file and the
    field: 'PATH: malformed plan: WHERE must be WHAT, got VALUE'."""

    path: Path

    def bad(self, where: str, what: str, value) -> InputError:
        text = repr(value) if len(repr(value)) <= 40 else type(value).__name__
        return InputError(f"{self.path}: malformed plan: {where} must be {what}, got {text}")

    def number(self, value, where: str) -> float:
        try:
            return finite_float(value, where)
        except InputError:
            raise self.bad(where, "a finite number", value) from None

    def table(self, rec: dict, key: str, where: str | None = None) -> dict:
        value = rec.get(key)
        if not isinstance(value, dict):
            raise self.bad(where or f"'{key}'", "an object", value)
        return value

    def numbers(self, rec: dict, key: str, names) -> tuple[float, ...]:
        table = self.table(rec, key)
        return tuple(self.number(table.get(n), f"{key}.{n}") for n in names)

    def string(self, rec: dict, where: str) -> str:
        value = rec.get(where.split(".")[-1])
        if not isinstance(value, str):
            raise self.bad(where, "a string", value)
        return value

    def optional_str(self, rec: dict, where: str) -> str | None:
        key = where.split(".")[-1]
        if key not in rec:
            raise self.bad(where, "present (a string or null; plan again with this version)", None)
        return None if rec[key] is None else self.string(rec, where)

    def choice(self, rec: dict, key: str, options) -> str:
        value = rec.get(key)
        if value not in options:
            raise self.bad(key, f"one of {', '.join(options)}", value)
        return value

    def array(self, value, where: str, sizes: tuple[int, int] = (1, MAX_PATH_COEFFS)) -> np.ndarray:
        """A list of finite numbers whose length lies in `sizes` (lo, hi)."""
        if not isinstance(value, list) or not sizes[0] <= len(value) <= sizes[1]:
            count = f"{sizes[0]}" if sizes[0] == sizes[1] else f"{sizes[0]} to {sizes[1]}"
            raise self.bad(where, f"a list of {count} numbers", value)
        return np.array([self.number(v, where) for v in value], float)

    def coordinates(self, values, where: str):
        """Positions [mm] (already finite numbers) within MAX_COORDINATE_MM of the origin (a
        brain is 0.2 m across; 1e300 overflows the path's end error)."""
        if not all(abs(v) <= MAX_COORDINATE_MM for v in values):
            raise self.bad(where, f"within {MAX_COORDINATE_MM:g} mm of the origin", list(values))
        return values

    def angle(self, value, where: str) -> float:
        """A heading [rad] within MAX_ANGLE_RAD (beyond it sin and cos lose their precision)."""
        theta = self.number(value, where)
        if not abs(theta) <= MAX_ANGLE_RAD:
            raise self.bad(where, f"a heading within +-{MAX_ANGLE_RAD:g} rad", value)
        return theta

    def length(self, value, where: str) -> float:
        """A path length [mm] in (0, MAX_PATH_LENGTH_MM]."""
        length = self.number(value, where)
        if not 0 < length <= MAX_PATH_LENGTH_MM:
            raise self.bad(where, f"a length in (0, {MAX_PATH_LENGTH_MM:g}] mm (the path length limit)", value)
        return length

    def order(self, value, where: str) -> int | None:
        """A candidate's polynomial order: null (no path) or an integer below MAX_PATH_COEFFS."""
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                  or not 1 <= value < MAX_PATH_COEFFS):
            raise self.bad(where, f"null or an integer from 1 to {MAX_PATH_COEFFS - 1}", value)
        return value


def read_record(path: Path, schema: str) -> tuple[dict, Fields]:
    """The parsed plan file and its Fields; InputError for an unreadable or malformed file, or
    another schema."""
    rec = read_json(path, "plan")
    if not isinstance(rec, dict) or rec.get("schema") != schema:
        got = rec.get("schema") if isinstance(rec, dict) else type(rec).__name__
        raise InputError(f"{path}: not a {schema} plan (schema {short_repr(got)})")
    return rec, Fields(path)


def constraints(f: Fields, rec: dict) -> tuple[float, float, float]:
    """(kappa_max [1/mm], dkappa_max [1/mm^2], clearance_mm [mm]), positive and finite, the
    curvature no larger than any probe may have and the clearance no larger than any probe's D_c."""
    names = ("kappa_max", "dkappa_max", "clearance_mm")
    values = f.numbers(rec, "constraints", names)
    highest = (MAX_PROBE_KAPPA_PER_MM, math.inf, MAX_PROBE_DIAMETER_MM / 2 + MAX_CONTROL_ERROR_MM)
    for name, v, hi in zip(names, values, highest):
        if not 0 < v <= hi:
            raise f.bad(f"constraints.{name}", "positive" + ("" if hi == math.inf else f", at most {hi:g}"), v)
    return values


def check_target_kappa(f: Fields, kappa: float, kappa_max: float) -> None:
    """InputError unless the target's arrival curvature (its magnitude in 3-D) [1/mm] is within
    the constraints' kappa_max (replanning aims at it)."""
    if not kappa <= kappa_max:
        raise f.bad("target.kappa", f"within constraints.kappa_max {kappa_max:g} /mm", kappa)


def weights(f: Fields, rec: dict) -> tuple[float, float, float]:
    """eq. 10's (alpha, beta, gamma): finite, >= 0, summing to 1."""
    w = f.numbers(rec, "weights", ("alpha", "beta", "gamma"))
    try:
        check_weights(w)
    except InputError as exc:
        raise InputError(f"{f.path}: malformed plan: {exc}") from None
    return w


def candidates(f: Fields, rec: dict) -> list[dict]:
    """The candidates: a non-empty list of at most MAX_PLAN_CANDIDATES objects, each with a known
    status."""
    cands = rec.get("candidates")
    if not isinstance(cands, list) or not cands:
        raise InputError(f"{f.path}: malformed plan: 'candidates' must be a non-empty list")
    if len(cands) > MAX_PLAN_CANDIDATES:
        raise InputError(f"{f.path}: {len(cands)} candidates is beyond the limit of {MAX_PLAN_CANDIDATES}")
    for i, c in enumerate(cands):
        if not isinstance(c, dict) or c.get("status") not in STATUSES:
            got = c.get("status") if isinstance(c, dict) else c
            raise f.bad(f"candidates[{i}].status", f"one of {', '.join(STATUSES)}", got)
    return cands


def selected(f: Fields, rec: dict, cands: list[dict]) -> int:
    """The index of the selected candidate: an int (not a bool) in range, naming a feasible one."""
    sel = rec.get("selected")
    if sel is None:
        raise InputError(f"{f.path}: the plan has no selected path (no feasible candidate)")
    if isinstance(sel, bool) or not isinstance(sel, int) or not 0 <= sel < len(cands):
        raise InputError(f"{f.path}: malformed plan: 'selected' must be a candidate index 0..{len(cands) - 1}, "
                         f"got {short_repr(sel)}")
    if cands[sel]["status"] != FEASIBLE:
        raise InputError(f"{f.path}: malformed plan: the selected candidate #{sel} is not feasible "
                         f"(status {cands[sel]['status']!r})")
    return sel


def exact_bounds(bounds_fn, *args) -> tuple[np.ndarray, np.ndarray]:
    """bounds_fn(*args) (max |kappa|, max |dkappa/ds| per path) with overflow quiet: the
    polynomials of a hand-edited file may overflow a float, which shows as inf (or NaN), never as a
    warning on stderr; callers refuse a bound that is not finite."""
    with np.errstate(all="ignore"):
        return bounds_fn(*args)


def check_bounds(where: str, peak_kappa: float, peak_dkappa: float, kappa_max: float, dkappa_max: float,
                 whose: str) -> None:
    """InputError unless a path's exact max |kappa| [1/mm] and max |dkappa/ds| [1/mm^2] are
    within `whose` bounds (to BOUND_RTOL): "WHERE bends beyond WHOSE: max |kappa| ... > ...; plan again"."""
    for name, peak, bound, unit in (("max |kappa|", peak_kappa, kappa_max, "/mm"),
                                    ("max |dkappa/ds|", peak_dkappa, dkappa_max, "/mm^2")):
        if not peak <= bound * (1 + BOUND_RTOL):
            raise InputError(f"{where} bends beyond {whose}: {name} {peak:.6g} {unit} > {bound:g} {unit} (exact, "
                             f"from its coefficients); plan again")


def check_start_and_end(f: Fields, sel: int, kappa0, recorded_kappa0, end_error_mm: float) -> None:
    """InputError unless the selected path starts with the recorded start curvature (per
    component, [1/mm]) and ends within END_TOL_MM of the recorded target (`end_error_mm`)."""
    gap = float(np.max(np.abs(np.subtract(kappa0, recorded_kappa0))))
    if not gap <= KAPPA_TOL:
        raise InputError(f"{f.path}: the selected candidate #{sel} starts with curvature "
                         f"{np.round(kappa0, 9).tolist()} /mm, not the recorded start's "
                         f"{list(recorded_kappa0)}; plan again")
    if not end_error_mm <= END_TOL_MM:
        raise InputError(f"{f.path}: the selected candidate #{sel} ends {end_error_mm:.6g} mm from the recorded "
                         f"target (more than {END_TOL_MM:g} mm); plan again")

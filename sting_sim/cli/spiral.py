"""`sting-sim spiral`: solve cubic spirals from the command line, one or a JSON batch."""

import json
import sys
from pathlib import Path

import numpy as np

from planner.errors import InputError
from planner.io import atomic_write_bytes, check_output_file, finite_float, read_json
from planner.limits import MAX_ANGLE_RAD, MAX_BATCH_ENTRIES, MAX_COORDINATE_MM, MAX_PROBE_KAPPA_PER_MM
from planner.spiral import MESSAGES, SpiralBatch, SpiralResult, solve_cubic, solve_cubic_arrays
from sting_sim.cli.args import finite_or_none


def result_record(result: SpiralResult) -> dict:
    """The JSON record of one solve (the `--json` and `--batch` output format)."""
    max_k, max_dk = result.curvature_bounds() if result.success else (None, None)
    return _record(bool(result.success), result.message, finite_or_none(result.coeffs), result.length,
                   finite_or_none(result.residual), result.nit, max_k, max_dk)


def batch_records(batch: SpiralBatch) -> list[dict]:
    """The records of a whole batch, as result_record gives them one by one, with the curvature
    bounds found for all rows at once and the values taken out of numpy in one go."""
    ok = batch.success.tolist()
    max_k, max_dk = (b.tolist() for b in batch.curvature_bounds())
    residual = batch.residual.tolist()
    for i in np.flatnonzero(~np.isfinite(batch.residual).all(axis=1)).tolist():
        residual[i] = finite_or_none(residual[i])
    return [_record(s, MESSAGES[st], c, L, r, it, k, dk) for s, st, c, L, r, it, k, dk in zip(
        ok, batch.status.tolist(), batch.coeffs.tolist(), batch.length.tolist(), residual,
        batch.nit.tolist(), max_k, max_dk)]


def _record(success, message, coeffs, length, residual, iterations, max_k, max_dk) -> dict:
    """One record; the path's values (coeffs, length, bounds) only for a solved spiral."""
    return {
        "success": success,
        "message": message,
        "coeffs": coeffs if success else None,
        "length": length if success else None,
        "residual": residual,
        "iterations": iterations,
        "max_abs_kappa": max_k if success else None,
        "max_abs_dkappa": max_dk if success else None,
    }


def records_json(records: list) -> str:
    """A JSON list with one record per line: json's C encoder writes each line (an indented
    dump goes through its pure-Python encoder, three times slower)."""
    return "[\n" + ",\n".join(map(json.dumps, records)) + "\n]\n"


def check_scale(start, goal, where: str = "") -> None:
    """InputError unless both postures (x, y, theta, kappa) have their positions within
    MAX_COORDINATE_MM of the origin, their headings within MAX_ANGLE_RAD and their curvatures
    within MAX_PROBE_KAPPA_PER_MM (1e300 /mm overflowed the solver, with warnings)."""
    if max(abs(v) for v in (*start[:2], *goal[:2])) > MAX_COORDINATE_MM:
        raise InputError(f"{where}positions must lie within {MAX_COORDINATE_MM:g} mm of the origin (the limit)")
    if max(abs(start[2]), abs(goal[2])) > MAX_ANGLE_RAD:
        raise InputError(f"{where}headings must lie within +-{MAX_ANGLE_RAD:g} rad (the limit)")
    if max(abs(start[3]), abs(goal[3])) > MAX_PROBE_KAPPA_PER_MM:
        raise InputError(f"{where}curvatures must lie within +-{MAX_PROBE_KAPPA_PER_MM:g} /mm (the limit: a 1 mm "
                         f"radius)")


def run_single(start, goal, as_json: bool) -> int:
    check_scale(start, goal)
    result = solve_cubic(start, goal)
    if not result.success:
        raise InputError(f"spiral not found: {result.message} (after {result.nit} iterations)")
    if as_json:
        print(json.dumps(result_record(result), indent=1))
        return 0
    max_k, max_dk = result.curvature_bounds()
    c = result.coeffs
    r = result.residual
    print(f"converged in {result.nit} iterations")
    print(f"length S         {result.length:.6f} mm")
    print(f"kappa(s) = {c[0]:.9e} + {c[1]:.9e} s + {c[2]:.9e} s^2 + {c[3]:.9e} s^3   (s in mm)")
    print(f"max |kappa|      {max_k:.6g} /mm")
    print(f"max |dkappa/ds|  {max_dk:.6g} /mm^2")
    print(f"residual         dx {r[0]:.1e} mm, dy {r[1]:.1e} mm, dtheta {r[2]:.1e} rad, dkappa {r[3]:.1e} /mm")
    return 0


def _parse_entry(i, entry):
    """(start, goal) of batch entry i, or raise InputError naming the entry."""
    if not isinstance(entry, dict) or set(entry) != {"start", "goal"}:
        raise InputError(f"entry {i}: expected an object with keys 'start' and 'goal'")
    out = []
    for key in ("start", "goal"):
        v = entry[key]
        if not (isinstance(v, list) and len(v) == 4):
            raise InputError(f"entry {i}: '{key}' must be a list of 4 finite numbers [x, y, theta, kappa]")
        out.append([finite_float(x, f"entry {i}: '{key}' [x, y, theta, kappa]") for x in v])
    check_scale(*out, f"entry {i}: ")
    return out


def run_batch(in_path: Path, out_path: Path | None) -> int:
    if out_path is not None:
        check_output_file(out_path)
    entries = read_json(in_path, "batch file")
    if not isinstance(entries, list):
        raise InputError(f"{in_path}: expected a JSON list of {{'start': [...], 'goal': [...]}} objects")
    if len(entries) > MAX_BATCH_ENTRIES:
        raise InputError(f"{in_path}: {len(entries)} entries is beyond the limit of {MAX_BATCH_ENTRIES}")
    records: list = [None] * len(entries)
    valid, starts, goals = [], [], []
    for i, entry in enumerate(entries):
        try:
            start, goal = _parse_entry(i, entry)
        except InputError as exc:
            records[i] = {"success": False, "message": str(exc), "coeffs": None, "length": None,
                          "residual": None, "iterations": 0, "max_abs_kappa": None, "max_abs_dkappa": None}
            continue
        valid.append(i)
        starts.append(start)
        goals.append(goal)
    if valid:
        for i, record in zip(valid, batch_records(solve_cubic_arrays(np.array(starts), np.array(goals)))):
            records[i] = record
    if out_path is None:
        sys.stdout.write(records_json(records))
    else:
        atomic_write_bytes(out_path, records_json(records).encode())
        solved = sum(r["success"] for r in records)
        print(f"{solved} of {len(records)} spirals solved; wrote {out_path}")
    return 0

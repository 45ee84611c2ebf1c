"""plan.json, the planner's output contract ("schema": "sting-plan/1"), written and read here.

Other tools read this file, so its names are fixed: see `plan_record` for the fields. Units are
mm, rad, 1/mm; coefficients are the power basis of kappa(s) = sum_i coeffs[i] s^i with s in mm;
the frame is the world frame of `planner.frame`.
"""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.curvature_path import CurvaturePath
from planner.errors import InputError
from planner.fan import VIOLATIONS, PlanResult
from planner.io import finite_float, read_json
from planner.limits import MAX_PATH_COEFFS, MAX_PATH_LENGTH_MM, MAX_PATH_SAMPLES, MAX_PLAN_CANDIDATES
from planner.probe import ProbeModel, constraints_record
from planner.riskmap import RiskMap

SCHEMA = "sting-plan/1"
PATH_SPACING_MM = 0.5
FRAME = ("origin at the map image's bottom-left corner; x right (columns), y up (rows from the "
         "bottom); theta counter-clockwise from +x")
UNITS = {"length": "mm", "angle": "rad", "curvature": "1/mm", "curvature_rate": "1/mm^2",
         "coeffs": "coeffs[i] in 1/mm^(i+1), s in mm"}


def number_or_null(v):
    return None if v is None or not math.isfinite(v) else float(v)


def plan_record(result: PlanResult, riskmap: RiskMap, probe: ProbeModel, scenario_name: str,
                entry_search=None) -> dict:
    """The JSON-ready plan: query, constraints, every candidate and the selected path sampled
    at <= 0.5 mm. With `entry_search` (a planner.entry.EntryResult whose selected entry's result
    is `result`), `start` is the selected entry pose and two fields are added: `entries`, one
    {x, y, theta, feasible, best_cost, reason} per entry (best_cost null when none of its
    candidates is feasible, on the eq. 10 scale shared by all entries), and `selected_entry`
    (its index, null when nothing is feasible); `timings_s` is then the whole search's."""
    q = result.query
    candidates = []
    for c in result.candidates:
        candidates.append({
            "theta_T": c.theta_T, "kappa_T": c.kappa_T, "order": c.order,
            "coeffs": None if c.path is None else [float(v) for v in c.path.coeffs],
            "length": number_or_null(c.length), "status": c.status, "violations": list(c.violations),
            "stage": c.stage, "min_clearance_mm": number_or_null(c.min_clearance_mm), "risk": number_or_null(c.risk),
            "max_abs_kappa": number_or_null(c.max_abs_kappa), "max_abs_dkappa": number_or_null(c.max_abs_dkappa),
            "cost": number_or_null(c.cost),
        })
    chosen = result.selected_candidate
    path = None
    if chosen is not None:
        smp = chosen.path.sample(PATH_SPACING_MM)
        path = {k: getattr(smp, k).tolist() for k in ("s", "x", "y", "theta", "kappa")}
    record = {
        "schema": SCHEMA,
        "scenario": scenario_name,
        "units": UNITS,
        "frame": FRAME,
        "map": {"file": str(riskmap.path.resolve()) if riskmap.path else None, "sha256": riskmap.sha256(),
                "sidecar_sha256": riskmap.sidecar_sha256(), "mm_per_px": riskmap.mm_per_px,
                "shape": list(riskmap.levels.shape)},
        "probe": probe.name,
        "constraints": constraints_record(q, probe),
        "start": dict(zip(("x", "y", "theta", "kappa"), q.start)),
        "target": dict(zip(("x", "y", "kappa"), q.target)),
        "weights": dict(zip(("alpha", "beta", "gamma"), q.weights)),
        "method": q.method,
        "optimizer": q.optimizer,
        "candidates": candidates,
        "selected": result.selected,
        "path": path,
        "timings_s": result.timings_s,
    }
    if entry_search is not None:
        record["entries"] = [{"x": e.x, "y": e.y, "theta": e.theta, "feasible": e.feasible,
                              "best_cost": number_or_null(e.best_cost), "reason": e.reason or None}
                             for e in entry_search.entries]
        record["selected_entry"] = entry_search.selected
        record["timings_s"] = dict(entry_search.timings_s)
    return record


STATUSES = ("feasible", *VIOLATIONS, "no_convergence")


@dataclass(frozen=True)
class LoadedPlan:
    """What a follower needs from plan.json, checked: the selected path and its arrival heading
    theta_T [rad] and peak |kappa| [1/mm], the target (x, y) [mm], the limits, the map, the
    selected path as sampled (x, y) [mm], and every candidate that has a path as (status, path)."""

    record: dict
    path: CurvaturePath
    kappa_max: float
    dkappa_max: float
    clearance_mm: float
    map_file: Path | None
    map_sha256: str
    map_sidecar_sha256: str | None
    map_mm_per_px: float
    target: tuple[float, float]
    theta_T: float
    peak_kappa: float
    sampled_xy: tuple[np.ndarray, np.ndarray]
    candidates: list[tuple[str, CurvaturePath]]


def read_plan(path) -> LoadedPlan:
    """Read and check a plan.json; InputError (one line, naming the field) for a missing, corrupt
    or wrong-schema file, a missing, null or non-finite field, or a `selected` that is not the
    index of a feasible candidate."""
    path = Path(path)
    rec = read_json(path, "plan")
    if not isinstance(rec, dict) or rec.get("schema") != SCHEMA:
        got = rec.get("schema") if isinstance(rec, dict) else type(rec).__name__
        raise InputError(f"{path}: not a {SCHEMA} plan (schema {got!r})")
    f = _Fields(path)
    start = f.numbers(rec, "start", ("x", "y", "theta", "kappa"))
    target = f.numbers(rec, "target", ("x", "y", "kappa"))
    cons = f.numbers(rec, "constraints", ("kappa_max", "dkappa_max", "clearance_mm"))
    if min(cons) <= 0:
        raise InputError(f"{path}: malformed plan: constraints must be positive, got {cons}")
    map_rec = f.table(rec, "map")
    map_file = f.optional_str(map_rec, "map.file")
    sha = f.string(map_rec, "map.sha256")
    sidecar_sha = f.optional_str(map_rec, "map.sidecar_sha256")
    mm_per_px = f.number(map_rec.get("mm_per_px"), "map.mm_per_px")
    cands = rec.get("candidates")
    if not isinstance(cands, list) or not cands:
        raise InputError(f"{path}: malformed plan: 'candidates' must be a non-empty list")
    if len(cands) > MAX_PLAN_CANDIDATES:
        raise InputError(f"{path}: {len(cands)} candidates is beyond the limit of {MAX_PLAN_CANDIDATES}")
    sel = _selected(rec.get("selected"), cands, path)
    pose = start[:3]
    paths = [_candidate_path(pose, f.candidate(cands, i), f, i) for i in range(len(cands))]
    lines = [(cands[i]["status"], p) for i, p in enumerate(paths) if p is not None]
    chosen, chosen_path = cands[sel], paths[sel]
    if chosen_path is None:
        raise InputError(f"{path}: malformed plan: the selected candidate #{sel} has no path")
    theta_T = f.number(chosen.get("theta_T"), f"candidates[{sel}].theta_T")
    peak = f.number(chosen.get("max_abs_kappa"), f"candidates[{sel}].max_abs_kappa")
    sampled = f.table(rec, "path")
    xy = tuple(f.array(sampled.get(k), f"path.{k}") for k in ("x", "y"))
    if len(xy[0]) != len(xy[1]) or not 2 <= len(xy[0]) <= MAX_PATH_SAMPLES:
        raise InputError(f"{path}: malformed plan: path.x and path.y must be lists of equal length, "
                         f"2 to {MAX_PATH_SAMPLES} samples")
    map_path = None
    if map_file:
        map_path = Path(map_file)
        if not map_path.is_absolute():
            map_path = (path.parent / map_path).resolve()
    return LoadedPlan(rec, chosen_path, *cons, map_path, sha, sidecar_sha, mm_per_px, target[:2], theta_T, peak,
                      xy, lines)


def _selected(sel, cands: list, path: Path) -> int:
    """The index of the selected candidate: an int (not a bool) in range, naming a feasible one."""
    if sel is None:
        raise InputError(f"{path}: the plan has no selected path (no feasible candidate)")
    if isinstance(sel, bool) or not isinstance(sel, int) or not 0 <= sel < len(cands):
        raise InputError(f"{path}: malformed plan: 'selected' must be a candidate index 0..{len(cands) - 1}, "
                         f"got {sel!r}")
    status = cands[sel].get("status") if isinstance(cands[sel], dict) else None
    if status != "feasible":
        raise InputError(f"{path}: malformed plan: the selected candidate #{sel} is not feasible "
                         f"(status {status!r})")
    return sel


def _candidate_path(pose, cand: dict, f: "_Fields", i: int) -> CurvaturePath | None:
    """The candidate's path, None when it has no coefficients (a solve that did not converge)."""
    if cand.get("coeffs") is None:
        return None
    coeffs = f.array(cand["coeffs"], f"candidates[{i}].coeffs")
    if not 2 <= len(coeffs) <= MAX_PATH_COEFFS:
        raise InputError(f"{f.path}: malformed plan: candidates[{i}].coeffs must have 2 to {MAX_PATH_COEFFS} "
                         f"coefficients, got {len(coeffs)}")
    length = f.number(cand.get("length"), f"candidates[{i}].length")
    if not 0 < length <= MAX_PATH_LENGTH_MM:
        raise InputError(f"{f.path}: malformed plan: candidates[{i}].length {length:g} mm is outside "
                         f"(0, {MAX_PATH_LENGTH_MM:g}] mm (the path length limit)")
    return CurvaturePath(pose, coeffs, length)


@dataclass(frozen=True)
class _Fields:
    """Typed getters for plan.json fields; each error is one line naming the file and the field."""

    path: Path

    def _bad(self, where: str, what: str, value):
        text = repr(value) if len(repr(value)) <= 40 else type(value).__name__
        return InputError(f"{self.path}: malformed plan: {where} must be {what}, got {text}")

    def number(self, value, where: str) -> float:
        try:
            return finite_float(value, where)
        except InputError:
            raise self._bad(where, "a finite number", value) from None

    def table(self, rec: dict, key: str) -> dict:
        value = rec.get(key)
        if not isinstance(value, dict):
            raise self._bad(f"'{key}'", "an object", value)
        return value

    def numbers(self, rec: dict, key: str, names) -> tuple[float, ...]:
        table = self.table(rec, key)
        return tuple(self.number(table.get(n), f"{key}.{n}") for n in names)

    def string(self, rec: dict, where: str) -> str:
        value = rec.get(where.split(".")[-1])
        if not isinstance(value, str):
            raise self._bad(where, "a string", value)
        return value

    def optional_str(self, rec: dict, where: str) -> str | None:
        key = where.split(".")[-1]
        if key not in rec:
            raise self._bad(where, "present (a string or null; plan again with this version)", None)
        return None if rec[key] is None else self.string(rec, where)

    def array(self, value, where: str) -> np.ndarray:
        if not isinstance(value, list):
            raise self._bad(where, "a list of numbers", value)
        return np.array([self.number(v, where) for v in value], float)

    def candidate(self, cands: list, i: int) -> dict:
        c = cands[i]
        if not isinstance(c, dict) or c.get("status") not in STATUSES:
            got = c.get("status") if isinstance(c, dict) else c
            raise self._bad(f"candidates[{i}].status", f"one of {', '.join(STATUSES)}", got)
        return c

"""plan.json, the planner's output contract ("schema": "sting-plan/1"), written and read here.

Other tools read this file, so its names are fixed: see `plan_record` for the fields. Units are
mm, rad, 1/mm; coefficients are the power basis of kappa(s) = sum_i coeffs[i] s^i with s in mm;
the frame is the world frame of `planner.frame`.
"""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.curvature_path import CurvaturePath, curvature_bounds_batch
from planner.errors import InputError
from planner.fan import PlanResult
from planner.limits import MAX_PATH_COEFFS
from planner.names import METHODS, OPTIMIZERS
from planner.planfile_common import (END_HEADING_TOL_RAD, KAPPA_TOL, PATH_SPACING_MM, Fields, candidates, check_bounds,
                                     check_start_and_end, check_target_kappa, constraints, exact_bounds,
                                     number_or_null, read_record, selected, weights)
from planner.probe import ProbeModel, constraints_record
from planner.riskmap import RiskMap
from planner.spiral import wrap_angle

SCHEMA = "sting-plan/1"
FRAME = ("origin at the map image's bottom-left corner; x right (columns), y up (rows from the "
         "bottom); theta counter-clockwise from +x")
UNITS = {"length": "mm", "angle": "rad", "curvature": "1/mm", "curvature_rate": "1/mm^2",
         "coeffs": "coeffs[i] in 1/mm^(i+1), s in mm"}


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


@dataclass(frozen=True)
class LoadedPlan:
    """What a follower needs from plan.json, checked: the selected path and its arrival heading
    theta_T [rad], its exact peak |kappa| [1/mm] and |dkappa/ds| [1/mm^2] (from its polynomial),
    the target (x, y) [mm], the limits, the map, the selected path sampled as (x, y) [mm], and
    every candidate that has a path as (status, path)."""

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
    peak_dkappa: float = 0.0


def read_plan(path) -> LoadedPlan:
    """Read and check a plan.json; InputError (one line, naming the field) for a missing, corrupt
    or wrong-schema file, a missing, null, non-finite or out-of-range field (every field a
    follower reads, replanning's query included: planner.planfile_common), a `selected` that is
    not the index of a feasible candidate, or a selected path that is no longer what the plan
    says (its exact curvature bounds beyond the constraints, its start curvature not the start's,
    its end not at the target)."""
    path = Path(path)
    rec, f = read_record(path, SCHEMA)
    start = f.numbers(rec, "start", ("x", "y", "theta", "kappa"))
    f.coordinates(start[:2], "start (x, y)")
    f.angle(start[2], "start.theta")
    target = f.numbers(rec, "target", ("x", "y", "kappa"))
    f.coordinates(target[:2], "target (x, y)")
    cons = constraints(f, rec)
    check_target_kappa(f, abs(target[2]), cons[0])
    weights(f, rec)
    f.choice(rec, "method", METHODS)
    f.choice(rec, "optimizer", OPTIMIZERS)
    f.string(rec, "frame")
    map_rec = f.table(rec, "map")
    map_file = f.optional_str(map_rec, "map.file")
    sha = f.string(map_rec, "map.sha256")
    sidecar_sha = f.optional_str(map_rec, "map.sidecar_sha256")
    mm_per_px = f.number(map_rec.get("mm_per_px"), "map.mm_per_px")
    cands = candidates(f, rec)
    sel = selected(f, rec, cands)
    paths = [_candidate_path(start[:3], c, f, i) for i, c in enumerate(cands)]
    chosen_path = paths[sel]
    if chosen_path is None:
        raise InputError(f"{path}: malformed plan: the selected candidate #{sel} has no path")
    theta_T = f.angle(cands[sel].get("theta_T"), f"candidates[{sel}].theta_T")
    peak, peak_dk = _check_selected(f, sel, chosen_path, cands[sel], start[3], target, theta_T, cons)
    smp = chosen_path.sample(PATH_SPACING_MM)
    map_path = None
    if map_file:
        map_path = Path(map_file)
        if not map_path.is_absolute():
            map_path = (path.parent / map_path).resolve()
    lines = [(cands[i]["status"], p) for i, p in enumerate(paths) if p is not None]
    return LoadedPlan(rec, chosen_path, *cons, map_path, sha, sidecar_sha, mm_per_px, target[:2], theta_T, peak,
                      (smp.x, smp.y), lines, peak_dk)


def _candidate_path(pose, cand: dict, f: Fields, i: int) -> CurvaturePath | None:
    """The candidate's path, None when it has no coefficients (a solve that did not converge);
    its arrival (theta_T, kappa_T) and order checked too (replanning reads every candidate's),
    and its curvature finite on [0, S] (it is drawn)."""
    f.angle(cand.get("theta_T"), f"candidates[{i}].theta_T")
    f.number(cand.get("kappa_T"), f"candidates[{i}].kappa_T")
    f.order(cand.get("order"), f"candidates[{i}].order")
    if cand.get("coeffs") is None:
        return None
    coeffs = f.array(cand["coeffs"], f"candidates[{i}].coeffs", (2, MAX_PATH_COEFFS))
    length = f.length(cand.get("length"), f"candidates[{i}].length")
    max_k, max_dk = exact_bounds(curvature_bounds_batch, coeffs[None], np.array([length]))
    if not (np.isfinite(max_k[0]) and np.isfinite(max_dk[0])):
        raise f.bad(f"candidates[{i}].coeffs", "a polynomial whose curvature is finite on [0, length]",
                    cand["coeffs"])
    return CurvaturePath(pose, coeffs, length)


def _check_selected(f: Fields, sel: int, path: CurvaturePath, cand: dict, start_kappa: float, target, theta_T: float,
                    cons) -> tuple[float, float]:
    """The selected path's exact (max |kappa|, max |dkappa/ds|), checked against the plan's
    constraints; its start curvature the start's, its end the target (position, the candidate's
    arrival heading theta_T and curvature kappa_T)."""
    max_k, max_dk = (float(v[0]) for v in exact_bounds(curvature_bounds_batch, np.asarray(path.coeffs)[None],
                                                          np.array([path.length])))
    check_bounds(f"{f.path}: the selected candidate #{sel}", max_k, max_dk, cons[0], cons[1],
                 "the plan's constraints")
    x, y, theta, kappa = path.end_state()
    check_start_and_end(f, sel, [path.coeffs[0]], [start_kappa], math.hypot(x - target[0], y - target[1]))
    if not (abs(wrap_angle(theta - theta_T)) <= END_HEADING_TOL_RAD and abs(kappa - cand["kappa_T"]) <= KAPPA_TOL):
        raise InputError(f"{f.path}: the selected candidate #{sel} arrives at heading {theta:.6g} rad with curvature "
                         f"{kappa:.6g} /mm, not at its theta_T {theta_T:g} rad and kappa_T {cand['kappa_T']:g} /mm; "
                         f"plan again")
    return max_k, max_dk

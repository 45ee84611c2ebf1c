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
from planner.fan import PlanResult
from planner.io import read_json
from planner.probe import ProbeModel
from planner.riskmap import RiskMap

SCHEMA = "sting-plan/1"
PATH_SPACING_MM = 0.5
FRAME = ("origin at the map image's bottom-left corner; x right (columns), y up (rows from the "
         "bottom); theta counter-clockwise from +x")
UNITS = {"length": "mm", "angle": "rad", "curvature": "1/mm", "curvature_rate": "1/mm^2",
         "coeffs": "coeffs[i] in 1/mm^(i+1), s in mm"}


def _num(v):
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
            "length": _num(c.length), "status": c.status, "violations": list(c.violations),
            "stage": c.stage, "min_clearance_mm": _num(c.min_clearance_mm), "risk": _num(c.risk),
            "max_abs_kappa": _num(c.max_abs_kappa), "max_abs_dkappa": _num(c.max_abs_dkappa),
            "cost": _num(c.cost),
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
        "map": {"file": str(riskmap.path) if riskmap.path else None, "sha256": riskmap.sha256(),
                "mm_per_px": riskmap.mm_per_px, "shape": list(riskmap.levels.shape)},
        "probe": probe.name,
        "constraints": {"kappa_max": q.kappa_max, "dkappa_max": q.dkappa_max,
                        "clearance_mm": q.clearance_mm, "probe_diameter_mm": probe.outer_diameter_mm,
                        "control_error_mm": probe.control_error_mm},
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
                              "best_cost": _num(e.best_cost), "reason": e.reason or None}
                             for e in entry_search.entries]
        record["selected_entry"] = entry_search.selected
        record["timings_s"] = dict(entry_search.timings_s)
    return record


@dataclass(frozen=True)
class LoadedPlan:
    """What a follower needs from plan.json: the selected path, the limits and the map."""

    record: dict
    path: CurvaturePath
    kappa_max: float
    dkappa_max: float
    clearance_mm: float
    map_file: Path | None
    map_sha256: str


def read_plan(path) -> LoadedPlan:
    """Read and check a plan.json; InputError for a missing, corrupt or wrong-schema file or a
    plan with no selected path."""
    path = Path(path)
    rec = read_json(path, "plan")
    if not isinstance(rec, dict) or rec.get("schema") != SCHEMA:
        got = rec.get("schema") if isinstance(rec, dict) else type(rec).__name__
        raise InputError(f"{path}: not a {SCHEMA} plan (schema {got!r})")
    try:
        sel = rec["selected"]
        if sel is None:
            raise InputError(f"{path}: the plan has no selected path (no feasible candidate)")
        cand = rec["candidates"][sel]
        start = rec["start"]
        coeffs = np.array(cand["coeffs"], float)
        length = float(cand["length"])
        pose = (float(start["x"]), float(start["y"]), float(start["theta"]))
        cons = rec["constraints"]
        limits = float(cons["kappa_max"]), float(cons["dkappa_max"]), float(cons["clearance_mm"])
        map_file = rec["map"]["file"]
        sha = str(rec["map"]["sha256"])
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: malformed plan: missing or bad field {exc}") from None
    values = [*coeffs, length, *pose, *limits]
    if coeffs.ndim != 1 or len(coeffs) < 2 or not all(math.isfinite(v) for v in values) or length <= 0:
        raise InputError(f"{path}: the selected candidate has invalid coefficients or length")
    map_path = None
    if map_file:
        map_path = Path(map_file)
        if not map_path.is_absolute():
            map_path = (path.parent / map_path).resolve()
    return LoadedPlan(rec, CurvaturePath(pose, coeffs, length), *limits, map_path, sha)

"""plan3d.json, the 3-D planner's output contract ("schema": "sting-plan3d/1"), written and read
here. World frame of the volume's NIfTI affine (RAS, mm); coefficients are the power bases of
kappa1(s), kappa2(s) in the rotation-minimising frame (planner.path3d), s in mm.

    volume       {file, sha256, affine, shape}
    constraints  {kappa_max, kappa_bound, kappa_trackable, kappa_probe_limit, dkappa_max, clearance_mm,
                  probe_diameter_mm, control_error_mm}  (planner.probe.constraints_record)
    start        {p, R, kappa: [k1, k2]}       R = [T0 N1 N2] as rows of the matrix
    target       {p, kappa}
    weights      {alpha, beta, gamma}
    candidates   [{direction, order, coeffs1, coeffs2, length, status, min_clearance_mm, risk,
                   max_abs_kappa, max_abs_dkappa, cost}]
    selected     index or null
    path         {s, p, T, kappa1, kappa2} sampled every <= 0.5 mm (null without a selection)
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.errors import InputError
from planner.fan import PlanResult
from planner.fan3d import METHODS_3D
from planner.path3d import CurvaturePath3D, check_frame, curvature_bounds_3d_batch
from planner.planfile_common import (PATH_SPACING_MM, Fields, candidates, check_bounds, check_start_and_end,
                                     check_target_kappa, constraints, exact_bounds, number_or_null, read_record,
                                     selected, weights)
from planner.probe import ProbeModel, constraints_record
from planner.volume import RiskVolume

SCHEMA = "sting-plan3d/1"
FRAME = "the volume's NIfTI affine: world RAS mm; voxel (i, j, k) centre at affine @ [i, j, k, 1]"
UNITS = {"length": "mm", "curvature": "1/mm", "curvature_rate": "1/mm^2",
         "coeffs": "coeffs[i] in 1/mm^(i+1), s in mm; kappa1 about N1, kappa2 about N2 of the rotation-minimising frame"}


def _floats(values) -> list:
    return [float(v) for v in np.ravel(values)]


def plan3d_record(result: PlanResult, volume: RiskVolume, probe: ProbeModel, scenario_name: str) -> dict:
    """The JSON-ready 3-D plan (see the module docstring for its fields)."""
    q = result.query
    candidates = [{
        "direction": list(c.direction), "order": c.order,
        "coeffs1": None if c.path is None else _floats(c.path.coeffs1),
        "coeffs2": None if c.path is None else _floats(c.path.coeffs2),
        "length": number_or_null(c.length), "status": c.status, "violations": list(c.violations), "stage": c.stage,
        "min_clearance_mm": number_or_null(c.min_clearance_mm), "risk": number_or_null(c.risk),
        "max_abs_kappa": number_or_null(c.max_abs_kappa), "max_abs_dkappa": number_or_null(c.max_abs_dkappa), "cost": number_or_null(c.cost),
    } for c in result.candidates]
    chosen = result.selected_candidate
    path = None
    if chosen is not None:
        smp = chosen.path.sample(PATH_SPACING_MM)
        path = {"s": smp.s.tolist(), "p": smp.p.tolist(), "T": smp.T.tolist(),
                "kappa1": smp.kappa1.tolist(), "kappa2": smp.kappa2.tolist()}
    return {
        "schema": SCHEMA, "scenario": scenario_name, "units": UNITS, "frame": FRAME,
        "volume": {"file": str(volume.path.resolve()) if volume.path else None, "sha256": volume.sha256(),
                   "affine": np.asarray(volume.grid.affine, float).tolist(), "shape": list(volume.grid.shape)},
        "probe": probe.name,
        "constraints": constraints_record(q, probe),
        "start": {"p": list(q.start_p), "R": [list(r) for r in q.start_R], "kappa": list(q.start_kappa)},
        "target": {"p": list(q.target_p), "kappa": list(q.target_kappa)},
        "weights": dict(zip(("alpha", "beta", "gamma"), q.weights)),
        "method": q.method,
        "candidates": candidates,
        "selected": result.selected,
        "path": path,
        "timings_s": result.timings_s,
    }


@dataclass(frozen=True)
class LoadedPlan3D:
    """What a 3-D follower needs from plan3d.json, checked: the selected path, the target point
    [mm], the limits and the volume it was planned in, and the path's exact peak |kappa| [1/mm]
    and |dkappa/ds| [1/mm^2] (from its polynomials)."""

    record: dict
    path: CurvaturePath3D
    target_p: np.ndarray
    kappa_max: float
    dkappa_max: float
    clearance_mm: float
    volume_file: Path | None
    volume_sha256: str
    peak_kappa: float = 0.0
    peak_dkappa: float = 0.0


def read_plan3d(path) -> LoadedPlan3D:
    """Read and check a plan3d.json as read_plan checks a plan.json (planner.planfile_common):
    InputError (one line, naming the field) for a missing, corrupt or wrong-schema file, a
    missing, null, non-finite or out-of-range field that the follower reads, a `selected` that is
    not the index of a feasible candidate, or a selected path that is no longer what the plan
    says (exact curvature bounds beyond the constraints, start curvature not the start's, end not
    at the target)."""
    path = Path(path)
    rec, f = read_record(path, SCHEMA)
    start = f.table(rec, "start")
    p0 = f.coordinates(f.array(start.get("p"), "start.p", (3, 3)), "start.p")
    R0 = _frame(f, start.get("R"))
    kappa0 = f.array(start.get("kappa"), "start.kappa", (2, 2))
    target_p = f.coordinates(f.array(f.table(rec, "target").get("p"), "target.p", (3, 3)), "target.p")
    target_kappa = f.array(rec["target"].get("kappa"), "target.kappa", (2, 2))
    limits = constraints(f, rec)
    check_target_kappa(f, float(np.hypot(*target_kappa)), limits[0])
    weights(f, rec)
    f.choice(rec, "method", METHODS_3D)
    f.string(rec, "frame")
    volume = f.table(rec, "volume")
    file = f.optional_str(volume, "volume.file")
    sha = f.string(volume, "volume.sha256")
    cands = candidates(f, rec)
    sel = selected(f, rec, cands)
    chosen = cands[sel]
    c1 = f.array(chosen.get("coeffs1"), f"candidates[{sel}].coeffs1")
    c2 = f.array(chosen.get("coeffs2"), f"candidates[{sel}].coeffs2", (len(c1), len(c1)))
    length = f.length(chosen.get("length"), f"candidates[{sel}].length")
    plan_path = CurvaturePath3D(p0, R0, c1, c2, length)
    max_k, max_dk = (float(v[0]) for v in exact_bounds(curvature_bounds_3d_batch, c1[None], c2[None],
                                                          np.array([length])))
    check_bounds(f"{path}: the selected candidate #{sel}", max_k, max_dk, limits[0], limits[1],
                 "the plan's constraints")
    end_p, _ = plan_path.end_state()
    check_start_and_end(f, sel, [c1[0], c2[0]], kappa0, float(np.linalg.norm(end_p - target_p)))
    volume_file = Path(file) if file else None
    if volume_file is not None and not volume_file.is_absolute():
        volume_file = path.parent / volume_file  # as plan.json's map: relative to the plan's folder
    return LoadedPlan3D(rec, plan_path, target_p, *limits, volume_file, sha, max_k, max_dk)


def _frame(f: Fields, value) -> np.ndarray:
    """start.R: three rows of three finite numbers, orthonormal and right-handed (path3d.check_frame)."""
    if not isinstance(value, list) or len(value) != 3:
        raise f.bad("start.R", "3 rows of 3 numbers", value)
    R = np.array([f.array(row, "start.R", (3, 3)) for row in value])
    try:
        return check_frame(R)
    except InputError as exc:
        raise InputError(f"{f.path}: malformed plan: start.R: {exc}") from None

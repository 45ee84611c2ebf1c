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
from planner.io import finite_float, read_json
from planner.limits import MAX_PATH_COEFFS, MAX_PATH_LENGTH_MM
from planner.path3d import CurvaturePath3D
from planner.planfile import PATH_SPACING_MM, number_or_null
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
    [mm], the limits and the volume it was planned in."""

    record: dict
    path: CurvaturePath3D
    target_p: np.ndarray
    kappa_max: float
    dkappa_max: float
    clearance_mm: float
    volume_file: Path | None
    volume_sha256: str


def read_plan3d(path) -> LoadedPlan3D:
    """Read and check a plan3d.json; InputError (one line, naming the field) for a missing, corrupt
    or wrong-schema file, a missing or non-finite field, or a `selected` that is not the index of
    a feasible candidate."""
    path = Path(path)
    rec = read_json(path, "plan3d")
    if not isinstance(rec, dict) or rec.get("schema") != SCHEMA:
        found = rec.get("schema") if isinstance(rec, dict) else type(rec).__name__
        raise InputError(f"{path}: not a 3-D plan (schema {found!r}, expected {SCHEMA!r})")
    try:
        sel = rec["selected"]
        if isinstance(sel, bool) or not isinstance(sel, int) or not 0 <= sel < len(rec["candidates"]):
            raise InputError(f"{path}: 'selected' is {sel!r}, not the index of a candidate")
        chosen = rec["candidates"][sel]
        if chosen.get("status") != "feasible":
            raise InputError(f"{path}: the selected candidate #{sel} is not feasible ({chosen.get('status')})")
        c1, c2 = (np.array([finite_float(v, f"{path}: candidates[{sel}].{k}") for v in chosen[k]])
                  for k in ("coeffs1", "coeffs2"))
        if not 1 <= len(c1) <= MAX_PATH_COEFFS or len(c1) != len(c2):
            raise InputError(f"{path}: candidates[{sel}] needs coeffs1 and coeffs2 of one length (1..{MAX_PATH_COEFFS})")
        length = finite_float(chosen["length"], f"{path}: candidates[{sel}].length")
        if not 0 < length <= MAX_PATH_LENGTH_MM:
            raise InputError(f"{path}: candidates[{sel}].length {length:g} mm is not in (0, {MAX_PATH_LENGTH_MM:g}]")
        start = rec["start"]
        p0 = [finite_float(v, f"{path}: start.p") for v in start["p"]]
        R0 = [[finite_float(v, f"{path}: start.R") for v in row] for row in start["R"]]
        target = np.array([finite_float(v, f"{path}: target.p") for v in rec["target"]["p"]])
        cons = rec["constraints"]
        limits = [finite_float(cons[k], f"{path}: constraints.{k}") for k in ("kappa_max", "dkappa_max", "clearance_mm")]
        volume = rec["volume"]
        if not (limits[0] > 0 and limits[1] > 0 and limits[2] >= 0):
            raise InputError(f"{path}: constraints kappa_max, dkappa_max must be > 0 and clearance_mm >= 0, got {limits}")
    except (KeyError, TypeError, IndexError, AttributeError) as exc:
        raise InputError(f"{path}: malformed 3-D plan ({type(exc).__name__}: {exc})") from None
    if len(target) != 3:
        raise InputError(f"{path}: target.p needs 3 numbers")
    plan_path = CurvaturePath3D(p0, R0, c1, c2, length)  # checks p0 and R0 (InputError)
    if any(v <= 0 for v in limits):
        raise InputError(f"{path}: constraints kappa_max, dkappa_max and clearance_mm must be positive, got {limits}")
    if not isinstance(volume.get("sha256"), str):
        raise InputError(f"{path}: volume.sha256 is missing")
    file = Path(volume["file"]) if volume.get("file") else None
    if file is not None and not file.is_absolute():
        file = path.parent / file  # as plan.json's map: relative to the plan's folder
    return LoadedPlan3D(rec, plan_path, target, *limits, file, volume["sha256"])

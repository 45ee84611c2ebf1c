"""Scores of a closed-loop run: tracking, arrival, clearance and the bounds (sim.json "metrics")."""

import numpy as np

from controllers.reference import PathReference
from planner.cspace import ClearanceField
from planner.probe import ProbeModel
from planner.spiral import wrap_angle
from sting_sim.run import SimLog

RATE_TOLERANCE = 1e-9  # the applied rate equals the limit when saturated; allow float rounding


def outside_design_range(gain_error: float, kappa_disturbance: float, probe: ProbeModel) -> bool:
    """Whether a run's tissue is outside what the execution guarantee |kappa| <= kappa_max covers:
    a gain error beyond +-gain_uncertainty, or any additive curvature disturbance. Such runs are
    scored like any other; their kappa violations are possible and counted."""
    return abs(gain_error) > probe.gain_uncertainty or kappa_disturbance != 0


def reference_segments(reference: PathReference, replans=()) -> list[tuple[float, PathReference]]:
    """(t_start [s], reference) of every path followed: the plan from t = 0, then each replanned
    path (sim.json "replans" records with status "replanned") from its replan time on."""
    from planner.curvature_path import CurvaturePath

    out = [(float("-inf"), reference)]
    for r in replans:
        if r["status"] == "replanned":
            path = CurvaturePath(tuple(r["tip"][:3]), np.array(r["coeffs"], float), float(r["length"]))
            out.append((r["t"], PathReference(path)))
    return out


def lateral_errors(log: SimLog, segments) -> np.ndarray:
    """Distance [mm] of each logged tip position to the path being followed at that sample."""
    out = np.empty(len(log.t))
    starts = [t for t, _ in segments] + [float("inf")]
    for (t0, ref), t1 in zip(segments, starts[1:]):
        mine = (log.t >= t0 - 1e-12) & (log.t < t1 - 1e-12)
        if mine.any():
            out[mine] = ref.lateral_errors(log.x[mine], log.y[mine])
    return out


def closest_approach(log: SimLog, target_xy) -> tuple[float, int, float]:
    """Smallest distance [mm] from the logged tip path (linear between samples) to the target,
    with the sample index before it and the fraction along that segment."""
    px, py = log.x - target_xy[0], log.y - target_xy[1]
    if len(px) < 2:  # a run that ended at its first sample
        return float(np.hypot(px[0], py[0])), 0, 0.0
    dx, dy = np.diff(log.x), np.diff(log.y)
    seg2 = np.maximum(dx * dx + dy * dy, 1e-300)
    t = np.clip(-(px[:-1] * dx + py[:-1] * dy) / seg2, 0.0, 1.0)
    d = np.hypot(px[:-1] + t * dx, py[:-1] + t * dy)
    k = int(np.argmin(d))
    return float(d[k]), k, float(t[k])


def score(log: SimLog, reference: PathReference, field_: ClearanceField, probe: ProbeModel,
          target, target_theta: float, speed: float) -> dict:
    """The metrics of sim.json. Lateral error is to the planned path; min clearance uses the
    planner's definition (distance to Avoid pixel centres); max |dkappa/ds| = max |dkappa/dt| / v;
    bound_violations counts samples with |kappa| > kappa_max or |offset rate| > its limit. With
    on-line replanning (log.replans), lateral error is to the path followed at each sample, and
    `target` should be the true (moved) target and `target_theta` the last path's arrival heading."""
    lateral = lateral_errors(log, reference_segments(reference, log.replans))
    final_err, k, frac = closest_approach(log, target[:2])
    theta_end = log.theta[k] + frac * (log.theta[min(k + 1, len(log.theta) - 1)] - log.theta[k])
    clearance = float(field_.distance_at(log.x, log.y).min())
    dkappa_ds = np.abs(np.diff(log.kappa) / np.diff(log.t)) / speed if len(log.t) > 1 else np.zeros(1)
    kappa_violations = int(np.sum(np.abs(log.kappa) > probe.kappa_max_per_mm))
    rate_violations = int(np.sum(np.abs(log.offset_rate) > probe.offset_rate_max_mm_s + RATE_TOLERANCE))
    reached = log.reason.startswith("reached")
    passed = (reached and final_err <= probe.control_error_mm
              and clearance >= probe.outer_diameter_mm / 2 and kappa_violations + rate_violations == 0)
    return {
        "max_tracking_error_mm": float(lateral.max()),
        "rms_tracking_error_mm": float(np.sqrt(np.mean(lateral**2))),
        "final_position_error_mm": final_err,
        "final_heading_error_rad": float(abs(wrap_angle(theta_end - target_theta))),
        "min_clearance_mm": clearance,
        "max_abs_kappa": float(np.abs(log.kappa).max()),
        "max_abs_dkappa_ds": float(dkappa_ds.max()),
        "bound_violations": kappa_violations + rate_violations,
        "kappa_violations": kappa_violations,
        "offset_rate_violations": rate_violations,
        "reached_target": reached,
        "end_reason": log.reason,
        "passed": bool(passed),
        "replans": sum(r["status"] == "replanned" for r in log.replans),
        "replans_kept": sum(r["status"] != "replanned" for r in log.replans),
        "max_replan_time_s": max((r["plan_time_s"] for r in log.replans), default=0.0),
    }

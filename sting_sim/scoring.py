"""Scores of a closed-loop run: tracking, arrival, clearance and the bounds (sim.json "metrics")."""

import numpy as np

from controllers.reference import PathReference
from planner.cspace import ClearanceField
from planner.probe import ProbeModel
from planner.spiral import wrap_angle
from sting_sim.bounds import bound_counts
from sting_sim.run import SimLog


def outside_design_range(gain_error: float, kappa_disturbance: float, probe: ProbeModel) -> bool:
    """Whether a run's tissue is outside what the execution guarantee |kappa| <= kappa_max covers:
    a gain error beyond +-gain_uncertainty, or any additive curvature disturbance. Such runs are
    scored like any other; their kappa violations are possible and counted."""
    return abs(gain_error) > probe.gain_uncertainty or kappa_disturbance != 0


def reference_segments(reference: PathReference, replans=(), followed=()) -> list[tuple[float, PathReference]]:
    """(t_start [s], reference) of every path followed: the plan from t = 0, then each replanned
    path (sim.json "replans" records with status "replanned") from its replan time on; `followed`
    (sting_sim.run.SimLog.followed, the same paths as built during the run) saves building them."""
    from planner.curvature_path import CurvaturePath

    out = [(float("-inf"), reference)]
    if followed:
        return out + list(followed)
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
    return closest_approach_of(np.column_stack([log.x, log.y]), target_xy)


def closest_approach_of(points: np.ndarray, target) -> tuple[float, int, float]:
    """closest_approach for a polyline of points (n, d) in any dimension d and a target (d,)."""
    rel = points - np.asarray(target, float)
    if len(rel) < 2:  # a run that ended at its first sample
        return float(np.linalg.norm(rel[0])), 0, 0.0
    d = np.diff(points, axis=0)
    seg2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    t = np.clip(-np.einsum("ij,ij->i", rel[:-1], d) / seg2, 0.0, 1.0)
    dist = np.linalg.norm(rel[:-1] + t[:, None] * d, axis=1)
    k = int(np.argmin(dist))
    return float(dist[k]), k, float(t[k])


def passed(reached: bool, final_err: float, clearance: float | None, violations: int, probe: ProbeModel) -> bool:
    """A run passes when it reached the target's arc length within the control error, kept the
    probe's radius of clearance (when measured) and broke no bound."""
    return bool(reached and final_err <= probe.control_error_mm and violations == 0
                and (clearance is None or clearance >= probe.outer_diameter_mm / 2))


def run_metrics(lateral: np.ndarray, final_err: float, heading_err: float, clearance: float | None,
                abs_kappa: np.ndarray, dkappa_ds: np.ndarray, abs_rates: np.ndarray, reason: str,
                probe: ProbeModel) -> dict:
    """The metrics 2-D and 3-D runs share, from the lateral errors [mm] and |kappa| [1/mm] of
    every sample, |dkappa/ds| [1/mm²] of every step, the applied |offset rate| samples [mm/s]
    and why the run ended."""
    kappa_violations, rate_violations = bound_counts(abs_kappa, abs_rates, probe)
    reached = reason.startswith("reached")
    return {
        "max_tracking_error_mm": float(lateral.max()),
        "rms_tracking_error_mm": float(np.sqrt(np.mean(lateral**2))),
        "final_position_error_mm": final_err,
        "final_heading_error_rad": heading_err,
        "min_clearance_mm": clearance,
        "max_abs_kappa": float(abs_kappa.max()),
        "max_abs_dkappa_ds": float(dkappa_ds.max()),
        "bound_violations": kappa_violations + rate_violations,
        "kappa_violations": kappa_violations,
        "offset_rate_violations": rate_violations,
        "reached_target": reached,
        "end_reason": reason,
        "passed": passed(reached, final_err, clearance, kappa_violations + rate_violations, probe),
    }


def score(log: SimLog, reference: PathReference, field_: ClearanceField, probe: ProbeModel,
          target, target_theta: float, speed: float) -> dict:
    """The metrics of sim.json. Lateral error is to the planned path; min clearance uses the
    planner's definition (distance to Avoid pixel centres), a certified lower bound along the
    track (planner.clearance); max |dkappa/ds| = max |dkappa/dt| / v; bound_violations counts
    samples with |kappa| > kappa_max or |offset rate| > its limit. With on-line replanning
    (log.replans), lateral error is to the path followed at each sample, and `target` should be
    the true (moved) target and `target_theta` the last path's arrival heading."""
    lateral = lateral_errors(log, reference_segments(reference, log.replans, log.followed))
    final_err, k, frac = closest_approach(log, target[:2])
    theta_end = log.theta[k] + frac * (log.theta[min(k + 1, len(log.theta) - 1)] - log.theta[k])
    max_k = np.abs(log.kappa).max(initial=0.0)
    clearance = float(field_.certified_clearance(track_arc(np.column_stack([log.x, log.y])), log.x[None], log.y[None],
                                                 np.array([max_k]))[0])
    dkappa_ds = np.abs(np.diff(log.kappa) / np.diff(log.t)) / speed if len(log.t) > 1 else np.zeros(1)
    return {
        **run_metrics(lateral, final_err, float(abs(wrap_angle(theta_end - target_theta))), clearance,
                      np.abs(log.kappa), dkappa_ds, np.abs(log.offset_rate), log.reason, probe),
        "replans": sum(r["status"] == "replanned" for r in log.replans),
        "replans_kept": sum(r["status"] != "replanned" for r in log.replans),
        "max_replan_time_s": max((r["plan_time_s"] for r in log.replans), default=0.0),
    }


def track_arc(points) -> np.ndarray:
    """(1, N) arc length [mm] along a logged track of points (N, d) [mm], chord by chord: the
    certified clearance (planner.clearance) bounds the track between samples by its chords."""
    chords = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(chords)])[None]


def score3d(log, reference, probe: ProbeModel, target_p, target_T, speed: float, field_=None) -> dict:
    """The metrics of a 3-D run (sting_sim.run3d.SimLog3D against a
    controllers.reference3d.PathReference3D), named as in 2-D: lateral error to the planned path,
    final error to the target point target_p (3,) [mm] and the heading error [rad] to the arrival
    tangent target_T (3,), |kappa| as the norm of the curvature vector, |dkappa/ds| as the norm of
    its rate over v, offset-rate violations counted per offset, and the certified clearance
    (planner's definition, distance to Avoid voxel centres, as in 2-D) when a planner.cspace3d field is given (else None)."""
    from controllers.so3 import quats_to_matrices

    lateral = reference.lateral_errors(log.p)
    final_err, k, frac = closest_approach_of(log.p, target_p)
    T = quats_to_matrices(log.quaternion)[:, :, 0]
    T_end = T[k] + frac * (T[min(k + 1, len(T) - 1)] - T[k])
    target_T = np.asarray(target_T, float)
    cos = float(T_end @ target_T) / (np.linalg.norm(T_end) * np.linalg.norm(target_T))
    kappa = np.column_stack([log.kappa1, log.kappa2])
    dkappa_ds = (np.linalg.norm(np.diff(kappa, axis=0), axis=1) / np.diff(log.t) / speed
                 if len(log.t) > 1 else np.zeros(1))
    rates = np.abs(np.concatenate([log.offset_rate1, log.offset_rate2]))
    clearance = None if field_ is None else float(field_.certified_clearance(
        track_arc(log.p), log.p[None], np.hypot(log.kappa1, log.kappa2).max(initial=0.0)[None])[0])
    return {
        **run_metrics(lateral, final_err, float(np.arccos(min(max(cos, -1.0), 1.0))), clearance,
                      np.hypot(log.kappa1, log.kappa2), dkappa_ds, rates, log.reason, probe),
        "max_abs_offset_mm": float(np.hypot(log.offset1, log.offset2).max()),
    }

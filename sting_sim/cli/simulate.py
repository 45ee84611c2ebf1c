"""`sting-sim simulate` and `sting-sim demo`: follow a plan in closed loop, score it, and write
sim.json ("sting-sim/1"), tracking.png and recording.html. Exit 0 when the run passed, 4 when it
ran but did not pass, 2 on bad input."""

import math
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from controllers.laws import DEFAULT_LAW, make_law
from controllers.reference import PathReference
from planner.cspace import build_clearance_field
from planner.curvature_path import CurvaturePath
from planner.errors import InputError
from planner.io import atomic_write_json
from planner.planfile import LoadedPlan, read_plan
from planner.probe import ProbeModel, load_probe
from planner.riskmap import load_riskmap
from sting_sim.diagram import Disturbances
from planner.bundled import DEFAULT_PROBE
from sting_sim.run import RunConfig, SimLog, simulate
from sting_sim.scoring import outside_design_range, score

SCHEMA = "sting-sim/1"
NOT_PASSED_EXIT = 4
CONVENTIONS = {
    "log": "samples at t[i], every params.period_s; x, y, theta, offset, kappa are the true values at t[i]",
    "offset_rate": "the rate [mm/s] applied from t[i] on, over [t[i], t[i+1]): "
                   "offset[i+1] = offset[i] + offset_rate[i] * (t[i+1] - t[i])",
}


def disturbances_from_args(args) -> Disturbances:
    """Validated disturbances: finite, non-negative spreads, |gain error| < 1, seed >= 0."""
    values = {"gain_error": args.gain_error, "kappa_disturbance": args.kappa_disturbance,
              "noise_mm": args.noise_mm, "noise_deg": args.noise_deg, "delay_s": args.delay}
    for name, v in values.items():
        if not math.isfinite(v):
            raise InputError(f"--{name.replace('_', '-')} must be finite, got {v}")
    for name in ("noise_mm", "noise_deg", "delay_s"):
        if values[name] < 0:
            raise InputError(f"--{name.replace('_s', '').replace('_', '-')} must be >= 0, got {values[name]}")
    if abs(args.gain_error) >= 1:
        raise InputError(f"--gain-error must lie in (-1, 1), got {args.gain_error}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    return Disturbances(seed=args.seed, **values)


def run_config_from_args(args, probe: ProbeModel) -> RunConfig:
    speed = probe.speed_mm_s if args.speed is None else args.speed
    if not (math.isfinite(speed) and speed > 0):
        raise InputError(f"--speed must be a positive number of mm/s, got {speed}")
    if args.omega is not None and not (math.isfinite(args.omega) and args.omega > 0):
        raise InputError(f"--omega must be a positive bandwidth in rad/mm, got {args.omega}")
    return RunConfig(controller=args.controller, omega=args.omega, speed=speed)


def load_plan_and_map(plan_path):
    plan = read_plan(plan_path)
    if plan.map_file is None:
        raise InputError(f"{plan_path}: the plan names no map file")
    riskmap = load_riskmap(plan.map_file)
    if riskmap.sha256() != plan.map_sha256:
        raise InputError(f"{plan.map_file} has changed since it was planned on (sha256 differs); plan again")
    return plan, riskmap


def sim_record(plan_path, plan: LoadedPlan, log: SimLog, metrics: dict, probe: ProbeModel,
               config: RunConfig, dist: Disturbances) -> dict:
    law = make_law(config.controller, config.omega)
    entry = {"t": log.t, "x": log.x, "y": log.y, "theta": log.theta, "offset": log.offset,
             "offset_rate": log.offset_rate, "kappa": log.kappa}
    record = {
        "schema": SCHEMA,
        "plan": str(plan_path),
        "units": {"length": "mm", "angle": "rad", "time": "s", "curvature": "1/mm", "offset": "mm"},
        "conventions": CONVENTIONS,
        "frame": plan.record.get("frame"),
        "log": {k: np.asarray(v).tolist() for k, v in entry.items()},
        "metrics": metrics,
        "params": {
            "speed": config.speed, "k_offset": probe.k_offset_per_mm2, "offset_max": probe.offset_max_mm,
            "offset_rate_max": probe.offset_rate_max_mm_s, "kappa_max": probe.kappa_max_per_mm,
            "gain_uncertainty": probe.gain_uncertainty, "controller": law.name, "gains": law.gains(),
            "period_s": config.period_s, "disturbances": asdict(dist), "seed": dist.seed,
            "outside_design_range": outside_design_range(dist.gain_error, dist.kappa_disturbance, probe),
            "probe": probe.name, "wall_time_s": log.wall_s,
        },
    }
    if log.measured is not None:
        record["log"]["measured"] = {k: log.measured[:, i].tolist() for i, k in enumerate(("x", "y", "theta"))}
    return record


def _candidate_lines(plan: LoadedPlan):
    rec = plan.record
    start = (rec["start"]["x"], rec["start"]["y"], rec["start"]["theta"])
    lines = []
    for c in rec["candidates"]:
        if c.get("coeffs"):
            smp = CurvaturePath(start, np.array(c["coeffs"], float), float(c["length"])).sample(1.0)
            lines.append((c["status"], smp.x, smp.y))
    return lines


def _window(plan: LoadedPlan, log: SimLog, margin=20.0):
    xs = np.concatenate([plan.record["path"]["x"], log.x])
    ys = np.concatenate([plan.record["path"]["y"], log.y])
    half = max(np.ptp(xs), np.ptp(ys)) / 2 + margin
    cx, cy = (xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2
    return cx - half, cx + half, cy - half, cy + half


def run_and_write(plan_path, out: Path, probe: ProbeModel, config: RunConfig, dist: Disturbances) -> dict:
    """Simulate the plan, write sim.json, tracking.png and recording.html; return the metrics."""
    from sting_sim import figures
    from sting_sim.recording import write_recording

    plan, riskmap = load_plan_and_map(plan_path)
    warn_if_untrackable(plan, probe)
    field_ = build_clearance_field(riskmap, probe.clearance_mm)
    reference = PathReference(plan.path)
    log = simulate(plan.path, probe, riskmap.grid, config, dist, reference)
    target = (plan.record["target"]["x"], plan.record["target"]["y"])
    theta_T = plan.record["candidates"][plan.record["selected"]]["theta_T"]
    metrics = score(log, reference, field_, probe, target, theta_T, config.speed)
    out.mkdir(parents=True, exist_ok=True)
    figures.tracking_figure(log, reference, probe, config.speed, out / "tracking.png",
                            title=f"{make_law(config.controller, config.omega).name} controller")
    write_recording(out / "recording.html", riskmap, field_, _candidate_lines(plan),
                    (np.array(plan.record["path"]["x"]), np.array(plan.record["path"]["y"])), log,
                    probe.outer_diameter_mm, _window(plan, log))
    atomic_write_json(out / "sim.json", sim_record(plan_path, plan, log, metrics, probe, config, dist))
    return metrics


def print_metrics(metrics: dict, out: Path, probe: ProbeModel) -> None:
    m = metrics
    verdict = "PASSED" if m["passed"] else "NOT PASSED"
    print(f"{verdict}: {m['end_reason']}; final position error {m['final_position_error_mm']:.3f} mm "
          f"(budget {probe.control_error_mm:g} mm), heading error {m['final_heading_error_rad']:.4f} rad")
    print(f"  tracking error max {m['max_tracking_error_mm']:.4f} mm, rms {m['rms_tracking_error_mm']:.4f} mm; "
          f"min clearance {m['min_clearance_mm']:.2f} mm")
    print(f"  max |kappa| {m['max_abs_kappa']:.5f} /mm, max |dkappa/ds| {m['max_abs_dkappa_ds']:.5f} /mm^2, "
          f"bound violations {m['bound_violations']}")
    for name in ("sim.json", "tracking.png", "recording.html"):
        print(f"wrote {out / name}")


def robust_kappa(probe: ProbeModel) -> float:
    """The largest curvature [1/mm] the controller can still reach in tissue
    `gain_uncertainty` softer, once its command is clipped for tissue that much stiffer."""
    u = probe.gain_uncertainty
    return probe.kappa_max_per_mm * (1 - u) / (1 + u)


def warn_if_untrackable(plan: LoadedPlan, probe: ProbeModel) -> None:
    peak = plan.record["candidates"][plan.record["selected"]]["max_abs_kappa"]
    if peak > robust_kappa(probe):
        print(f"sting-sim: note: the plan's peak curvature {peak:.4f} /mm exceeds {robust_kappa(probe):.4f} /mm, "
              f"the most the controller can guarantee across a +-{probe.gain_uncertainty:.0%} tissue gain; "
              f"plan with --kappa-max {robust_kappa(probe) * 0.975:.4f} for robust tracking", file=sys.stderr)


def run_simulate(args) -> int:
    probe = load_probe(args.probe or DEFAULT_PROBE)
    config = run_config_from_args(args, probe)
    dist = disturbances_from_args(args)
    out = Path(args.out)
    metrics = run_and_write(Path(args.plan), out, probe, config, dist)
    print_metrics(metrics, out, probe)
    return 0 if metrics["passed"] else NOT_PASSED_EXIT


def run_demo(args) -> int:
    """Plan the default scenario and follow it with the default controller, nominal tissue."""
    from types import SimpleNamespace

    from sting_sim.cli import plan as plan_cmd
    from planner.bundled import DEFAULT_SCENARIO

    out = Path(args.out)
    plan_args = SimpleNamespace(scenario=str(DEFAULT_SCENARIO), out=str(out), map=None,
                                probe=None, start=None, target=None, theta_range=None, weights=None,
                                kappa_max=None, method=None, optimizer=None, weights_figure=False)
    result = plan_cmd.plan_and_write(plan_args, table=False)
    if result.selected is None:
        raise InputError(f"the default scenario has no feasible path: {result.failure_summary()}")
    probe = load_probe(DEFAULT_PROBE)
    config = RunConfig(controller=DEFAULT_LAW, speed=probe.speed_mm_s)
    metrics = run_and_write(out / "plan.json", out, probe, config, Disturbances())
    print_metrics(metrics, out, probe)
    return 0 if metrics["passed"] else NOT_PASSED_EXIT


"""`sting-sim simulate` and `sting-sim demo`: follow a plan in closed loop, score it, and write
sim.json ("sting-sim/1"), tracking.png and recording.html. Exit 0 when the run passed, 4 when it
ran but did not pass, 2 on bad input."""

import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from controllers.laws import DEFAULT_LAW, make_law
from controllers.reference import PathReference
from planner.cspace import ClearanceField, build_clearance_field
from planner.errors import InputError
from planner.io import atomic_write_json, check_output_dir, output_batch
from planner.limits import (MAX_DELAY_S, MAX_KAPPA_DISTURBANCE, MAX_NOISE_DEG, MAX_NOISE_MM, MAX_OMEGA, MIN_OMEGA,
                            check_at_most)
from planner.planfile import LoadedPlan, read_plan
from planner.planfile_common import check_bounds
from planner.probe import ProbeModel, load_probe
from planner.riskmap import RiskMap, load_riskmap
from sting_sim.cli.args import check_replanning, check_seed, idle_imaging_options, parse_floats
from sting_sim.cli.notes import note_if_untrackable, note_planning_bound
from sting_sim.diagram import Disturbances
from sting_sim.live import MAX_REALTIME_RATE, MIN_REALTIME_RATE, LiveOptions
from planner.bundled import DEFAULT_PROBE
from sting_sim.run import RunConfig, SimLog, check_speed, simulate
from sting_sim.scoring import outside_design_range, score
from sting_sim.signals import sigint_deferred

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
    check_disturbances(values, args.seed)
    return Disturbances(seed=args.seed, **values)


def _option(name: str) -> str:
    """The command-line option of a disturbance key: 'delay_s' -> '--delay', 'noise_mm' -> '--noise-mm'."""
    return "--" + name.removesuffix("_s").replace("_", "-")


def check_disturbances(values: dict, seed: int) -> None:
    """InputError (naming the option) unless the disturbances of `values` (gain_error,
    kappa_disturbance [1/mm, its magnitude in 3-D], noise_mm, noise_deg, delay_s) are finite,
    the spreads non-negative, |gain error| < 1, each within its limit, and the seed valid."""
    for name, v in values.items():
        if not math.isfinite(v):
            raise InputError(f"{_option(name)} must be finite, got {v}")
    for name in ("noise_mm", "noise_deg", "delay_s"):
        if values[name] < 0:
            raise InputError(f"{_option(name)} must be >= 0, got {values[name]}")
    if abs(values["gain_error"]) >= 1:
        raise InputError(f"--gain-error must lie in (-1, 1), got {values['gain_error']}")
    check_at_most("--delay", values["delay_s"], MAX_DELAY_S, "s")
    check_at_most("|--kappa-disturbance|", abs(values["kappa_disturbance"]), MAX_KAPPA_DISTURBANCE, "/mm")
    check_at_most("--noise-mm", values["noise_mm"], MAX_NOISE_MM, "mm")
    check_at_most("--noise-deg", values["noise_deg"], MAX_NOISE_DEG, "deg")
    check_seed(seed)


@dataclass(frozen=True)
class ReplanOptions:
    """On-line replanning from the command line: the brain shift (dx, dy) [mm] the target moves
    by during insertion, replan every `every_mm` (0: the pre-operative plan), target imaging every
    `observe_every_mm` with noise `sigma_mm` per axis."""

    shift_mm: tuple[float, float] = (0.0, 0.0)
    every_mm: float = 0.0
    observe_every_mm: float = 5.0
    sigma_mm: float = 0.3
    start_from: str = "reference"  # planner.replan.ReplanSettings.start_from


def replan_options_from_args(args, config: RunConfig) -> ReplanOptions:
    """Validated replanning options (check_replanning), for a run at `config`'s speed and period;
    the imaging options are refused without --replan-every (they would do nothing)."""
    shift = (0.0, 0.0) if args.target_shift is None else parse_floats(args.target_shift, 2, "--target-shift")
    default = ReplanOptions()
    options = ReplanOptions(shift, args.replan_every, _given(args, "observe_every", default.observe_every_mm),
                            _given(args, "target_sigma", default.sigma_mm),
                            _given(args, "replan_start", default.start_from))
    check_replanning([options.every_mm], options.observe_every_mm, options.sigma_mm, config.speed, config.period_s)
    idle = idle_imaging_options(args, options.every_mm != 0)
    if idle:
        raise InputError(f"{', '.join(idle)}: only on-line replanning uses them; add --replan-every MM")
    return options


def _given(args, name: str, default):
    value = getattr(args, name, None)
    return default if value is None else value


def check_shifted_target(plan: LoadedPlan, riskmap: RiskMap, field_: ClearanceField, shift) -> None:
    """InputError unless the moved target (planned + shift) is on the map and at least D_c
    from Avoid, as the planner requires of any target."""
    x, y = plan.target[0] + shift[0], plan.target[1] + shift[1]
    grid = riskmap.grid
    if not grid.contains(x, y):
        raise InputError(f"--target-shift moves the target to ({x:g}, {y:g}) mm, outside the map "
                         f"(0..{grid.width_mm:g} x 0..{grid.height_mm:g} mm)")
    clearance = float(field_.certified_distance_at(x, y))
    if clearance < field_.clearance_mm:
        row, col = grid.pixel_index(x, y)
        where = "inside Avoid" if riskmap.avoid[row, col] else "too close to Avoid"
        raise InputError(f"--target-shift moves the target to ({x:g}, {y:g}) mm, {where}: clearance "
                         f"{clearance:.2f} mm < required {field_.clearance_mm:g} mm")


def run_config_from_args(args, probe: ProbeModel) -> RunConfig:
    speed = probe.speed_mm_s if args.speed is None else args.speed
    if not (math.isfinite(speed) and speed > 0):
        raise InputError(f"--speed must be a positive number of mm/s, got {speed}")
    check_speed(speed, RunConfig.period_s)
    if args.omega is not None and not MIN_OMEGA <= args.omega <= MAX_OMEGA:
        raise InputError(f"--omega must be a bandwidth in [{MIN_OMEGA:g}, {MAX_OMEGA:g}] rad/mm, got {args.omega}")
    return RunConfig(controller=args.controller, omega=args.omega, speed=speed,
                     fail_fast=getattr(args, "fail_fast", False))


def load_plan_and_map(plan_path):
    """The checked plan and its map, refused if the map's PNG or sidecar changed since planning
    or the plan's start or target is off the map (a hand-edited plan)."""
    plan = read_plan(plan_path)
    if plan.map_file is None:
        raise InputError(f"{plan_path}: the plan names no map file")
    riskmap = load_riskmap(plan.map_file)
    if riskmap.sha256() != plan.map_sha256:
        raise InputError(f"{plan.map_file} has changed since it was planned on (sha256 differs); plan again")
    if riskmap.sidecar_sha256() != plan.map_sidecar_sha256 or riskmap.mm_per_px != plan.map_mm_per_px:
        raise InputError(f"{plan.map_file.with_suffix('.toml')}: the map's sidecar has changed since it was "
                         f"planned on (mm_per_px {plan.map_mm_per_px:g} then, {riskmap.mm_per_px:g} now); plan again")
    for name, (x, y) in (("start", plan.path.start[:2]), ("target", plan.target)):
        if not riskmap.grid.contains(x, y):
            raise InputError(f"{plan_path}: {name} ({x:g}, {y:g}) mm is off the map")
    return plan, riskmap


def check_plan_within_probe(plan_path, plan, probe: ProbeModel) -> None:
    """InputError unless the selected path of a 2-D or 3-D plan (its exact peak |kappa| and
    |dkappa/ds|) is within the limits of the probe that is to follow it."""
    check_bounds(f"{plan_path}: the selected path", plan.peak_kappa, plan.peak_dkappa, probe.kappa_max_per_mm,
                 probe.dkappa_max_per_mm2, f"the limits of the probe {probe.name!r}")


def sim_record(plan_path, plan: LoadedPlan, log: SimLog, metrics: dict, probe: ProbeModel,
               config: RunConfig, dist: Disturbances, replanning: ReplanOptions = ReplanOptions()) -> dict:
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
            "probe": probe.name, "wall_time_s": log.wall_s, "replanning": asdict(replanning),
            "fail_fast": config.fail_fast,
        },
        "stopped_at": stopped_at_record(log),
        "target": {"planned": list(plan.target),
                   "true": [plan.target[0] + replanning.shift_mm[0], plan.target[1] + replanning.shift_mm[1]],
                   "motion": "linear in insertion depth: planned at entry, planned + shift at the planned length"},
        "replans": list(log.replans),
    }
    if log.measured is not None:
        record["log"]["measured"] = {k: log.measured[:, i].tolist() for i, k in enumerate(("x", "y", "theta"))}
    return record


def live_options_from_args(args) -> LiveOptions | None:
    """--meshcat's live view and its pace (--realtime-rate, only with --meshcat: 0 or within
    sting_sim.live's [MIN_REALTIME_RATE, MAX_REALTIME_RATE]), or None."""
    rate = getattr(args, "realtime_rate", None)
    if not getattr(args, "meshcat", False):
        if rate is not None:
            raise InputError("--realtime-rate paces the live view: it needs --meshcat")
        return None
    if rate is not None and not (rate == 0 or MIN_REALTIME_RATE <= rate <= MAX_REALTIME_RATE):
        raise InputError(f"--realtime-rate must be 0 (as fast as it runs) or within [{MIN_REALTIME_RATE:g}, "
                         f"{MAX_REALTIME_RATE:g}] times real time, got {rate}")
    return LiveOptions(1.0 if rate is None else rate)


def note_live_view(view) -> None:
    """The live view's URL, on one stderr line."""
    pace = "as fast as it runs" if view.realtime_rate == 0 else f"at {view.realtime_rate:g}x real time"
    print(f"sting-sim: meshcat: {view.url} (the run streams there {pace}; the server stops when the command "
          "ends)", file=sys.stderr, flush=True)


def stopped_at_record(log) -> dict | None:
    """sim.json's "stopped_at": where a fail-fast run stopped (the log's last sample: t [s], sample,
    quantity, value, bound, bound_name, unit, message), or None for a run that was not stopped."""
    return None if log.stopped_at is None else log.stopped_at.as_dict()


def note_if_stopped(log) -> None:
    """One stderr line when a fail-fast run stopped beyond the probe's limits."""
    if log.stopped_at is not None:
        print(f"sting-sim: fail-fast: {log.stopped_at.message}; the run stopped there (outputs up to it, "
              f"\"stopped_at\" in the run's JSON)", file=sys.stderr)


def _candidate_lines(plan: LoadedPlan):
    lines = []
    for status, path in plan.candidates:
        smp = path.sample(1.0)
        lines.append((status, smp.x, smp.y))
    return lines


def _window(sampled_xy, log: SimLog | None, grid, margin_mm: float = 5.0):
    """(x0, x1, y0, y1) [mm] the recording frames: the whole map, the planned path and the
    executed one (which may leave the map; none before the run), with a margin."""
    xs = np.concatenate([[0.0, grid.width_mm], sampled_xy[0], log.x if log is not None else []])
    ys = np.concatenate([[0.0, grid.height_mm], sampled_xy[1], log.y if log is not None else []])
    return xs.min() - margin_mm, xs.max() + margin_mm, ys.min() - margin_mm, ys.max() + margin_mm


@dataclass(frozen=True)
class SimRun:
    """A finished closed-loop run of a plan, with everything its outputs are drawn from."""

    plan: LoadedPlan
    riskmap: RiskMap
    field_: ClearanceField
    reference: PathReference
    log: SimLog
    metrics: dict
    probe: ProbeModel
    config: RunConfig
    dist: Disturbances
    replanning: ReplanOptions = ReplanOptions()


def run_plan(plan_path, probe: ProbeModel, config: RunConfig, dist: Disturbances,
             replanning: ReplanOptions = ReplanOptions(), live: LiveOptions | None = None) -> SimRun:
    """Check the plan and its map (and that the moved target is reachable ground), simulate the
    selected path, replanning on line if asked, and score the run against the true target at
    arrival, planned + shift (writes nothing). With `live`, the run streams to a Meshcat server
    started once the plan is checked (its URL on stderr)."""
    from sting_sim.replanning import make_setup, query_from_plan

    plan, riskmap = load_plan_and_map(plan_path)
    check_plan_within_probe(plan_path, plan, probe)
    note_if_untrackable(plan.peak_kappa, probe)
    field_ = build_clearance_field(riskmap, probe.clearance_mm)
    check_shifted_target(plan, riskmap, field_, replanning.shift_mm)
    reference = PathReference(plan.path)
    setup = make_setup(query_from_plan(plan.record, plan.theta_T), riskmap, field_, probe, plan.path, plan.theta_T,
                       replanning.shift_mm, replanning.every_mm, replanning.observe_every_mm, replanning.sigma_mm,
                       dist.seed, replanning.start_from)
    view = None
    if live is not None:
        from sting_sim.live import live_view_2d

        view = live_view_2d(live, riskmap, field_, _candidate_lines(plan), plan.sampled_xy,
                            _window(plan.sampled_xy, None, riskmap.grid), probe.outer_diameter_mm)
        note_live_view(view)
    with sigint_deferred() as stop:  # Ctrl-C ends the run at its next step (run.advance), never inside Drake
        log = simulate(plan.path, probe, riskmap.grid, config, dist, reference, setup, view)
    if stop.is_set():
        raise KeyboardInterrupt
    theta_T = next((r["theta_T"] for r in reversed(log.replans) if r["status"] == "replanned"), plan.theta_T)
    metrics = score(log, reference, field_, probe, setup.motion.final, theta_T, config.speed)
    return SimRun(plan, riskmap, field_, reference, log, metrics, probe, config, dist, replanning)


def write_sim(run: SimRun, folder: Path, plan_name) -> None:
    """Write sim.json (recording `plan_name` as the plan followed), tracking.png and recording.html."""
    from sting_sim import figures
    from sting_sim.recording import write_recording

    config, log = run.config, run.log
    figures.tracking_figure(log, run.reference, run.probe, config.speed, folder / "tracking.png",
                            title=f"{make_law(config.controller, config.omega).name} controller")
    target_at = None
    if any(run.replanning.shift_mm) or run.replanning.every_mm > 0:
        from planner.replan import TargetMotion

        motion = TargetMotion(tuple(run.plan.target), run.replanning.shift_mm, run.plan.path.length)
        target_at = lambda t: motion.position(t * config.speed)  # noqa: E731
    write_recording(folder / "recording.html", run.riskmap, run.field_, _candidate_lines(run.plan),
                    run.plan.sampled_xy, log, run.probe.outer_diameter_mm,
                    _window(run.plan.sampled_xy, log, run.riskmap.grid), target_at)
    atomic_write_json(folder / "sim.json", sim_record(plan_name, run.plan, log, run.metrics, run.probe, config,
                                                      run.dist, run.replanning))


def print_metrics(metrics: dict, out: Path, probe: ProbeModel,
                  outputs=("sim.json", "tracking.png", "recording.html")) -> None:
    m = metrics
    verdict = "PASSED" if m["passed"] else "NOT PASSED"
    print(f"{verdict}: {m['end_reason']}; final position error {m['final_position_error_mm']:.3f} mm "
          f"(budget {probe.control_error_mm:g} mm), heading error {m['final_heading_error_rad']:.4f} rad")
    print(f"  tracking error max {m['max_tracking_error_mm']:.4f} mm, rms {m['rms_tracking_error_mm']:.4f} mm; "
          f"min clearance {m['min_clearance_mm']:.2f} mm")
    print(f"  max |kappa| {m['max_abs_kappa']:.5f} /mm, max |dkappa/ds| {m['max_abs_dkappa_ds']:.5f} /mm^2, "
          f"bound violations {m['bound_violations']}")
    if m.get("replans") or m.get("replans_kept"):
        print(f"  replanned {m['replans']} times; {m['replans_kept']} more times no new path was feasible and "
              f"the current one was kept; longest replan {m['max_replan_time_s'] * 1e3:.1f} ms")
    for name in outputs:
        print(f"wrote {out / name}")


def run_simulate(args) -> int:
    out = Path(args.out)
    check_output_dir(out)
    probe = load_probe(args.probe or DEFAULT_PROBE)
    config = run_config_from_args(args, probe)
    dist = disturbances_from_args(args)
    replanning = replan_options_from_args(args, config)
    run = run_plan(Path(args.plan), probe, config, dist, replanning, live_options_from_args(args))
    with output_batch(out) as batch:
        write_sim(run, batch.dir, args.plan)
    note_if_stopped(run.log)
    print_metrics(run.metrics, out, probe)
    return 0 if run.metrics["passed"] else NOT_PASSED_EXIT


def run_demo(args) -> int:
    """Plan the default scenario and follow it with the default controller, nominal tissue; all
    five files are moved into --out together."""
    from types import SimpleNamespace

    from sting_sim.cli import plan as plan_cmd
    from planner.bundled import DEFAULT_SCENARIO

    out = Path(args.out)
    check_output_dir(out)
    live = live_options_from_args(args)
    plan_args = SimpleNamespace(scenario=str(DEFAULT_SCENARIO), out=str(out), map=None,
                                probe=None, start=None, target=None, theta_range=None, weights=None,
                                kappa_max=None, method=None, optimizer=None, weights_figure=False)
    planned = plan_cmd.plan_and_report(plan_args, table=False)
    if planned.result.selected is None:
        raise InputError(f"the default scenario has no feasible path: {planned.result.failure_summary()}")
    probe = load_probe(DEFAULT_PROBE)
    config = RunConfig(controller=DEFAULT_LAW, speed=probe.speed_mm_s)
    with output_batch(out) as batch:
        names = plan_cmd.write_outputs(planned, batch, weights_figure=False)
        run = run_plan(batch.dir / "plan.json", probe, config, Disturbances(), live=live)
        write_sim(run, batch.dir, out / "plan.json")
    for name in names:
        print(f"wrote {out / name}")
    note_planning_bound(planned.result.query.kappa_max, planned.workspace.probe)
    print_metrics(run.metrics, out, probe)
    return 0 if run.metrics["passed"] else NOT_PASSED_EXIT

"""`sting-sim simulate3d` and `sting-sim demo3d`: follow a 3-D plan (plan3d.json) in the 3-D
closed loop, score it, and write sim3d.json ("sting-sim3d/1"), tracking3d.png and
recording3d.html. Exit 0 when the run passed, 4 when it ran but did not pass, 2 on bad input."""

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from controllers.laws3d import make_law3d
from controllers.reference3d import PathReference3D
from planner.bundled import DEFAULT_PROBE
from planner.errors import InputError
from planner.io import atomic_write_json, check_output_dir, output_batch
from planner.limits import check_registration
from planner.planfile3d import LoadedPlan3D, read_plan3d
from planner.probe import ProbeModel, load_probe
from planner.volume import RiskVolume, load_risk_volume
from sting_sim.cli.args import parse_floats
from sting_sim.cli.notes import note_if_untrackable, note_planning_bound
from sting_sim.cli.simulate import (NOT_PASSED_EXIT, check_disturbances, check_plan_within_probe,
                                    live_options_from_args, note_if_stopped, note_live_view, print_metrics,
                                    run_config_from_args, stopped_at_record)
from sting_sim.diagram import Disturbances3D
from sting_sim.live import LiveOptions
from sting_sim.run import RunConfig
from sting_sim.run3d import SimLog3D, follow_path3d
from sting_sim.scoring import outside_design_range
from sting_sim.signals import sigint_deferred

SCHEMA = "sting-sim3d/1"
OUTPUTS = ("sim3d.json", "tracking3d.png", "recording3d.html")
CONVENTIONS = {
    "log": "samples at t[i], every params.period_s; p, quaternion (w, x, y, z of R = [T N1 N2]), offsets and "
           "kappa1, kappa2 (body frame) are the true values at t[i]",
    "offset_rate": "the rates [mm/s] applied from t[i] on, over [t[i], t[i+1])",
}


def disturbances3d_from_args(args) -> Disturbances3D:
    """Validated 3-D disturbances from the command line (see checked_disturbances3d)."""
    kappa_d = parse_floats(args.kappa_disturbance, 2, "--kappa-disturbance") if args.kappa_disturbance is not None else (0.0, 0.0)
    registration = parse_floats(args.registration, 6, "--registration") if args.registration is not None else (0.0,) * 6
    return checked_disturbances3d(args.gain_error, kappa_d, args.noise_mm, args.noise_deg, args.delay, registration,
                                  args.seed)


def checked_disturbances3d(gain_error: float, kappa_disturbance, noise_mm: float, noise_deg: float, delay_s: float,
                           registration, seed: int) -> Disturbances3D:
    """Validated 3-D disturbances: the 2-D checks (the additive curvature (2,) [1/mm] by its
    magnitude) and a registration error (dx, dy, dz [mm], rx, ry, rz [rad]) within the
    tracker-noise limits; InputError naming the command-line option otherwise."""
    kappa_d = tuple(map(float, kappa_disturbance))
    values = {"gain_error": gain_error, "kappa_disturbance": math.hypot(*kappa_d),
              "noise_mm": noise_mm, "noise_deg": noise_deg, "delay_s": delay_s}
    check_disturbances(values, seed)
    registration = tuple(map(float, registration))
    check_registration(math.hypot(*registration[:3]), math.hypot(*registration[3:]))  # (hypot: no overflow warning)
    return Disturbances3D(gain_error=gain_error, kappa_disturbance=kappa_d, noise_mm=noise_mm,
                          noise_deg=noise_deg, delay_s=delay_s, initial_error=registration, seed=seed)


def load_plan_and_volume(plan_path) -> tuple[LoadedPlan3D, RiskVolume]:
    """The checked 3-D plan and its volume, refused if the volume changed since planning."""
    plan = read_plan3d(plan_path)
    if plan.volume_file is None:
        raise InputError(f"{plan_path}: the plan names no volume file")
    volume = load_risk_volume(plan.volume_file)
    if volume.sha256() != plan.volume_sha256:
        raise InputError(f"{plan.volume_file} has changed since it was planned in (sha256 differs); plan again")
    _check_inside(plan_path, volume, {"start.p": plan.path.p0, "target.p": plan.target_p})
    return plan, volume


def _check_inside(plan_path, volume: RiskVolume, points: dict) -> None:
    """InputError unless each named world point [mm] lies inside the volume (a hand-edited plan)."""
    grid = volume.grid
    for name, p in points.items():
        if not grid.contains(np.asarray(p, float)[None])[0]:
            raise InputError(f"{plan_path}: {name} ({', '.join(f'{v:g}' for v in p)}) mm is outside the volume")


@dataclass(frozen=True)
class SimRun3D:
    """A finished 3-D closed-loop run of a plan, with everything its outputs are drawn from."""

    plan: LoadedPlan3D
    volume: RiskVolume
    reference: PathReference3D
    log: SimLog3D
    metrics: dict
    probe: ProbeModel
    config: RunConfig
    dist: Disturbances3D
    anatomy: object = None  # sting_sim.anatomy3d.Anatomy, when a live view built it


def run_plan3d(plan_path, probe: ProbeModel, config: RunConfig, dist: Disturbances3D, field_=None,
               live: LiveOptions | None = None, anatomy=None) -> SimRun3D:
    """Check the plan and its volume, follow the selected path in the 3-D loop and score it against
    the target (writes nothing). `field_`: the volume's clearance field if already built. With
    `live`, the run streams to a Meshcat server started once the plan is checked (its URL on
    stderr), drawing `anatomy` (the volume's meshes, built if not given)."""
    from planner.cspace3d import build_clearance_field_3d

    plan, volume = load_plan_and_volume(plan_path)
    check_plan_within_probe(plan_path, plan, probe)
    note_if_untrackable(plan.peak_kappa, probe)
    field_ = field_ or build_clearance_field_3d(volume, probe.clearance_mm)
    view = None
    if live is not None:
        from planner.planfile import PATH_SPACING_MM
        from sting_sim.live import live_view_3d

        view = live_view_3d(live, volume, plan.path.sample(PATH_SPACING_MM).p, probe.outer_diameter_mm, anatomy)
        note_live_view(view)
    with sigint_deferred() as stop:  # Ctrl-C ends the run at its next step (run.advance), never inside Drake
        reference, log, metrics = follow_path3d(plan.path, volume, field_, probe, config, dist, plan.target_p, view)
    if stop.is_set():
        raise KeyboardInterrupt
    return SimRun3D(plan, volume, reference, log, metrics, probe, config, dist,
                    view.anatomy if view is not None else anatomy)


def sim3d_record(plan_name, run: SimRun3D) -> dict:
    law, probe, config, dist = make_law3d(run.config.controller, run.config.omega), run.probe, run.config, run.dist
    record = {
        "schema": SCHEMA, "plan": str(plan_name),
        "units": {"length": "mm", "angle": "rad", "time": "s", "curvature": "1/mm", "offset": "mm"},
        "conventions": CONVENTIONS, "frame": run.plan.record.get("frame"),
        "log": run.log.as_dict(),
        "metrics": run.metrics,
        "params": {
            "speed": config.speed, "k_offset": probe.k_offset_per_mm2, "offset_max": probe.offset_max_mm,
            "offset_rate_max": probe.offset_rate_max_mm_s, "kappa_max": probe.kappa_max_per_mm,
            "gain_uncertainty": probe.gain_uncertainty, "controller": law.name, "gains": law.gains(),
            "period_s": config.period_s,
            "disturbances": asdict(dist), "seed": dist.seed,
            "outside_design_range": outside_design_range(dist.gain_error, math.hypot(*dist.kappa_disturbance), probe),
            "probe": probe.name, "wall_time_s": run.log.wall_s, "fail_fast": config.fail_fast,
        },
        "stopped_at": stopped_at_record(run.log),
        "target": {"p": run.plan.target_p.tolist()},
    }
    if run.log.measured is not None:
        record["log"]["measured"] = run.log.measured.tolist()
    return record


def write_sim3d(run: SimRun3D, folder: Path, plan_name, anatomy=None) -> None:
    """Write sim3d.json (recording `plan_name` as the plan followed), tracking3d.png and recording3d.html."""
    from sting_sim import figures3d, scene3d

    law = make_law3d(run.config.controller, run.config.omega)
    figures3d.tracking3d_figure(run.log, run.reference, run.probe, run.config.speed, folder / "tracking3d.png",
                                title=f"{law.name} controller, 3-D")
    scene3d.write_recording3d_html(folder / "recording3d.html", run.volume, run.reference.p, run.log.t, run.log.p,
                                   run.log.quaternion, run.probe.outer_diameter_mm, anatomy=anatomy)
    atomic_write_json(folder / "sim3d.json", sim3d_record(plan_name, run))


def run_simulate3d(args) -> int:
    out = Path(args.out)
    check_output_dir(out)
    probe = load_probe(args.probe or DEFAULT_PROBE)
    config = run_config_from_args(args, probe)
    run = run_plan3d(Path(args.plan), probe, config, disturbances3d_from_args(args), live=live_options_from_args(args))
    with output_batch(out) as batch:
        write_sim3d(run, batch.dir, args.plan, run.anatomy)
    note_if_stopped(run.log)
    print_metrics(run.metrics, out, probe, OUTPUTS)
    return 0 if run.metrics["passed"] else NOT_PASSED_EXIT


def run_demo3d(args) -> int:
    """Plan default3d and follow it with the default controller, nominal tissue; all six files
    are moved into --out together (the brain meshes are built once for both scenes)."""
    from types import SimpleNamespace

    from sting_sim.anatomy3d import anatomy_meshes
    from sting_sim.cli import plan3d as plan3d_cmd

    out = Path(args.out)
    check_output_dir(out)
    live = live_options_from_args(args)
    plan_args = SimpleNamespace(scenario="default3d", volume=None, probe=None, start=None, target=None,
                                start_kappa=None, target_kappa=None, cone=None, count=None, kappa_max=None,
                                weights=None, method=None)
    ws, query = plan3d_cmd.prepare(plan_args)
    result = plan3d_cmd.plan(query, ws)
    print(plan3d_cmd.summary(result))
    if result.selected is None:
        raise InputError(f"default3d has no feasible path: {result.failure_summary()}")
    probe = ws.probe
    config = RunConfig(speed=probe.speed_mm_s)
    anatomy = anatomy_meshes(ws.volume)
    with output_batch(out) as batch:
        names = plan3d_cmd.write_outputs(ws, result, batch, anatomy)
        run = run_plan3d(batch.dir / "plan3d.json", probe, config, Disturbances3D(), ws.field, live, anatomy)
        write_sim3d(run, batch.dir, out / "plan3d.json", anatomy)
    for name in names:
        print(f"wrote {out / name}")
    note_planning_bound(query.kappa_max, ws.probe)
    print_metrics(run.metrics, out, probe, OUTPUTS)
    return 0 if run.metrics["passed"] else NOT_PASSED_EXIT

"""`sting-sim montecarlo`: N plan-then-follow runs per controller under drawn uncertainty; writes
runs.csv, summary.json and montecarlo.png. Exit 0 when all runs finished, 130 when Ctrl-C stopped
it (the finished runs are kept and summarised), 2 on bad input."""

import csv
import io
import math
from dataclasses import asdict
from pathlib import Path

from threadpoolctl import threadpool_limits
from tqdm import tqdm

from controllers.laws import DEFAULT_LAW, DEFAULT_PERIOD_S, LAWS
from planner.errors import InputError
from planner.io import atomic_write_bytes, atomic_write_json, check_output_dir, output_batch
from planner.limits import MAX_JOBS, MAX_RUNS, check_at_most
from planner.bundled import resolve_scenario
from planner.replan import TargetImaging
from planner.workspace import Workspace, plan
from planner.workspace3d import Workspace3D
from sting_sim import montecarlo as mc
from sting_sim.cli.args import check_replanning, check_seed, idle_imaging_options
from sting_sim.signals import sigint_deferred

from sting_sim.cli import INTERRUPTED_EXIT


def _check_args(args) -> list[str]:
    if args.runs < 1:
        raise InputError(f"--runs must be at least 1, got {args.runs}")
    check_at_most("--runs", args.runs, MAX_RUNS)
    check_seed(args.seed)
    if args.jobs < 1:
        raise InputError(f"--jobs must be at least 1, got {args.jobs}")
    check_at_most("--jobs", args.jobs, MAX_JOBS)
    if args.scheduler is not None and not args.scheduler.strip():
        raise InputError("--scheduler needs an address, e.g. tcp://host:8786")
    controllers = args.controller or [DEFAULT_LAW]
    for c in controllers:
        if c not in LAWS:
            raise InputError(f"unknown controller {c!r}; choose from {', '.join(LAWS)}")
    if getattr(args, "replan", False):
        raise InputError("--replan is now --oracle-preop (plan each run to its shifted target before insertion); "
                         "on-line replanning is --replan-every MM")
    return list(dict.fromkeys(controllers))


def replan_arms(args, speed_mm_s: float, period_s: float = DEFAULT_PERIOD_S) -> tuple[list[float], float, float]:
    """The --replan-every values (default [0]: the pre-operative plan), --observe-every and
    --target-sigma [mm], checked as simulate checks them (check_replanning) for runs at
    `speed_mm_s` and `period_s`, and refused when no arm replans on line (they would do nothing)."""
    everies = [0.0] if not getattr(args, "replan_every", None) else args.replan_every
    observe = TargetImaging.every_mm if getattr(args, "observe_every", None) is None else args.observe_every
    sigma = TargetImaging.sigma_mm if getattr(args, "target_sigma", None) is None else args.target_sigma
    check_replanning(everies, observe, sigma, speed_mm_s, period_s)
    idle = idle_imaging_options(args, any(everies))
    if idle:
        raise InputError(f"{', '.join(idle)}: only on-line replanning uses them; add an arm with --replan-every MM")
    return list(dict.fromkeys(float(e) for e in everies)), float(observe), float(sigma)


def is_3d(scenario) -> bool:
    """True for a 3-D scenario file (schema sting-scenario3d/1) or bundled name."""
    from planner.io import read_toml
    from planner.scenario3d import SCHEMA as SCHEMA_3D

    return read_toml(resolve_scenario(scenario), "scenario").get("schema") == SCHEMA_3D


def prepare(args):
    """(workspace, spreads, selected candidate, controllers, (replan-every arms, observe-every,
    target-sigma)) from the command line, every option checked before planning; a Workspace3D for
    a 3-D scenario."""
    controllers = _check_args(args)
    if is_3d(args.scenario):
        _refuse_replanning_options_3d(args)
        ws = Workspace3D.from_scenario(args.scenario)
    else:
        ws = Workspace.from_scenario(args.scenario)
    scenario = ws.scenario
    overrides = {name: getattr(args, name, None) for name in mc.SPREAD_NAMES}
    spreads = mc.spreads_from(scenario.montecarlo, overrides, str(args.scenario))
    arms = replan_arms(args, ws.probe.speed_mm_s)
    with threadpool_limits(limits=1):  # as in the workers: see sting_sim.montecarlo
        chosen = plan(ws.query(), ws).selected_candidate
    if chosen is None:
        raise InputError(f"{args.scenario}: no feasible path to follow")
    return ws, spreads, chosen, controllers, arms


def _refuse_replanning_options_3d(args) -> None:
    """InputError for the options of on-line replanning, which a 3-D study does not have yet."""
    given = [option for option, value in (("--oracle-preop", getattr(args, "oracle_preop", False)),
                                          ("--replan-every", any(getattr(args, "replan_every", None) or ())))
             if value] + idle_imaging_options(args, False)
    if given:
        raise InputError(f"{args.scenario} is a 3-D scenario: its study follows the pre-operative plan "
                         f"({', '.join(given)}: on-line replanning is 2-D only)")


def write_csv(path: Path, rows: list[dict]) -> None:
    columns = list(dict.fromkeys(k for r in rows for k in r if not k.startswith("_")))  # "_": summary only
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_bytes(path, buf.getvalue().encode())


def print_summary(summary: dict) -> None:
    print(f"{'arm':24s} {'runs':>5s} {'passed':>7s} {'success':>8s} {'Wilson 95 %':>16s} "
          f"{'final err p50/p95':>18s} {'track p95':>10s} {'clear p5':>9s} {'violating':>9s}")
    for name, s in summary.items():
        pct = s["percentiles"]

        def get(key, p):
            return pct[key][p] if pct[key] else math.nan

        rate = s["success_rate"] if s["success_rate"] is not None else math.nan
        print(f"{name:24s} {s['runs']:5d} {s['passed']:7d} {rate:8.1%} "
              f"[{s['wilson95'][0]:6.1%}, {s['wilson95'][1]:6.1%}] "
              f"{get('final_position_error_mm', 'p50'):8.2f}/{get('final_position_error_mm', 'p95'):.2f} mm "
              f"{get('max_tracking_error_mm', 'p95'):7.2f} mm {get('min_clearance_mm', 'p5'):6.2f} mm "
              f"{s['runs_with_bound_violations']:9d}"
              + (f"  replan p95 {s['replan_time_s']['p95'] * 1e3:.1f} ms" if s.get("replan_time_s") else ""))


def run(args) -> int:
    out = Path(args.out)
    check_output_dir(out)
    ws, spreads, chosen, controllers, (everies, observe, sigma) = prepare(args)
    if args.scheduler:
        mc.connect(args.scheduler).close()  # fail fast, before any work, if it is unreachable
    replan_start = getattr(args, "replan_start", None) or "reference"
    if isinstance(ws, Workspace3D):
        tasks = mc.make_tasks_3d(ws.scenario.path, spreads, chosen, args.runs, args.seed, controllers)
    else:
        tasks = mc.make_tasks(ws.scenario, spreads, chosen, args.runs, args.seed, controllers, args.oracle_preop,
                              everies, observe, sigma, replan_start)
    arms = list(dict.fromkeys(t.arm for t in tasks))
    with sigint_deferred() as stop:  # from here on Ctrl-C only stops the study: what finished is written
        with tqdm(total=len(tasks), unit="run", desc="montecarlo", disable=args.quiet) as bar:
            rows, interrupted = mc.execute(tasks, args.jobs, args.scheduler, bar.update, stop)
        if interrupted:
            print(f"interrupted: keeping the {len(rows)} finished of {len(tasks)} runs")
        summary = {"schema": mc.SCHEMA, "scenario": str(args.scenario), "seed": args.seed, "runs": args.runs,
                   "controllers": controllers, "oracle_preop": args.oracle_preop, "replan_every_mm": everies,
                   "observe_every_mm": observe, "target_sigma_mm": sigma,
                   "replan_start": replan_start,
                   "arms": [{"name": t.arm, "controller": t.controller, "replan_every_mm": t.replan_every_mm,
                             "oracle_preop": t.oracle_preop} for t in {t.arm: t for t in tasks}.values()],
                   "spreads": asdict(spreads), "completed": len(rows), "interrupted": interrupted,
                   "per_controller": mc.summarise(rows, arms)}
        names = write_outputs(rows, summary, out, ws.probe.control_error_mm)
    print_summary(summary["per_controller"])
    for name in names:
        print(f"wrote {out / name}")
    return INTERRUPTED_EXIT if interrupted or stop.is_set() else 0


def write_outputs(rows: list[dict], summary: dict, out: Path, budget_mm: float) -> list[str]:
    """runs.csv and montecarlo.png (when a run finished; final errors against the control-error
    budget [mm]) and summary.json, moved into `out` together; returns their names."""
    from sting_sim import figures

    with output_batch(out) as batch:
        names = []
        if rows:
            write_csv(batch.dir / "runs.csv", rows)
            figures.montecarlo_figure(rows, summary["per_controller"], batch.dir / "montecarlo.png", budget_mm)
            names += ["runs.csv", "montecarlo.png"]
        atomic_write_json(batch.dir / "summary.json", summary)
    return names + ["summary.json"]

"""`sting-sim plan3d`: plan a 3-D scenario (or a volume/start/target), print the fan's outcome,
write plan3d.json, plan3d.png and plan3d.html. Exit 0 with a selected path, 3 when no candidate is
feasible, 2 on bad input."""

import sys
import time
from pathlib import Path

import numpy as np

from planner.errors import InputError
from planner.io import atomic_write_json, check_output_dir, output_batch
from planner.names import FEASIBLE
from planner.path3d import sample_paths_3d
from planner.planfile3d import plan3d_record
from planner.workspace import plan
from planner.workspace3d import Workspace3D
from sting_sim.cli.args import parse_floats
from sting_sim.cli.notes import note_planning_bound
from sting_sim.cli.plan import NO_FEASIBLE_EXIT

DRAW_SPACING_MM = 1.0  # candidates drawn as polylines of 1 mm segments


def prepare(args):
    """The workspace and the validated query of the command line (its numbers are parsed first,
    so that a typo is reported before the volume is loaded)."""
    if not (args.scenario or (args.volume and args.start and args.target)):
        raise InputError("plan3d needs --scenario FILE, or --volume, --start and --target")
    start = parse_floats(args.start, 6, "--start (X,Y,Z,DX,DY,DZ)") if args.start is not None else None
    changes = dict(
        start_p=start[:3] if start else None, start_direction=start[3:] if start else None,
        target_p=parse_floats(args.target, 3, "--target") if args.target is not None else None,
        start_kappa=parse_floats(args.start_kappa, 2, "--start-kappa") if args.start_kappa is not None else None,
        target_kappa=parse_floats(args.target_kappa, 2, "--target-kappa") if args.target_kappa is not None else None,
        cone_deg=parse_floats(args.cone, 1, "--cone")[0] if args.cone is not None else None,
        count=_count(args.count) if args.count is not None else None,
        kappa_max=parse_floats(args.kappa_max, 1, "--kappa-max")[0] if args.kappa_max is not None else None,
        weights=parse_floats(args.weights, 3, "--weights") if args.weights is not None else None,
        method=args.method)
    if args.scenario:
        ws = Workspace3D.from_scenario(args.scenario, volume_path=args.volume, probe_path=args.probe)
    else:
        ws = Workspace3D.from_files(args.volume, args.probe)
    return ws, ws.query(**changes)


def _count(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise InputError(f"--count must be an integer, got {text!r}") from None


def summary(result) -> str:
    counts = {}
    for c in result.candidates:
        counts[(c.stage, c.status)] = counts.get((c.stage, c.status), 0) + 1
    text = ", ".join(f"{n} {status} ({stage})" for (stage, status), n in sorted(counts.items()))
    rescued = sum(c.status == FEASIBLE and c.stage != "cubic" for c in result.candidates)
    chosen = result.selected_candidate
    head = f"{len(result.candidates)} arrival directions: {text}"
    if chosen is None:
        return head
    return (f"{head}; {rescued} feasible only through the obstacle cost.\nSelected #{result.selected}: "
            f"direction ({', '.join(f'{v:.3f}' for v in chosen.direction)}), order {chosen.order}, "
            f"length {chosen.length:.1f} mm, min clearance {chosen.min_clearance_mm:.2f} mm, risk {chosen.risk:.1f}, "
            f"max|kappa| {chosen.max_abs_kappa:.5f} /mm, max|dkappa/ds| {chosen.max_abs_dkappa:.6f} /mm^2")


def write_outputs(ws: Workspace3D, result, batch, anatomy=None) -> list[str]:
    """plan3d.json, plan3d.png and plan3d.html into the batch folder; the file names. `anatomy`:
    the volume's brain meshes if already built (sting_sim.anatomy3d.anatomy_meshes)."""
    from sting_sim import figures3d, scene3d

    q = result.query
    record = {**plan3d_record(result, ws.volume, ws.probe, ws.name), "run_id": batch.run_id}
    drawn = [c for c in result.candidates if c.path is not None]
    items = list(zip(_polylines([c.path for c in drawn]), [c.status for c in drawn]))
    chosen = result.selected_candidate
    selected = None if chosen is None else drawn.index(chosen)
    smp = None if chosen is None else chosen.path.sample(DRAW_SPACING_MM / 4)
    figures3d.plan3d_figure(
        ws.volume, None if smp is None else smp.s, None if smp is None else smp.p,
        None if smp is None else np.column_stack([smp.kappa1, smp.kappa2]), items, q.start_p, q.target_p,
        batch.dir / "plan3d.png", title=f"{ws.name}: 3-D plan, {q.method} method", kappa_max=q.kappa_max,
        dkappa=None if smp is None else np.column_stack([np.gradient(smp.kappa1, smp.s), np.gradient(smp.kappa2, smp.s)]),
        dkappa_max=q.dkappa_max, run_id=batch.run_id)
    scene3d.write_plan3d_html(batch.dir / "plan3d.html", ws.volume, items, selected, q.start_p, q.target_p, anatomy)
    atomic_write_json(batch.dir / "plan3d.json", record)
    return ["plan3d.json", "plan3d.png", "plan3d.html"]


def _polylines(paths) -> list[np.ndarray]:
    """Each 3-D path sampled every <= DRAW_SPACING_MM, in one batched integration."""
    if not paths:
        return []
    _, points, _ = sample_paths_3d(paths, DRAW_SPACING_MM)
    return list(points)  # rows padded with their end point: harmless in a drawing


def plan_and_write(args):
    """Check --out, plan, print, and move the outputs into --out together; the workspace and result."""
    out = Path(args.out)
    check_output_dir(out)
    t0 = time.perf_counter()
    ws, query = prepare(args)
    t_ws = time.perf_counter() - t0
    result = plan(query, ws)
    print(summary(result))
    with output_batch(out) as batch:
        names = write_outputs(ws, result, batch)
    for name in names:
        print(f"wrote {out / name}")
    note_planning_bound(query.kappa_max, ws.probe)  # last: bad input gets its one line alone
    times = {"workspace": t_ws, **result.timings_s}
    print("times [s]: " + ", ".join(f"{k} {v:.3f}" for k, v in times.items()))
    return ws, result


def run(args) -> int:
    _, result = plan_and_write(args)
    if result.selected is None:
        print(f"sting-sim: {result.failure_summary()}", file=sys.stderr)
        return NO_FEASIBLE_EXIT
    return 0

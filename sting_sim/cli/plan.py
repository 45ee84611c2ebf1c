"""`sting-sim plan`: plan a scenario (or a map/start/target), print the candidates, write
plan.json and plan.png. Exit 0 with a selected path, 3 when no candidate is feasible. With
--entry-span and --entry-step, the entry point is searched along the brain outline as well
(planner.entry)."""

import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from planner.errors import InputError
from planner.io import Batch, atomic_write_json, check_output_dir, output_batch
from planner.names import FEASIBLE
from planner.planfile import plan_record
from planner.fan import PlanQuery, PlanResult
from planner.scenario import linspace_thetas
from planner.workspace import Workspace, plan
from sting_sim.cli.args import parse_floats
from sting_sim.cli.notes import note_planning_bound

if TYPE_CHECKING:
    from planner.entry import EntryResult  # the entry search's module loads only for an entry search

NO_FEASIBLE_EXIT = 3


def parse_theta_range(text: str, what: str = "--theta-range") -> tuple[float, ...]:
    """'A:B:N' -> N headings from A to B [rad]."""
    parts = text.split(":")
    if len(parts) != 3:
        raise InputError(f"{what} needs A:B:N, got {text!r}")
    a, b = parse_floats(f"{parts[0]},{parts[1]}", 2, what)
    try:
        n = int(parts[2])
    except ValueError:
        raise InputError(f"{what}: N must be an integer, got {parts[2]!r}") from None
    try:
        return linspace_thetas(a, b, n)
    except InputError as exc:
        raise InputError(f"{what}: {exc}") from None


def prepare(args) -> tuple[Workspace, PlanQuery]:
    """The workspace and the validated query of the command line: a scenario (a file or a
    bundled name) with overrides, or --map, --start and --target."""
    if args.scenario:
        ws = Workspace.from_scenario(args.scenario, map_path=args.map, probe_path=args.probe)
    elif args.map and args.start and args.target:
        ws = Workspace.from_files(args.map, args.probe)
    else:
        raise InputError("plan needs --scenario FILE, or --map, --start and --target")
    query = ws.query(
        start=parse_floats(args.start, 4, "--start") if args.start is not None else None,
        target=parse_floats(args.target, 3, "--target") if args.target is not None else None,
        thetas=parse_theta_range(args.theta_range) if args.theta_range is not None else None,
        weights=parse_floats(args.weights, 3, "--weights") if args.weights is not None else None,
        kappa_max=parse_floats(args.kappa_max, 1, "--kappa-max")[0] if args.kappa_max is not None else None,
        method=args.method, optimizer=args.optimizer)
    return ws, query


def format_table(result: PlanResult) -> str:
    head = f"{'':2s}{'#':>3s} {'theta_T':>8s} {'ord':>3s} {'stage':>11s} {'length':>7s} {'clear':>6s} " \
           f"{'risk':>6s} {'max|k|':>8s} {'max|dk|':>8s} {'cost':>6s}  status"
    lines = [head, "   " + " " * 5 + "[rad]" + " " * 20 + "[mm]   [mm]   [mm]   [1/mm] [1/mm^2]"]
    for i, c in enumerate(result.candidates):
        mark = "*" if i == result.selected else " "

        def f(v, fmt):
            return format(v, fmt) if v is not None else "-"

        lines.append(f"{mark:2s}{i:3d} {c.theta_T:8.3f} {f(c.order, '3d'):>3s} {c.stage:>11s} "
                     f"{f(c.length, '7.1f'):>7s} {f(c.min_clearance_mm, '6.2f'):>6s} {f(c.risk, '6.1f'):>6s} "
                     f"{f(c.max_abs_kappa, '8.5f'):>8s} {f(c.max_abs_dkappa, '8.5f'):>8s} "
                     f"{f(c.cost, '6.3f'):>6s}  {c.status}")
    return "\n".join(lines)


def summary(result: PlanResult) -> str:
    counts = {}
    for c in result.candidates:
        counts[c.status] = counts.get(c.status, 0) + 1
    by_stage = sum(c.status == FEASIBLE and c.stage != "cubic" for c in result.candidates)
    text = ", ".join(f"{n} {s}" for s, n in counts.items())
    chosen = result.selected_candidate
    if chosen is None:
        return f"{len(result.candidates)} candidates: {text}"
    return (f"{len(result.candidates)} candidates: {text} ({by_stage} feasible only through the obstacle "
            f"cost). Selected #{result.selected}: theta_T {chosen.theta_T:.3f} rad, order {chosen.order}, "
            f"length {chosen.length:.1f} mm, min clearance {chosen.min_clearance_mm:.2f} mm, risk {chosen.risk:.1f}, "
            f"max|kappa| {chosen.max_abs_kappa:.5f} /mm")


def entry_search_requested(args) -> bool:
    """True when --entry-span and --entry-step are given; InputError for half an entry search."""
    span, step, headings = (getattr(args, k, None) for k in ("entry_span", "entry_step", "entry_headings"))
    if span is None and step is None:
        if headings is not None:
            raise InputError("--entry-headings needs --entry-span and --entry-step")
        return False
    if span is None or step is None:
        raise InputError("the entry search needs both --entry-span and --entry-step")
    return True


def search_entries(args, ws: Workspace, query: PlanQuery) -> "EntryResult":
    """The entry search of the command line: poses along the brain outline through the query's
    start, each planned with the query's fan, one selection over all."""
    from planner.entry import entry_poses, plan_entries

    t0 = time.perf_counter()
    headings = parse_theta_range(args.entry_headings, "--entry-headings") if args.entry_headings is not None else None
    poses = entry_poses(ws, query.start, parse_floats(args.entry_span, 1, "--entry-span")[0],
                        parse_floats(args.entry_step, 1, "--entry-step")[0], headings)
    t_poses = time.perf_counter() - t0
    found = plan_entries(ws, query, poses)
    return replace(found, timings_s={"entry_poses": t_poses, **found.timings_s})


def format_entry_table(found: "EntryResult") -> str:
    lines = [f"{'':2s}{'#':>3s} {'x':>7s} {'y':>7s} {'theta':>7s} {'feasible':>8s} {'best':>6s}  status",
             f"{'':6s}{'[mm]':>7s} {'[mm]':>7s} {'[rad]':>7s}"]
    for i, (e, r) in enumerate(zip(found.entries, found.results)):
        mark = "*" if i == found.selected else " "
        n = "-" if r is None else str(sum(c.status == FEASIBLE for c in r.candidates))
        cost = "-" if e.best_cost is None else f"{e.best_cost:6.3f}"
        status = "feasible" if e.feasible else ("invalid entry" if r is None else "no feasible candidate")
        lines.append(f"{mark:2s}{i:3d} {e.x:7.2f} {e.y:7.2f} {e.theta:7.3f} {n:>8s} {cost:>6s}  {status}")
    return "\n".join(lines)


@dataclass(frozen=True)
class Planned:
    """A finished plan, the workspace it was planned in, and the entry search if one was made
    (then `result` is its selected entry's fan)."""

    workspace: Workspace
    result: PlanResult
    entries: "EntryResult | None" = None

    def failure_summary(self) -> str:
        return (self.result if self.entries is None else self.entries).failure_summary()


def write_outputs(planned: Planned, batch: Batch, weights_figure: bool) -> list[str]:
    """Write plan.json (recording the batch's run id), plan.png (the same id in its PNG metadata;
    every entry drawn after an entry search) and, if asked, plan_weights.png into the batch
    folder; return the file names."""
    from sting_sim import figures

    ws, result = planned.workspace, planned.result
    riskmap, field_ = ws.riskmap, ws.field
    record = {**plan_record(result, riskmap, ws.probe, ws.name, planned.entries), "run_id": batch.run_id}
    entries = None if planned.entries is None else planned.entries.entries
    figures.plan_figure(result, riskmap, field_, batch.dir / "plan.png",
                        title=f"{ws.name}: {result.query.method} method", entries=entries, run_id=batch.run_id)
    names = ["plan.json", "plan.png"]
    if weights_figure:
        figures.weights_figure(_weight_variants(result, riskmap, field_), riskmap, field_,
                               batch.dir / "plan_weights.png")
        names.append("plan_weights.png")
    atomic_write_json(batch.dir / "plan.json", record)
    return names


def _weight_variants(result, riskmap, field_):
    """The fan re-selected with (1,0,0), (0,1,0), (0,0,1): the paper's Fig. 6."""
    from planner.evaluation import select

    variants = []
    for label, w in (("shortest (1,0,0)", (1.0, 0.0, 0.0)), ("max clearance (0,1,0)", (0.0, 1.0, 0.0)),
                     ("least risk (0,0,1)", (0.0, 0.0, 1.0))):
        cands, sel = select(result.candidates, w)
        variants.append((label, PlanResult(replace(result.query, weights=w), cands, sel, result.timings_s)))
    return variants


def plan_and_report(args, table: bool = True) -> Planned:
    """Plan from the command line (with the entry search if asked) and print the table (or just
    the summary)."""
    ws, query = prepare(args)
    found = search_entries(args, ws, query) if entry_search_requested(args) else None
    result = plan(query, ws) if found is None else found.result
    if table:
        print(format_table(result) if found is None else format_entry_table(found))
    if found is not None:
        n_ok = sum(e.feasible for e in found.entries)
        where = "none selected" if found.selected is None else f"selected entry #{found.selected}"
        print(f"{len(found.entries)} entries: {n_ok} with a feasible candidate; {where}")
    if found is None or found.selected is not None:
        print(summary(result))
    return Planned(ws, result, found)


def plan_and_write(args, table: bool = True) -> Planned:
    """Check --out, plan, print, and move the outputs into --out together."""
    out = Path(args.out)
    check_output_dir(out)
    planned = plan_and_report(args, table)
    t0 = time.perf_counter()
    with output_batch(out) as batch:
        names = write_outputs(planned, batch, args.weights_figure)
    for name in names:
        print(f"wrote {out / name}")
    note_planning_bound(planned.result.query.kappa_max, planned.workspace.probe)  # last: bad input gets its line alone
    if planned.entries is not None:
        t = {**planned.entries.timings_s, "outputs": time.perf_counter() - t0}
        print("entry search times [s]: " + ", ".join(f"{k} {v:.3f}" for k, v in t.items()))
    return planned


def run(args) -> int:
    planned = plan_and_write(args, table=True)
    if planned.result.selected is None:
        print(f"sting-sim: {planned.failure_summary()}", file=sys.stderr)
        return NO_FEASIBLE_EXIT
    return 0

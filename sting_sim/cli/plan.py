"""`sting-sim plan`: plan a scenario (or a map/start/target), print the candidates, write
plan.json and plan.png. Exit 0 with a selected path, 3 when no candidate is feasible."""

import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path

from planner.cspace import ClearanceField, build_clearance_field
from planner.errors import InputError
from planner.fan import PlanResult, plan
from planner.io import Batch, atomic_write_json, check_output_dir, output_batch
from planner.planfile import plan_record
from planner.probe import ProbeModel, load_probe
from planner.riskmap import RiskMap, load_riskmap
from planner.scenario import (Scenario, build_query, linspace_thetas, load_scenario,
                              validate_query, with_overrides)
from sting_sim.cli.args import parse_floats
from planner.bundled import DEFAULT_PROBE

NO_FEASIBLE_EXIT = 3
DEFAULT_FAN_HALF_WIDTH = 0.6  # rad either side of the chord direction, without a scenario


def parse_theta_range(text: str) -> tuple[float, ...]:
    """'A:B:N' -> N headings from A to B [rad]."""
    parts = text.split(":")
    if len(parts) != 3:
        raise InputError(f"--theta-range needs A:B:N, got {text!r}")
    a, b = parse_floats(f"{parts[0]},{parts[1]}", 2, "--theta-range")
    try:
        n = int(parts[2])
    except ValueError:
        raise InputError(f"--theta-range: N must be an integer, got {parts[2]!r}") from None
    return linspace_thetas(a, b, n)


def _scenario_from_args(args) -> Scenario:
    if args.scenario:
        return load_scenario(args.scenario)
    if not (args.map and args.start and args.target):
        raise InputError("plan needs --scenario FILE, or --map, --start and --target")
    start = parse_floats(args.start, 4, "--start")
    target = parse_floats(args.target, 3, "--target")
    chord = math.atan2(target[1] - start[1], target[0] - start[0])
    thetas = linspace_thetas(chord - DEFAULT_FAN_HALF_WIDTH, chord + DEFAULT_FAN_HALF_WIDTH, 61)
    return Scenario(name=Path(args.map).stem, path=None, map_path=Path(args.map), probe_path=None,
                    start=start, target=target, thetas=thetas, weights=(1 / 3, 1 / 3, 1 / 3),
                    arrival_kappas=None, method="sting", max_order=7, kappa_max=None, dkappa_max=None)


def prepare(args):
    """(scenario, riskmap, probe, field, validated query) from the command line."""
    scenario = _scenario_from_args(args)
    if args.map:
        scenario = replace(scenario, map_path=Path(args.map))
    riskmap = load_riskmap(scenario.map_path)
    probe = load_probe(args.probe or scenario.probe_path or DEFAULT_PROBE)
    query = build_query(scenario, probe)
    query = with_overrides(
        query,
        start=parse_floats(args.start, 4, "--start") if args.start else None,
        target=parse_floats(args.target, 3, "--target") if args.target else None,
        thetas=parse_theta_range(args.theta_range) if args.theta_range else None,
        weights=parse_floats(args.weights, 3, "--weights") if args.weights else None,
        kappa_max=parse_floats(args.kappa_max, 1, "--kappa-max")[0] if args.kappa_max else None,
        method=args.method)
    field_ = build_clearance_field(riskmap, query.clearance_mm)
    return scenario, riskmap, probe, field_, validate_query(query, riskmap, field_)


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
    by_stage = sum(c.status == "feasible" and c.stage != "cubic" for c in result.candidates)
    text = ", ".join(f"{n} {s}" for s, n in counts.items())
    chosen = result.selected_candidate
    if chosen is None:
        return f"{len(result.candidates)} candidates: {text}"
    return (f"{len(result.candidates)} candidates: {text} ({by_stage} feasible only through the obstacle "
            f"cost). Selected #{result.selected}: theta_T {chosen.theta_T:.3f} rad, order {chosen.order}, "
            f"length {chosen.length:.1f} mm, min clearance {chosen.min_clearance_mm:.2f} mm, risk {chosen.risk:.1f}, "
            f"max|kappa| {chosen.max_abs_kappa:.5f} /mm")


@dataclass(frozen=True)
class Planned:
    """A finished plan and what it was planned on."""

    scenario: Scenario
    riskmap: RiskMap
    probe: ProbeModel
    field_: ClearanceField
    result: PlanResult


def write_outputs(planned: Planned, batch: Batch, weights_figure: bool) -> list[str]:
    """Write plan.json (recording the batch's run id), plan.png (the same id in its PNG metadata)
    and, if asked, plan_weights.png into the batch folder; return the file names."""
    from sting_sim import figures

    result, riskmap, field_ = planned.result, planned.riskmap, planned.field_
    record = {**plan_record(result, riskmap, planned.probe, planned.scenario.name), "run_id": batch.run_id}
    figures.plan_figure(result, riskmap, field_, batch.dir / "plan.png",
                        title=f"{planned.scenario.name}: {result.query.method} method", run_id=batch.run_id)
    names = ["plan.json", "plan.png"]
    if weights_figure:
        figures.weights_figure(_weight_variants(result, riskmap, field_), riskmap, field_,
                               batch.dir / "plan_weights.png")
        names.append("plan_weights.png")
    atomic_write_json(batch.dir / "plan.json", record)
    return names


def _weight_variants(result, riskmap, field_):
    """The fan re-selected with (1,0,0), (0,1,0), (0,0,1): the paper's Fig. 6."""
    from planner.fan import select

    variants = []
    for label, w in (("shortest (1,0,0)", (1.0, 0.0, 0.0)), ("max clearance (0,1,0)", (0.0, 1.0, 0.0)),
                     ("least risk (0,0,1)", (0.0, 0.0, 1.0))):
        cands, sel = select(result.candidates, w)
        variants.append((label, PlanResult(replace(result.query, weights=w), cands, sel, result.timings_s)))
    return variants


def plan_and_report(args, table: bool = True) -> Planned:
    """Plan from the command line and print the table (or just the summary)."""
    scenario, riskmap, probe, field_, query = prepare(args)
    result = plan(query, riskmap, field_)
    if table:
        print(format_table(result))
    print(summary(result))
    return Planned(scenario, riskmap, probe, field_, result)


def plan_and_write(args, table: bool = True) -> PlanResult:
    """Check --out, plan, print, and move the outputs into --out together."""
    out = Path(args.out)
    check_output_dir(out)
    planned = plan_and_report(args, table)
    with output_batch(out) as batch:
        names = write_outputs(planned, batch, args.weights_figure)
    for name in names:
        print(f"wrote {out / name}")
    return planned.result


def run(args) -> int:
    result = plan_and_write(args)
    if result.selected is None:
        print(f"sting-sim: {result.failure_summary()}", file=sys.stderr)
        return NO_FEASIBLE_EXIT
    return 0

"""Planner speed and reach, all in one process: the default plan by the batched optimizer and by
the SLSQP reference (median wall time, split by stage, ratio); feasible candidates per method and
optimizer on the bundled scenarios; >= 100 randomized cortical-entry to deep-target queries on
MNI slices (benchmarks/random_queries.py, needs the atlas extra); the 61 x 61 entry search of the
default; the `sting-sim plan` command from the shell; and OMPL's Dubins RRT* on the same map and
clearance. Prints tables; not a test.

    pip install ompl        # optional, for the external baseline (its nanobind build prints
                            # reference-leak warnings at exit; they are OMPL's, not ours)
    python benchmarks/bench_plan.py [--repeats N] [--queries N] [--skip-queries] [--command-only]
"""

import argparse
import dataclasses
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from planner import Workspace, plan
from planner.entry import entry_poses, plan_entries
from planner.names import METHODS, OPTIMIZERS

from ompl_rrt import solve_rrt_star  # benchmarks/, beside this script

SCENARIOS = ("default", "left", "paper")


def stage_times(ws, query, repeats):
    """Median plan time on a built workspace (the fan: what the loop and entry search repeat)
    and per stage; the workspace build (configuration space and distance field, once per map)
    is timed apart."""
    totals, stages = [], {}
    for _ in range(repeats):
        t0 = time.perf_counter()
        ws = Workspace(ws.riskmap, ws.probe, ws.scenario)
        t_cspace = time.perf_counter() - t0
        t0 = time.perf_counter()
        result = plan(query, ws)
        totals.append(time.perf_counter() - t0)
        for name, t in [("(workspace build, once per map, not in the total)", t_cspace), *result.timings_s.items()]:
            stages.setdefault(name, []).append(t)
    return statistics.median(totals), {k: statistics.median(v) for k, v in stages.items()}, result


def feasible(result) -> int:
    return sum(c.status == "feasible" for c in result.candidates)


def method_table():
    labels = ["sting/batched", "sting/slsqp", *METHODS[1:]]
    print(f"{'scenario':16s} " + " ".join(f"{m:>14s}" for m in labels) + "   (feasible of candidates)")
    for name, kappa_max in [(n, None) for n in SCENARIOS] + [("default", 0.01), ("left", 0.01)]:
        ws = Workspace.from_scenario(name)
        query = ws.query(kappa_max=kappa_max)
        counts = []
        for label in labels:
            method, _, optimizer = label.partition("/")
            result = plan(dataclasses.replace(query, method=method, optimizer=optimizer or "batched"), ws)
            counts.append(f"{feasible(result)}/{len(result.candidates)}")
        tag = name if kappa_max is None else f"{name} @ {kappa_max:g}"
        print(f"{tag:16s} " + " ".join(f"{c:>14s}" for c in counts))


def optimizer_times(ws, query, repeats):
    """Median plan time of each optimizer, alternated so that load affects both alike."""
    times = {o: [] for o in OPTIMIZERS}
    for _ in range(repeats):
        for o in OPTIMIZERS:
            t0 = time.perf_counter()
            plan(dataclasses.replace(query, optimizer=o), ws)
            times[o].append(time.perf_counter() - t0)
    return {o: statistics.median(t) for o, t in times.items()}


def random_query_table(count):
    """Solved queries (a path selected) and time per optimizer on the randomized set."""
    sys.path.insert(0, str(Path(__file__).parent))
    from random_queries import SLICES_MNI_Y, random_queries, slice_workspaces

    workspaces = slice_workspaces()
    queries = random_queries(workspaces, count, seed=1)
    print(f"{count} randomized queries on MNI slices y = {', '.join(f'{y:g}' for y in SLICES_MNI_Y)} mm "
          f"(31 arrival headings each, kappa_max {queries[0][1].kappa_max:g} /mm):")
    solved = {}
    for o in OPTIMIZERS:
        t0 = time.perf_counter()
        solved[o] = [plan(dataclasses.replace(q, optimizer=o), workspaces[k]).selected is not None for k, q in queries]
        elapsed = time.perf_counter() - t0
        print(f"  {o:8s} solved {sum(solved[o]):4d} of {count}, {elapsed:6.1f} s in all, "
              f"{elapsed / count * 1e3:6.0f} ms per query")
    only = [sum(a and not b for a, b in zip(solved[x], solved[y])) for x, y in (OPTIMIZERS, OPTIMIZERS[::-1])]
    print(f"  solved only by {OPTIMIZERS[0]}: {only[0]}, only by {OPTIMIZERS[1]}: {only[1]}")


def entry_search_time(ws, query, repeats):
    poses = entry_poses(ws, query.start, 30.0, 1.0)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        found = plan_entries(ws, query, poses)
        times.append(time.perf_counter() - t0)
    n = sum(e.feasible for e in found.entries)
    print(f"entry search, default, span 30 mm step 1 mm: {len(poses)} entries x {len(query.thetas)} headings, "
          f"median {statistics.median(times):.2f} s (goal <= 3 s); {n} entries with a feasible path")
    for k, v in found.timings_s.items():
        print(f"  {k:40s} {v * 1e3:8.1f} ms")


def command_wall_time(repeats):
    """`sting-sim plan --scenario default` from a fresh process, plan.png included: min and median
    wall time over `repeats` runs, then one more run under `python -X importtime` for the share
    of the start-up spent importing, and the heaviest top-level imports."""
    command = ["-m", "sting_sim.cli", "plan", "--scenario", "default", "--out"]
    times = []
    with tempfile.TemporaryDirectory() as out:
        for _ in range(repeats):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, *command, out], check=True, capture_output=True)
            times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        traced = subprocess.run([sys.executable, "-X", "importtime", *command, out], check=True, capture_output=True,
                                text=True)
        traced_s = time.perf_counter() - t0
    imports = top_level_imports(traced.stderr)
    total = sum(imports.values())
    print(f"`sting-sim plan --scenario default` from the shell, with plan.png: min {min(times):.2f} s, median "
          f"{statistics.median(times):.2f} s over {repeats} runs (goal <= 1.0 s)")
    print(f"  imports {total:.2f} s of {traced_s:.2f} s ({100 * total / traced_s:.0f} %) in one run under "
          f"-X importtime; heaviest: " + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in
                                                    sorted(imports.items(), key=lambda kv: -kv[1])[:6]))


def top_level_imports(importtime_log: str) -> dict:
    """{module: cumulative seconds} of the modules `python -X importtime` reports at the top level
    (imported by the script itself, not by another module), so that they add up to its imports."""
    seconds = {}
    for line in importtime_log.splitlines():
        parts = line.split("|")
        if len(parts) == 3 and line.startswith("import time:") and parts[2].startswith(" ") \
                and not parts[2].startswith("  ") and parts[1].strip().isdigit():
            seconds[parts[2].strip()] = int(parts[1]) * 1e-6
    return seconds


def ompl_baseline(riskmap, query, field_, theta_T, seconds=1.0):
    """Dubins RRT* at turning radius 1/kappa_max with the same clearance test (>= D_c at every
    0.25 mm), from the same start to the selected arrival pose."""
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError:
        print("OMPL baseline skipped: pip install ompl")
        return
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    results = {}
    for label, stop_at_first in (("first solution", True), ("RRT* 1 s", False)):
        space = ob.DubinsStateSpace(1.0 / query.kappa_max)
        bounds = ob.RealVectorBounds(2)
        bounds.setLow(0.0)
        bounds.setHigh(float(max(riskmap.grid.width_mm, riskmap.grid.height_mm)))
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)
        ss.setStateValidityChecker(lambda s: bool(field_.distance_at(s.getX(), s.getY()) >= query.clearance_mm))
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(0.25 / space.getMaximumExtent())
        start, goal = space.allocState(), space.allocState()
        start.setX(query.start[0]); start.setY(query.start[1]); start.setYaw(query.start[2])  # noqa: E702
        goal.setX(query.target[0]); goal.setY(query.target[1]); goal.setYaw(theta_T)  # noqa: E702
        ss.setStartAndGoalStates(start, goal)
        elapsed, path = solve_rrt_star(ss, stop_at_first, seconds)
        if path is None:
            results[label] = (elapsed, None, None, None)
            continue
        length = path.length()
        path.interpolate(max(2, int(length / 0.25)))
        xy = np.array([[path.getState(i).getX(), path.getState(i).getY()] for i in range(path.getStateCount())])
        clearance = float(field_.distance_at(xy[:, 0], xy[:, 1]).min())
        heading = np.unwrap(np.arctan2(np.diff(xy[:, 1]), np.diff(xy[:, 0])))
        kappa = np.diff(heading) / np.hypot(*np.diff(xy, axis=0).T)[1:]
        results[label] = (elapsed, length, clearance, float(np.abs(np.diff(kappa)).max()))
    print(f"{'OMPL Dubins RRT* (R = 1/kappa_max)':40s} {'time':>8s} {'length':>8s} {'clearance':>10s} {'max curvature jump':>20s}")
    for label, (t, length, clearance, jump) in results.items():
        if length is None:
            print(f"  {label:38s} {t:7.3f}s   no exact solution")
        else:
            print(f"  {label:38s} {t:7.3f}s {length:7.1f}mm {clearance:9.2f}mm {jump:15.4f} /mm (discontinuous)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--queries", type=int, default=100)
    parser.add_argument("--skip-queries", action="store_true", help="no randomized set (needs nilearn)")
    parser.add_argument("--command-only", action="store_true", help="only time `sting-sim plan` from the shell")
    args = parser.parse_args()
    if args.command_only:
        command_wall_time(args.repeats)
        return
    ws = Workspace.from_scenario(SCENARIOS[0])
    query = ws.query()
    total, stages, result = stage_times(ws, query, args.repeats)
    print(f"default.toml, {len(query.thetas)} headings, method {query.method}, optimizer {query.optimizer}: "
          f"median {total * 1e3:.0f} ms over {args.repeats} runs (goal <= 50 ms, {total / 0.05:.1f}x the goal)")
    for name, t in stages.items():
        print(f"  {name:40s} {t * 1e3:8.1f} ms")
    med = optimizer_times(ws, query, args.repeats)
    print(f"  same process, alternated: batched {med['batched'] * 1e3:.0f} ms, slsqp {med['slsqp'] * 1e3:.0f} ms, "
          f"ratio {med['slsqp'] / med['batched']:.1f}x (goal >= 10x)")
    chosen = result.selected_candidate
    print(f"  selected: order {chosen.order}, length {chosen.length:.1f} mm, clearance {chosen.min_clearance_mm:.2f} mm, "
          f"curvature continuous (polynomial), max|kappa| {chosen.max_abs_kappa:.4f} /mm")
    print()
    method_table()
    print()
    if not args.skip_queries:
        random_query_table(args.queries)
        print()
    entry_search_time(ws, query, max(1, args.repeats // 2))
    print()
    command_wall_time(args.repeats)
    print()
    ompl_baseline(ws.riskmap, query, ws.field, chosen.theta_T)


if __name__ == "__main__":
    main()

"""Full plan of the default scenario: median wall time and its split by stage; feasible candidates
per method on the bundled scenarios; and OMPL's Dubins RRT* on the same map and clearance, in the
same process. Prints tables; not a test.

    pip install ompl        # optional, for the external baseline (its nanobind build prints
                            # reference-leak warnings at exit; they are OMPL's, not ours)
    python benchmarks/bench_plan.py [--repeats N]
"""

import argparse
import dataclasses
import statistics
import time

import numpy as np

from planner import Workspace, plan
from planner.names import METHODS

SCENARIOS = ("default", "left", "paper")


def stage_times(ws, query, repeats):
    totals, stages = [], {}
    for _ in range(repeats):
        t0 = time.perf_counter()
        ws = Workspace(ws.riskmap, ws.probe, ws.scenario)  # builds the configuration space and field
        t_cspace = time.perf_counter() - t0
        result = plan(query, ws)
        totals.append(time.perf_counter() - t0)
        for name, t in [("configuration space + distance field", t_cspace), *result.timings_s.items()]:
            stages.setdefault(name, []).append(t)
    return statistics.median(totals), {k: statistics.median(v) for k, v in stages.items()}, result


def method_table():
    print(f"{'scenario':10s} " + " ".join(f"{m:>10s}" for m in METHODS) + "   (feasible of candidates)")
    for name in SCENARIOS:
        ws = Workspace.from_scenario(name)
        query = ws.query()
        counts = []
        for method in METHODS:
            result = plan(dataclasses.replace(query, method=method), ws)
            counts.append(f"{sum(c.status == 'feasible' for c in result.candidates)}/{len(result.candidates)}")
        print(f"{name:10s} " + " ".join(f"{c:>10s}" for c in counts))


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
        objective = ob.PathLengthOptimizationObjective(si)
        if stop_at_first:  # any path satisfies an infinite threshold: RRT* stops at its first
            objective.setCostThreshold(ob.Cost(float("inf")))
        ss.setOptimizationObjective(objective)
        ss.setPlanner(og.RRTstar(si))
        ss.setup()
        t0 = time.perf_counter()
        ss.solve(seconds)
        elapsed = time.perf_counter() - t0
        if not ss.haveExactSolutionPath():
            results[label] = (elapsed, None, None, None)
            continue
        path = ss.getSolutionPath()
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
    args = parser.parse_args()
    ws = Workspace.from_scenario(SCENARIOS[0])
    query = ws.query()
    total, stages, result = stage_times(ws, query, args.repeats)
    print(f"default.toml, {len(query.thetas)} headings, method {query.method}: median {total * 1e3:.0f} ms "
          f"over {args.repeats} runs (goal <= 100 ms, {total / 0.1:.1f}x the goal)")
    for name, t in stages.items():
        print(f"  {name:40s} {t * 1e3:8.1f} ms")
    chosen = result.selected_candidate
    print(f"  selected: order {chosen.order}, length {chosen.length:.1f} mm, clearance {chosen.min_clearance_mm:.2f} mm, "
          f"curvature continuous (polynomial), max|kappa| {chosen.max_abs_kappa:.4f} /mm")
    print()
    method_table()
    print()
    ompl_baseline(ws.riskmap, query, ws.field, chosen.theta_T)


if __name__ == "__main__":
    main()

"""On-line replanning against brain shift: N Monte Carlo runs of the default scenario (the
scenario's spreads, chained controller, 2 workers), arms replan-every 0 (the pre-operative plan)
and 5 mm on the same draws; prints success rates with Wilson 95 % intervals, the paired
comparison, final error p95, bound violations, replan time p95 and the total time. Goals: success
>= 99 % with replanning, final error p95 <= 1 mm, no bound violations, replan time p95 <= 50 ms,
the 1000-run two-arm study <= 5 min. Not a test.

    python benchmarks/bench_replan.py [--runs 1000] [--start reference|tip]
"""

import argparse
import time
from types import SimpleNamespace

import numpy as np

from planner.bundled import DEFAULT_SCENARIO
from sting_sim import montecarlo as mc
from sting_sim.cli import montecarlo as montecarlo_cmd

ARMS = (0.0, 5.0)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--start", choices=("tip", "reference"), default="reference",
                        help="where a replanned path starts (planner.replan.ReplanSettings.start_from)")
    args = parser.parse_args()
    ns = SimpleNamespace(scenario=str(DEFAULT_SCENARIO), scheduler=None, runs=args.runs, seed=args.seed, jobs=2,
                         controller=["chained"], **{name: None for name in mc.SPREAD_NAMES})
    t0 = time.perf_counter()
    ws, spreads, chosen, controllers, _ = montecarlo_cmd.prepare(ns)
    tasks = mc.make_tasks(ws.scenario, spreads, chosen, args.runs, args.seed, controllers, False, ARMS,
                          replan_start=args.start)
    rows, _ = mc.execute(tasks, 2, None, lambda: None)
    total = time.perf_counter() - t0
    arms = list(dict.fromkeys(t.arm for t in tasks))
    summary = mc.summarise(rows, arms)
    print(f"default scenario, {args.runs} runs x {len(arms)} arms, chained, seed {args.seed}, start from {args.start}")
    for arm in arms:
        s = summary[arm]
        fe = s["percentiles"]["final_position_error_mm"]
        t = s["replan_time_s"]
        print(f"  {arm:22s} success {s['success_rate']:6.1%} [{s['wilson95'][0]:5.1%}, {s['wilson95'][1]:5.1%}]  "
              f"final error p50 {fe['p50']:.2f} p95 {fe['p95']:.2f} mm  runs with bound violations "
              f"{s['runs_with_bound_violations']}  in design range with kappa violations "
              f"{s['runs_with_kappa_violations_in_design_range']}"
              + (f"  replans {t['count']}, time p50 {t['p50'] * 1e3:.1f} p95 {t['p95'] * 1e3:.1f} "
                 f"max {t['max'] * 1e3:.0f} ms" if t else ""))
        if s.get("replans_by_outcome"):
            print(f"  {'':22s} replans by outcome: {s['replans_by_outcome']}")
    wall = {arm: sum(r.get("wall_s", 0.0) for r in rows if r["arm"] == arm) for arm in arms}
    print("  simulation wall time per arm (summed over runs; shared cores, so compare ratios): "
          + ", ".join(f"{arm} {w:.0f} s ({w / wall[arms[0]]:.2f} x)" for arm, w in wall.items()))
    by = {(r["arm"], r["run"]): bool(r["passed"]) for r in rows}
    a, b = arms
    pairs = np.array([(by[(a, i)], by[(b, i)]) for i in range(args.runs) if (a, i) in by and (b, i) in by])
    print(f"  paired: only pre-operative passed {int(np.sum(pairs[:, 0] & ~pairs[:, 1]))}, only replanning "
          f"passed {int(np.sum(~pairs[:, 0] & pairs[:, 1]))}, both {int(np.sum(pairs.all(axis=1)))}, "
          f"neither {int(np.sum(~pairs.any(axis=1)))}")
    print(f"  total {total:.1f} s ({total * 1000 / args.runs:.0f} s per 1000 runs of both arms; goal <= 300 s)")


if __name__ == "__main__":
    main()

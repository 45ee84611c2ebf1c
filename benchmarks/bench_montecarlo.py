"""Monte Carlo throughput: N runs of the default scenario (chained controller, the scenario's
spreads) with 2 worker processes and with 1, in the same process; prints wall times, runs per
second and the speed-up. Goal: 1000 runs in <= 3 minutes on this 2-core machine. Not a test.

    python benchmarks/bench_montecarlo.py [--runs 1000] [--skip-serial]
"""

import argparse
import time
from types import SimpleNamespace

from sting_sim import montecarlo as mc
from planner.bundled import DEFAULT_SCENARIO
from sting_sim.cli import montecarlo as montecarlo_cmd


def timed(tasks, jobs):
    t0 = time.perf_counter()
    rows, _ = mc.execute(tasks, jobs, None, lambda: None)
    return time.perf_counter() - t0, rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--skip-serial", action="store_true", help="only the 2-worker run")
    args = parser.parse_args()
    ns = SimpleNamespace(scenario=str(DEFAULT_SCENARIO), scheduler=None, runs=args.runs, seed=0, jobs=2,
                         controller=["chained"], **{name: None for name in mc.SPREAD_NAMES})
    t0 = time.perf_counter()
    ws, spreads, chosen, controllers, _ = montecarlo_cmd.prepare(ns)
    tasks = mc.make_tasks(ws.scenario, spreads, chosen, args.runs, 0, controllers)
    t_plan = time.perf_counter() - t0
    t2, rows2 = timed(tasks, 2)
    summary = mc.summarise(rows2, controllers)["chained"]
    print(f"default scenario, {args.runs} runs, chained controller; plan once: {t_plan:.2f} s")
    print(f"  2 workers: {t2:7.1f} s  ({args.runs / t2:5.1f} runs/s)   goal: 1000 runs <= 180 s "
          f"-> {t2 * 1000 / args.runs:.0f} s per 1000")
    print(f"  success {summary['success_rate']:.1%}, Wilson 95 % [{summary['wilson95'][0]:.1%}, "
          f"{summary['wilson95'][1]:.1%}]; runs with bound violations: {summary['runs_with_bound_violations']}")
    if not args.skip_serial:
        t1, rows1 = timed(tasks, 1)
        same = [{k: v for k, v in r.items() if k != "wall_s"} for r in rows1] == \
               [{k: v for k, v in r.items() if k != "wall_s"} for r in rows2]
        print(f"  1 worker:  {t1:7.1f} s  ({args.runs / t1:5.1f} runs/s)   speed-up of 2 workers: {t1 / t2:.2f}x; "
              f"identical results: {same}")


if __name__ == "__main__":
    main()

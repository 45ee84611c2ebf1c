"""Cubic 3-D spiral solve times (planner.spiral3d) beside the 2-D spiral (planner.spiral), one process.

Queries: planner.synthetic3d.random_spiral3d_queries (chords 40-100 mm, start tangents within
20 deg and arrival tangents within 40 deg of the chord, random roll, curvatures 0), and 2-D
queries of the same shape (chord 40-100 mm, start heading within 20 deg and arrival within
40 deg of the chord). Medians of interleaved rounds (CPU time of this process, steadier than
wall-clock on a shared machine). Prints a table; not a test.

    python benchmarks/bench_spiral3d.py [--count 1000] [--repeats 5]
"""

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # time this checkout, whichever sting-sim is installed

import numpy as np  # noqa: E402

from planner.spiral import solve_cubic, solve_cubic_arrays  # noqa: E402
from planner.spiral3d import solve_cubic3d, solve_cubic3d_arrays  # noqa: E402
from planner.synthetic3d import random_spiral3d_queries  # noqa: E402

SINGLES = 20


def queries_2d(count: int, seed: int):
    """(starts, goals) (count, 4) of the 2-D solver with the 3-D queries' shape."""
    rng = np.random.default_rng(seed)
    chord = rng.uniform(-np.pi, np.pi, count)
    length = rng.uniform(40.0, 100.0, count)
    starts = np.column_stack([np.zeros(count), np.zeros(count), chord + rng.uniform(-1, 1, count) * np.deg2rad(20),
                              np.zeros(count)])
    goals = np.column_stack([length * np.cos(chord), length * np.sin(chord),
                             chord + rng.uniform(-1, 1, count) * np.deg2rad(40), np.zeros(count)])
    return starts, goals


def interleaved_cpu_medians(fns, rounds):
    times = [[] for _ in fns]
    for _ in range(rounds):
        for fn, t in zip(fns, times):
            t0 = time.process_time()
            fn()
            t.append(time.process_time() - t0)
    return [statistics.median(t) for t in times]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    q3 = random_spiral3d_queries(args.count, seed=0)
    starts, goals = queries_2d(args.count, seed=0)
    one3 = [a[:SINGLES] for a in q3]

    batch3, batch2 = solve_cubic3d_arrays(*q3), solve_cubic_arrays(starts, goals)  # also warms up
    t3, t2, s3, s2 = interleaved_cpu_medians([
        lambda: solve_cubic3d_arrays(*q3),
        lambda: solve_cubic_arrays(starts, goals),
        lambda: [solve_cubic3d(*(a[i] for a in one3)) for i in range(SINGLES)],
        lambda: [solve_cubic(starts[i], goals[i]) for i in range(SINGLES)],
    ], args.repeats)
    t3, t2, s3, s2 = t3 / args.count, t2 / args.count, s3 / SINGLES, s2 / SINGLES
    ok3 = batch3.success
    print(f"{'solver':34s} {'per solve':>12s} {'converged':>12s}   note")
    print(f"{'3-D cubic, batch of ' + str(args.count):34s} {t3 * 1e6:9.1f} us {ok3.mean():11.1%}   "
          f"median {np.median(batch3.nit[ok3]):.0f} iterations, worst |dp| {np.abs(batch3.residual[ok3, :3]).max():.1e} mm")
    print(f"{'3-D cubic, single solve':34s} {s3 * 1e6:9.1f} us")
    print(f"{'2-D cubic, batch of ' + str(args.count):34s} {t2 * 1e6:9.1f} us {batch2.success.mean():11.1%}")
    print(f"{'2-D cubic, single solve':34s} {s2 * 1e6:9.1f} us")
    print(f"3-D / 2-D time: {t3 / t2:.0f}x batched, {s3 / s2:.0f}x single")


if __name__ == "__main__":
    main()

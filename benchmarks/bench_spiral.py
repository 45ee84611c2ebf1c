"""Cubic spiral solve times: sting-sim's batched Newton against two baselines in one process.

The paper's query: start (60, 60, pi/4, 0.008), target (130, 160, 0.008), 61 arrival headings
theta_T in [-0.2, 1.0]. Baselines: scipy.optimize.root (hybr) on the same residual and analytic
Jacobian from the same initial guess; and the way common open implementations do it: a forward
Euler rollout at 0.1 mm steps with a finite-difference Jacobian. Also: the fan's exact curvature
bounds batched against one polynomial at a time, and `sting-sim spiral --batch` timed from outside
(a 10000-entry batch minus a 2000-entry one, so start-up and imports cancel; a smaller difference
drowns in the noise of a shared machine). Prints a table; not a
test.

    python benchmarks/bench_spiral.py [--repeats N]
"""

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # time this checkout, whichever sting-sim is installed

import numpy as np  # noqa: E402
from scipy.optimize import root  # noqa: E402

from planner.curvature_path import curvature_bounds_batch, polyder, polyval  # noqa: E402
from planner.spiral import _residual, initial_guess, solve_cubic, solve_cubic_arrays, solve_cubic_batch  # noqa: E402

START = np.array([60.0, 60.0, math.pi / 4, 0.008])
THETAS = np.linspace(-0.2, 1.0, 61)
GOALS = np.column_stack([np.full(61, 130.0), np.full(61, 160.0), THETAS, np.full(61, 0.008)])


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def interleaved_medians(fns, rounds):
    """Median time of each of `fns`, called in turn `rounds` times."""
    times = [[] for _ in fns]
    for _ in range(rounds):
        for fn, t in zip(fns, times):
            t0 = time.perf_counter()
            fn()
            t.append(time.perf_counter() - t0)
    return [statistics.median(t) for t in times]


def solve_scipy_root(goal, analytic_jacobian=False):
    """scipy.optimize.root (hybr) on the same residual from the same initial guess; with its own
    finite-difference Jacobian by default, or given sting-sim's analytic one."""
    start, goal = START[None], np.asarray(goal)[None]
    coeffs0, S0 = initial_guess(start, goal)

    def fun(p):
        coeffs = np.array([[START[3], p[0], p[1], p[2]]])
        r, J = _residual(start, goal, coeffs, np.array([p[3]]))
        return (r[0], J[0]) if analytic_jacobian else r[0]

    sol = root(fun, np.r_[coeffs0[0, 1:], S0], jac=analytic_jacobian, method="hybr", options={"xtol": 1e-13})
    return sol.success, np.abs(fun(sol.x)[0] if analytic_jacobian else fun(sol.x))[:2].max()


def euler_rollout(p, ds=0.1):
    a, b, c, S = p
    x, y, th = START[0], START[1], START[2]
    s = 0.0
    n = max(1, int(S / ds))
    h = S / n
    for _ in range(n):
        k = START[3] + a * s + b * s * s + c * s * s * s
        x += h * math.cos(th)
        y += h * math.sin(th)
        th += h * k
        s += h
    return np.array([x, y, th, START[3] + a * S + b * S * S + c * S ** 3])


def solve_euler_fd(goal, tol=1e-6, max_iter=30):
    """Newton with a finite-difference Jacobian of an Euler rollout (the common open pattern)."""
    coeffs0, S0 = initial_guess(START[None], np.asarray(goal)[None])
    p = np.r_[coeffs0[0, 1:], S0]
    steps = np.array([1e-8, 1e-10, 1e-12, 1e-4])
    for _ in range(max_iter):
        f = euler_rollout(p)
        r = f - goal
        if np.abs(r[:2]).max() < tol and abs(r[2]) < tol:
            return True, p
        J = np.column_stack([(euler_rollout(p + np.eye(4)[j] * steps[j]) - f) / steps[j] for j in range(4)])
        p = p - np.linalg.solve(J, r)
    return False, p


def max_abs_polyroots(poly, length):
    """The per-candidate bound as it was: numpy's polyroots of p', one polynomial at a time."""
    candidates = [0.0, length]
    roots = np.polynomial.polynomial.polyroots(np.trim_zeros(polyder(poly), "b"))
    real = roots.real[np.abs(roots.imag) <= 1e-9 * max(1.0, length)]
    candidates.extend(real[(real > 0) & (real < length)])
    return float(np.max(np.abs(polyval(poly, np.array(candidates)))))


def batch_cli_us_per_solve(small=2000, large=10000, repeats=3):
    """`sting-sim spiral --batch` from outside: (time of `large` entries - time of `small`) /
    (large - small), the best of `repeats` runs of each, interleaved, so start-up and imports
    cancel. Returns (wall-clock, CPU) microseconds per solve; the CPU time of the child (user +
    system) is the steadier of the two on a shared machine."""
    rng = np.random.default_rng(0)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    wall, cpu = {small: math.inf, large: math.inf}, {small: math.inf, large: math.inf}
    with tempfile.TemporaryDirectory() as tmp:
        for size in wall:
            entries = [{"start": START.tolist(), "goal": [130.0, 160.0, float(t), 0.008]}
                       for t in rng.uniform(-0.2, 1.0, size)]
            Path(tmp, f"in{size}.json").write_text(json.dumps(entries))
        for _ in range(repeats):
            for size in wall:
                cmd = [sys.executable, "-m", "sting_sim.cli", "spiral", "--batch", f"{tmp}/in{size}.json",
                       "--out", f"{tmp}/out{size}.json"]
                t0 = time.perf_counter()
                child = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
                _, code, usage = os.wait4(child.pid, 0)
                wall[size] = min(wall[size], time.perf_counter() - t0)
                cpu[size] = min(cpu[size], usage.ru_utime + usage.ru_stime)
                child.returncode = code  # reaped by wait4
                assert code == 0, cmd
    return tuple((t[large] - t[small]) / (large - small) * 1e6 for t in (wall, cpu))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    n = parser.parse_args().repeats
    starts = np.tile(START, (61, 1))
    one_goal = GOALS[30]
    solve_cubic_batch(starts, GOALS)  # warm up caches

    # Interleaved rounds, so that a shared machine's changing load falls on all of them alike.
    fan, fan_arrays, single, scipy_t, scipy_jac_t = interleaved_medians([
        lambda: solve_cubic_batch(starts, GOALS),
        lambda: solve_cubic_arrays(starts, GOALS),
        lambda: [solve_cubic(START, one_goal) for _ in range(5)],
        lambda: [solve_scipy_root(g) for g in GOALS[::6]],
        lambda: [solve_scipy_root(g, True) for g in GOALS[::6]],
    ], n)
    fan, fan_arrays, single = fan / 61, fan_arrays / 61, single / 5
    scipy_t, scipy_jac_t = scipy_t / len(GOALS[::6]), scipy_jac_t / len(GOALS[::6])
    euler_t = median_time(lambda: [solve_euler_fd(g) for g in GOALS[::10]], 3) / len(GOALS[::10])

    results = solve_cubic_batch(starts, GOALS)
    worst = max(np.abs(r.residual[:2]).max() for r in results)
    ok = sum(r.success for r in results)
    scipy_worst = max(solve_scipy_root(g)[1] for g in GOALS)
    scipy_jac_worst = max(solve_scipy_root(g, True)[1] for g in GOALS)
    _, e_p = solve_euler_fd(one_goal)
    exact_end = _residual(START[None], one_goal[None], np.array([[START[3], *e_p[:3]]]), e_p[3:])[0][0]
    euler_err = np.hypot(exact_end[0], exact_end[1])

    fan_batch = solve_cubic_arrays(starts, GOALS)
    coeffs, lengths = fan_batch.coeffs, fan_batch.length
    bounds_batched = median_time(lambda: curvature_bounds_batch(coeffs, lengths), n)
    bounds_paths = median_time(lambda: [r.curvature_bounds() for r in results], max(3, n // 5))
    bounds_polyroots = median_time(lambda: [(max_abs_polyroots(c, L), max_abs_polyroots(polyder(c), L))
                                            for c, L in zip(coeffs, lengths)], max(3, n // 5))
    cli_us = batch_cli_us_per_solve()

    rows = [
        ("sting-sim batched fan (61), per solve", fan_arrays, f"{ok}/61 converged, worst |dx,dy| {worst:.1e} mm "
                                                             "(solve_cubic_arrays, as planner.fan calls it)"),
        ("  ... with 61 result objects", fan, "solve_cubic_batch: the same solve, a SpiralResult per row"),
        ("sting-sim single solve", single, "same solver, batch of one"),
        ("scipy.optimize.root (hybr), per solve", scipy_t, f"own FD Jacobian, worst |dx,dy| {scipy_worst:.1e} mm"),
        ("scipy root + our analytic Jacobian", scipy_jac_t, f"worst |dx,dy| {scipy_jac_worst:.1e} mm"),
        ("Euler 0.1 mm + finite differences", euler_t, f"true end-point error {euler_err:.2e} mm"),
    ]
    print(f"{'method':44s} {'median time':>12s}   note")
    for name, t, note in rows:
        print(f"{name:44s} {t * 1e6:9.1f} us   {note}")
    print()
    print(f"{'exact curvature bounds of the fan (61)':44s} {'median time':>12s}")
    print(f"{'  curvature_bounds_batch, whole fan':44s} {bounds_batched * 1e6:9.1f} us")
    print(f"{'  path.curvature_bounds() per candidate':44s} {bounds_paths * 1e6:9.1f} us")
    print(f"{'  numpy polyroots per candidate (before)':44s} {bounds_polyroots * 1e6:9.1f} us")
    print()
    print(f"goal <= 50 us per solve, spiral --batch: {cli_us[0]:.1f} us wall-clock, {cli_us[1]:.1f} us CPU "
          "(from outside: 10000 entries minus 2000)")
    print(f"goal <= 20 us per solve in the fan:     {fan_arrays * 1e6:.1f} us")
    print(f"goal <= 300 us for one solve:           {single * 1e6:.1f} us")
    print(f"speed-up over scipy.optimize.root:      {scipy_t / fan_arrays:.0f}x in the fan (goal >= 50x; "
          f"{scipy_t / fan:.0f}x with result objects), {scipy_t / single:.1f}x single")
    print(f"  ... when scipy is given our Jacobian: {scipy_jac_t / fan_arrays:.0f}x in the fan, {scipy_jac_t / single:.1f}x single")
    print(f"speed-up over Euler + finite diffs:     {euler_t / fan_arrays:.0f}x in the fan, {euler_t / single:.0f}x single")


if __name__ == "__main__":
    main()

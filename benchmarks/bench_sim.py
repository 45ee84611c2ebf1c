"""Closed-loop speed: one run of the default scenario at v = 1 mm/s in Drake, and the same loop
(same law, same 20 Hz period, one RK3 step per period) as a plain numpy loop in the same process.
Prints wall time, real-time factor and the ratio; not a test.

    python benchmarks/bench_sim.py [--repeats N] [--controller NAME]
"""

import argparse
import statistics
import time

import numpy as np

from controllers.laws import LawState, make_law, offset_rate_command
from controllers.reference import PathReference
from planner import Workspace, plan
from sting_sim.diagram import Disturbances
from sting_sim.run import DEFAULT_PERIOD_S, RunConfig, actuator_model, simulate


def numpy_loop(path, probe, reference, law, period):
    """The same closed loop without Drake: returns the final state and the step count."""
    act = actuator_model(probe, probe.speed_mm_s)
    v, k = probe.speed_mm_s, probe.k_offset_per_mm2
    q = np.array([*path.start, path.coeffs[0] / k])
    memory = LawState()
    steps = 0

    def f(q, u):
        return np.array([v * np.cos(q[2]), v * np.sin(q[2]), v * k * q[3], u])

    while memory.s < path.length - 1e-6 and steps < 10 * path.length / (v * period):
        err = reference.errors(q[0], q[1], q[2], memory.s)
        ds = max(err.s - memory.s, 0.0)
        memory.s = err.s
        u = offset_rate_command(law.curvature(err, memory, ds, act), err.dkappa_ref, q[3], act)
        k1 = f(q, u)  # Drake's RK3 tableau (Kutta's third-order method)
        k2 = f(q + period / 2 * k1, u)
        k3 = f(q + period * (-k1 + 2 * k2), u)
        q = q + period / 6 * (k1 + 4 * k2 + k3)
        steps += 1
    return q, steps


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--controller", default="chained")
    args = parser.parse_args()
    ws = Workspace.from_scenario("default")
    probe, riskmap = ws.probe, ws.riskmap
    path = plan(ws.query(), ws).selected_candidate.path
    reference = PathReference(path)
    config = RunConfig(controller=args.controller)

    drake_times, advance_times, sim_time = [], [], None
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        log = simulate(path, probe, riskmap.grid, config, Disturbances(), reference)
        drake_times.append(time.perf_counter() - t0)
        advance_times.append(log.wall_s)
        sim_time = log.t[-1]
    numpy_times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        q, steps = numpy_loop(path, probe, reference, make_law(args.controller), DEFAULT_PERIOD_S)
        numpy_times.append(time.perf_counter() - t0)
    d, n = statistics.median(drake_times), statistics.median(numpy_times)
    a = statistics.median(advance_times)
    gap = np.hypot(q[0] - log.x[-1], q[1] - log.y[-1])
    print(f"default scenario, {path.length:.1f} mm at {probe.speed_mm_s:g} mm/s = {sim_time:.1f} s simulated, "
          f"{args.controller} controller at {1 / DEFAULT_PERIOD_S:.0f} Hz, median of {args.repeats}")
    print(f"  Drake, build + run:           {d * 1e3:7.1f} ms   real-time factor {sim_time / d:6.0f}x  (goal >= 500x)")
    print(f"  Drake, Simulator.AdvanceTo:   {a * 1e3:7.1f} ms   real-time factor {sim_time / a:6.0f}x")
    print(f"  plain numpy loop:             {n * 1e3:7.1f} ms   real-time factor {sim_time / n:6.0f}x  ({steps} steps)")
    print(f"  Drake / numpy wall-time ratio: {d / n:.2f}   end points agree to {gap:.1e} mm")


if __name__ == "__main__":
    main()

"""3-D closed-loop speed: one run along a twisted 80 mm test path (tests/rmf_paths.TWISTED, until
plan3d's default3d plan exists) at v = 1 mm/s in Drake (sting_sim.run3d.simulate3d), and the same
loop (same law, governor, 20 Hz period, one RK3 step per period) as a plain numpy loop in the same
process. Prints wall time, real-time factor (goal >= 200x) and the ratio; not a test.

    python benchmarks/bench_sim3d.py [--repeats N] [--controller NAME]
"""

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout's tests/ (the test path)

from controllers.governor import governed_rates  # noqa: E402
from controllers.laws3d import LawState3D, make_law3d, offset_rates_command  # noqa: E402
from controllers.so3 import matrix_to_quat, quat_multiply, quat_to_matrix  # noqa: E402
from planner import load_probe  # noqa: E402
from planner.bundled import DEFAULT_PROBE  # noqa: E402
from sting_sim.diagram import Disturbances3D  # noqa: E402
from sting_sim.plant import saturated_rate  # noqa: E402
from sting_sim.plant3d import tangent, unit  # noqa: E402
from sting_sim.run import DEFAULT_PERIOD_S, RunConfig, actuator_model  # noqa: E402
from sting_sim.run3d import simulate3d  # noqa: E402
from tests.rmf_paths import TWISTED, rmf_reference  # noqa: E402


def numpy_loop(reference, probe, law, period):
    """The same closed loop without Drake: returns the final state (p, q, delta) and the step count."""
    v, k = probe.speed_mm_s, probe.k_offset_per_mm2
    act = actuator_model(probe, v)
    p0, R0 = reference.start_pose
    x = np.concatenate([p0, matrix_to_quat(R0), reference.kappa[0] / k])
    memory = LawState3D()
    steps = 0

    def f(x, u):
        q = unit(x[3:7])
        T = tangent(q)
        dq = quat_multiply(q, (0.0, 0.0, -0.5 * v * k * x[8], 0.5 * v * k * x[7]))
        r1 = saturated_rate(x[7], u[0], probe.offset_max_mm, probe.offset_rate_max_mm_s)
        r2 = saturated_rate(x[8], u[1], probe.offset_max_mm, probe.offset_rate_max_mm_s)
        return np.array([v * T[0], v * T[1], v * T[2], *dq, r1, r2])

    while steps < 10 * reference.length / (v * period):
        err = reference.errors(x[:3], quat_to_matrix(x[3:7]), memory.s)
        ds = max(err.s - memory.s, 0.0)
        memory.s = err.s
        kappa = law.curvature(err, memory, ds, act)
        u = governed_rates(offset_rates_command(kappa, law.feedforward_rate(err), x[7:], act), x[7:], (), period, act)
        if err.s >= reference.length - 1e-6:
            break
        k1 = f(x, u)  # Drake's RK3 tableau (Kutta's third-order method)
        k2 = f(x + period / 2 * k1, u)
        k3 = f(x + period * (-k1 + 2 * k2), u)
        x = x + period / 6 * (k1 + 4 * k2 + k3)
        steps += 1
    return x, steps


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--controller", default="chained")
    args = parser.parse_args()
    probe = load_probe(DEFAULT_PROBE)
    reference = rmf_reference(**TWISTED)
    config = RunConfig(controller=args.controller)

    drake_times, advance_times, drake_cpu = [], [], []
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        log = simulate3d(reference, probe, config, Disturbances3D())
        drake_times.append(time.perf_counter() - t0)
        drake_cpu.append(time.process_time() - c0)
        advance_times.append(log.wall_s)
    numpy_times, numpy_cpu = [], []
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        x, steps = numpy_loop(reference, probe, make_law3d(args.controller), DEFAULT_PERIOD_S)
        numpy_times.append(time.perf_counter() - t0)
        numpy_cpu.append(time.process_time() - c0)
    sim_time = log.t[-1]
    d, a, n, dc, nc = (statistics.median(ts) for ts in (drake_times, advance_times, numpy_times, drake_cpu, numpy_cpu))
    gap = np.linalg.norm(x[:3] - log.p[-1])
    lateral = reference.lateral_errors(log.p).max()
    print(f"twisted test path, {reference.length:.1f} mm at {probe.speed_mm_s:g} mm/s = {sim_time:.1f} s simulated, "
          f"{args.controller} controller at {1 / DEFAULT_PERIOD_S:.0f} Hz, median of {args.repeats}")
    print(f"  Drake, build + run:           {d * 1e3:7.1f} ms   real-time factor {sim_time / d:6.0f}x  (goal >= 200x)")
    print(f"  Drake, Simulator.AdvanceTo:   {a * 1e3:7.1f} ms   real-time factor {sim_time / a:6.0f}x")
    print(f"  plain numpy loop:             {n * 1e3:7.1f} ms   real-time factor {sim_time / n:6.0f}x  ({steps} steps)")
    print(f"  process CPU time (about the wall time on an idle machine): Drake {dc * 1e3:.1f} ms = "
          f"{sim_time / dc:.0f}x, numpy {nc * 1e3:.1f} ms = {sim_time / nc:.0f}x")
    print(f"  Drake / numpy wall-time ratio: {d / n:.2f}   end points agree to {gap:.1e} mm; "
          f"Drake max lateral error {lateral:.1e} mm")


if __name__ == "__main__":
    main()

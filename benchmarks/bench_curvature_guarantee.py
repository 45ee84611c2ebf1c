"""The execution curvature bound under randomized runs, through the Monte Carlo machinery: each
run draws a scenario (default or left), a controller, a tissue gain error uniform in
[-gain_uncertainty, +gain_uncertainty], no additive curvature disturbance, tracker noise up to
2 mm / 4 deg, an actuation delay up to 0.5 s, a bandwidth omega in [0.01, 0.3] rad/mm, an
insertion speed in [0.5, 3] mm/s and a registration error (the scenario's spreads). Prints the
runs, the violations (runs with a sample beyond kappa_max or beyond the offset clip
kappa_max / ((1 + u) k_offset), 1e-12 relative float slack) and the time. Goal: 0 violations.
Not a test.

    python benchmarks/bench_curvature_guarantee.py [--runs 10000] [--jobs 2] [--seed 0]
"""

import argparse
import sys
import time
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # measure this checkout, not an installed one

from controllers.laws import LAWS
from planner.bundled import DATA
from sting_sim import montecarlo as mc
from sting_sim.cli import montecarlo as montecarlo_cmd

SCENARIOS = ("default", "left")
FLOAT_SLACK = 1e-12


def prepare(name: str):
    """(scenario, its spreads, the selected candidate) planned once, as `sting-sim montecarlo` does."""
    ns = SimpleNamespace(scenario=str(DATA / "scenarios" / f"{name}.toml"), scheduler=None, runs=1, seed=0, jobs=1,
                         controller=None, **{key: None for key in mc.SPREAD_NAMES})
    ws, spreads, chosen, *_ = montecarlo_cmd.prepare(ns)
    return ws.scenario, spreads, chosen


def make_task(run: int, seed: int, planned: dict, u: float) -> mc.Task:
    """Run `run`'s draws, from SeedSequence([seed, run]) as every Monte Carlo draw."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, run]))
    name = SCENARIOS[int(rng.integers(len(SCENARIOS)))]
    controller = sorted(LAWS)[int(rng.integers(len(LAWS)))]
    scenario, spreads, chosen = planned[name]
    reg = rng.normal(0.0, 1.0, 3) * [spreads.registration_mm, spreads.registration_mm,
                                     np.radians(spreads.registration_deg)]
    d = mc.Draw(gain_error=float(rng.uniform(-u, u)), kappa_disturbance=0.0, registration=tuple(map(float, reg)),
                target_shift=(0.0, 0.0), noise_seed=int(rng.integers(2**31)), noise_mm=float(rng.uniform(0, 2)),
                noise_deg=float(rng.uniform(0, 4)), delay_s=float(rng.uniform(0, 0.5)))
    path = chosen.path
    return mc.Task(run, controller, d, mc.Spreads(), str(scenario.path), tuple(path.start),
                   tuple(float(v) for v in path.coeffs), path.length, chosen.theta_T, oracle_preop=False,
                   omega=float(rng.uniform(0.01, 0.3)), speed=float(rng.uniform(0.5, 3.0)))


def violations(row: dict, kappa_max: float, k_offset: float, clip: float) -> tuple[bool, bool]:
    """(beyond kappa_max, beyond the offset clip) for one run. Without an additive disturbance
    |kappa| = k_offset (1 + eps) |offset|, so the largest |offset| follows from max |kappa|."""
    offset = row["max_abs_kappa"] / (k_offset * (1 + row["gain_error"]))
    return row["kappa_violations"] > 0, offset > clip * (1 + FLOAT_SLACK)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10_000)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    from planner.bundled import DEFAULT_PROBE
    from planner.probe import load_probe
    from sting_sim.run import actuator_model

    probe = load_probe(DEFAULT_PROBE)
    act = actuator_model(probe, probe.speed_mm_s)
    clip = act.kappa_command_max / act.k_offset
    planned = {name: prepare(name) for name in SCENARIOS}
    tasks = [make_task(i, args.seed, planned, probe.gain_uncertainty) for i in range(args.runs)]
    done = Counter()

    def progress():
        done["runs"] += 1
        if done["runs"] % 1000 == 0:
            print(f"  {done['runs']} runs, {time.perf_counter() - t0:.0f} s", flush=True)

    t0 = time.perf_counter()
    rows, interrupted = mc.execute(tasks, args.jobs, None, progress)
    wall = time.perf_counter() - t0
    flags = [violations(r, probe.kappa_max_per_mm, act.k_offset, clip) for r in rows]
    kappa_bad, offset_bad = sum(f[0] for f in flags), sum(f[1] for f in flags)
    bad = sum(f[0] or f[1] for f in flags)
    worst_kappa = max(r["max_abs_kappa"] for r in rows)
    worst_offset = max(r["max_abs_kappa"] / (act.k_offset * (1 + r["gain_error"])) for r in rows)
    print(f"curvature guarantee: {len(rows)} runs{' (interrupted)' if interrupted else ''} in {wall:.1f} s "
          f"with {args.jobs} jobs ({len(rows) / wall:.1f} runs/s)")
    print(f"  violations: {bad} runs (beyond kappa_max: {kappa_bad}, beyond the offset clip: {offset_bad}); goal 0")
    print(f"  max |kappa| {worst_kappa:.12f} /mm (kappa_max {probe.kappa_max_per_mm}); "
          f"max |offset| {worst_offset:.12f} mm (clip {clip:.12f} mm)")
    print(f"  outside the design range: {sum(bool(r['outside_design_range']) for r in rows)}; "
          f"rate-limit violations: {sum(r['offset_rate_violations'] > 0 for r in rows)}")
    by = Counter(r["controller"] for r in rows)
    reasons = Counter(r["end_reason"] for r in rows)
    print(f"  per controller: {dict(sorted(by.items()))}; ends: {dict(reasons)}")


if __name__ == "__main__":
    main()

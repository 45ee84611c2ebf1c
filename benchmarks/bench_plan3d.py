"""3-D planner speed and reach, all in one process (issue 11's goals): the default3d plan on a
built workspace (median wall time, split by stage; the workspace build, volume load + 3-D EDT,
apart since it is done once per volume), its feasible and rescued candidates; the randomized
cortical-entry to deep-target set of benchmarks/random_queries3d.py (success rate, median and p90
time per query); and OMPL 2.0.1's Vana-Owen space under RRT* on the same volume and clearance.
Prints tables; not a test.

    pip install ompl==2.0.1    # optional, for the external baseline (its nanobind build prints
                               # reference-leak warnings at exit; they are OMPL's, not ours)
    python benchmarks/bench_plan3d.py [--repeats N] [--queries N] [--ompl-queries N] [--seconds S]

The OMPL baseline (ompl_vana_owen):
- space: ob.VanaOwenStateSpace(1 / kappa_max, max_pitch), states (x, y, z, yaw, pitch), set in
  a frame whose x axis is the query's entry-to-target chord (the volume's world frame rotated
  about the entry), so that its pitch bound is measured from the plane through the chord. Our
  paths' tangents stay within tilt + kappa_max S <= 0.1 + 0.0065 * 90 = 0.69 rad of the chord,
  so the pitch bound of OMPL_MAX_PITCH = pi/3 does not restrict these queries more than ours
  (the table prints our selected paths' largest pitch in the same frame).
- position bounds: the box of the brain (the voxels not in the outside Avoid component) in that
  frame, padded by 2 mm.
- validity: ClearanceField3D's trilinear distance >= D_c at the state's position (the same
  interpolation as distance_at, written for one point since OMPL calls it once per state);
  motions checked by the space's VanaOwenMotionValidator at states every 0.25 mm of Vana-Owen
  path length (validity resolution 0.25 mm / getMaximumExtent()).
- start: the query's entry point and insertion direction. Goal: exact states (ob.GoalStates) at
  the target point, since the Vana-Owen space steers to a full state, in two variants: (1) the
  arrival direction of our selected path (only where we select one; OMPL is then told our
  answer's arrival), (2) all the fan's arrival directions (the same 61 or 121 of the query's
  cone that our planner tries), which asks OMPL the same question as ours.
- "first solution": RRT* stopped at its first exact solution (an infinite cost threshold),
  at most `seconds`; "RRT* 1 s": RRT* run for `seconds`, path-length objective.
- figures from the path interpolated every 0.25 mm: length, minimum clearance, largest |kappa|
  and the largest curvature jump: kappa_i = (T_{i+1} - T_i) / ds of the finite-difference
  tangents, jump = max |kappa_{i+1} - kappa_i| (the curvature VECTOR, so a change of turning
  plane counts as well as a change of magnitude). Ours is estimated the same way from
  CurvaturePath3D.sample(0.25); it is continuous by construction, so its estimate is about
  max|dkappa/ds| * 0.25 mm.
"""

import argparse
from collections import Counter
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from ompl_rrt import solve_rrt_star  # noqa: E402
from random_queries3d import mni_workspace, outside_depth, random_queries3d  # noqa: E402

from planner import Workspace3D, plan  # noqa: E402
from planner.names import FEASIBLE  # noqa: E402
from planner.path3d import frame_from_tangent  # noqa: E402

OMPL_MAX_PITCH = math.pi / 3
CHECK_MM = 0.25
OMPL_SEED = 1


def default_table(repeats: int):
    t0 = time.perf_counter()
    ws = Workspace3D.from_scenario("default3d")
    build = time.perf_counter() - t0
    query = ws.query()
    totals, cpu, stages = [], [], {}
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        result = plan(query, ws)
        totals.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        for name, t in result.timings_s.items():
            stages.setdefault(name, []).append(t)
    total = statistics.median(totals)
    feasible = [c for c in result.candidates if c.status == FEASIBLE]
    rescued = [c for c in feasible if c.stage != "cubic"]
    print(f"default3d, {len(query.directions)} arrival directions (goal >= 100), method {query.method}, "
          f"kappa_max {query.kappa_max:g} /mm, D_c {query.clearance_mm:g} mm:")
    print(f"  whole plan on a built workspace: median {total * 1e3:.0f} ms over {repeats} runs "
          f"(min {min(totals) * 1e3:.0f}, max {max(totals) * 1e3:.0f}; goal <= 1000 ms, {total:.2f}x the goal)")
    print(f"  CPU time of this process per plan: median {statistics.median(cpu) * 1e3:.0f} ms "
          f"(all threads; less affected by the other helpers' load than the wall time)")
    print(f"  workspace build, once per volume (volume load + 3-D EDT): {build * 1e3:.0f} ms")
    for name, t in ((k, statistics.median(v)) for k, v in stages.items()):
        print(f"  {name:40s} {t * 1e3:8.1f} ms  ({t / total * 100:4.1f} %)")
    print(f"  feasible {len(feasible)} of {len(result.candidates)}; feasible only through the obstacle cost "
          f"{len(rescued)} (goal >= 1); cubics feasible {len(feasible) - len(rescued)}")
    print("  candidates by stage/status: " + ", ".join(f"{k} {v}" for k, v in sorted(Counter(
        f"{c.stage}/{c.status}" for c in result.candidates).items())))
    chosen = result.selected_candidate
    if chosen is not None:
        print(f"  selected: {chosen.stage}, order {chosen.order}, length {chosen.length:.1f} mm, clearance "
              f"{chosen.min_clearance_mm:.2f} mm, max|kappa| {chosen.max_abs_kappa:.5f} /mm, "
              f"max|dkappa/ds| {chosen.max_abs_dkappa:.2e} /mm^2, curvature jump (0.25 mm finite differences) "
              f"{curvature_jump(chosen.path.sample(CHECK_MM).p)[1]:.2e} /mm")
    return total, query, result


def random_table(ws: Workspace3D, queries: list) -> list:
    """Plan every query; print success rate and times; return the results (None where plan raised)."""
    results, times, crashes = [], [], []
    for i, q in enumerate(queries):
        t0 = time.perf_counter()
        try:
            results.append(plan(q, ws))
        except Exception as exc:  # a benchmark reports a crash and carries on
            results.append(None)
            crashes.append((i, f"{type(exc).__name__}: {exc}"))
        times.append(time.perf_counter() - t0)
    solved = sum(r is not None and r.selected is not None for r in results)
    rescued = sum(r is not None and r.selected is not None and r.selected_candidate.stage != "cubic" for r in results)
    q0 = queries[0]
    print(f"{len(queries)} randomized queries in the MNI152 volume ({len(q0.directions)} directions in a "
          f"12 deg cone, kappa_max {q0.kappa_max:g} /mm):")
    print(f"  success (a path selected) {solved} of {len(queries)} ({solved / len(queries) * 100:.0f} %), "
          f"of which the selected path came from the obstacle cost in {rescued}")
    print(f"  time per query: median {statistics.median(times) * 1e3:.0f} ms, p90 "
          f"{np.percentile(times, 90) * 1e3:.0f} ms, max {max(times) * 1e3:.0f} ms (query {int(np.argmax(times))})")
    ok = [t for t, r in zip(times, results) if r is not None and r.selected is not None]
    no = [t for t, r in zip(times, results) if r is not None and r.selected is None]
    if ok and no:
        print(f"  median time of the solved {statistics.median(ok) * 1e3:.0f} ms, of the failed {statistics.median(no) * 1e3:.0f} ms")
    stage_medians = {k: statistics.median(r.timings_s[k] for r in results if r is not None)
                     for k in (results[0] or results[-1]).timings_s}
    print("  median per stage: " + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in stage_medians.items()))
    for i, message in crashes:
        print(f"  CRASH query {i}: {message}")
    failed = [(q, r) for q, r in zip(queries, results) if r is not None and r.selected is None]
    statuses = Counter(c.status for _, r in failed for c in r.candidates)
    print(f"  the {len(failed)} failed: their candidates' statuses " + ", ".join(f"{k} {v}" for k, v in statuses.most_common())
          + f"; {sum(crosses_midline(q) for q, _ in failed)} of them cross the midline (MNI x changes sign; "
          f"the interhemispheric fissure is Avoid); straight chord clear of D_c in {sum(chord_clear(ws, q) for q, _ in failed)} of them "
          f"(in {sum(chord_clear(ws, q) for q in queries)} of all {len(queries)})")
    bad = [i for i, r in enumerate(results) if r is not None and r.selected is not None and not dense_ok(ws, r)]
    print(f"  selected paths re-checked every 0.05 mm (trilinear clearance >= D_c, finite-difference "
          f"|kappa| <= kappa_max + 1e-5): {len(bad)} fail" + (f" (queries {bad})" if bad else ""))
    return results


def crosses_midline(q) -> bool:
    return q.start_p[0] * q.target_p[0] < 0


def chord_clear(ws, q) -> bool:
    """Whether the straight segment from start to target keeps D_c (sampled every 0.25 mm)."""
    a, b = np.array(q.start_p), np.array(q.target_p)
    n = int(np.ceil(np.linalg.norm(b - a) / CHECK_MM)) + 1
    return bool(ws.field.distance_at(a + np.linspace(0, 1, n)[:, None] * (b - a)).min() >= q.clearance_mm)


def dense_ok(ws, result) -> bool:
    q, path = result.query, result.selected_candidate.path
    samples = path.sample(0.05)
    clearance = ws.field.distance_at(samples.p).min()
    max_k = np.hypot(samples.kappa1, samples.kappa2).max()
    return bool(clearance >= q.clearance_mm - 1e-9 and max_k <= q.kappa_max + 1e-5
                and curvature_jump(path.sample(CHECK_MM).p)[0] <= q.kappa_max + 1e-5)


# OMPL


def curvature_jump(p: np.ndarray) -> tuple[float, float]:
    """(largest |kappa|, largest |kappa_{i+1} - kappa_i|) [1/mm] of the curvature vectors of
    points p (N, 3) [mm] by finite differences of the unit tangents."""
    d = np.diff(p, axis=0)
    ds = np.linalg.norm(d, axis=1)
    keep = ds > 1e-9
    d, ds = d[keep], ds[keep]
    T = d / ds[:, None]
    kappa = np.diff(T, axis=0) / (0.5 * (ds[1:] + ds[:-1]))[:, None]
    return float(np.linalg.norm(kappa, axis=1).max()), float(np.linalg.norm(np.diff(kappa, axis=0), axis=1).max())


class ChordFrame:
    """World [mm] = origin + Q @ local, Q = [chord N1 N2]: the frame OMPL plans in."""

    def __init__(self, query):
        self.origin = np.array(query.start_p)
        self.Q = frame_from_tangent(np.subtract(query.target_p, query.start_p) / np.linalg.norm(
            np.subtract(query.target_p, query.start_p)))

    def local(self, p):
        return (np.asarray(p) - self.origin) @ self.Q

    def world(self, local):
        return self.origin + np.asarray(local) @ self.Q.T

    def yaw_pitch(self, direction_world):
        t = self.Q.T @ np.asarray(direction_world)
        return math.atan2(t[1], t[0]), math.asin(max(-1.0, min(1.0, t[2])))


def _validity_checker(ws: Workspace3D, frame: ChordFrame):
    """state -> bool: trilinear distance to Avoid >= D_c at the state's position (as distance_at)."""
    A_inv = np.linalg.inv(ws.volume.grid.affine)
    M = A_inv[:3, :3] @ frame.Q
    b = A_inv[:3, :3] @ frame.origin + A_inv[:3, 3]
    m = [[float(v) for v in row] for row in M]
    b = [float(v) for v in b]
    D = ws.field.distance_mm
    n = [s - 1 for s in D.shape]
    D_c = ws.field.clearance_mm

    def valid(state) -> bool:
        x, y, z = state[0], state[1], state[2]
        v = [m[a][0] * x + m[a][1] * y + m[a][2] * z + b[a] for a in range(3)]
        if not all(0.0 <= v[a] < n[a] for a in range(3)):
            return False  # beyond the outer voxel centres: the border is Avoid
        i, j, k = int(v[0]), int(v[1]), int(v[2])
        u, w, t = v[0] - i, v[1] - j, v[2] - k
        c00 = D[i, j, k] * (1 - u) + D[i + 1, j, k] * u
        c10 = D[i, j + 1, k] * (1 - u) + D[i + 1, j + 1, k] * u
        c01 = D[i, j, k + 1] * (1 - u) + D[i + 1, j, k + 1] * u
        c11 = D[i, j + 1, k + 1] * (1 - u) + D[i + 1, j + 1, k + 1] * u
        d = (c00 * (1 - w) + c10 * w) * (1 - t) + (c01 * (1 - w) + c11 * w) * t
        return bool(d >= D_c)

    return valid


def brain_points(ws: Workspace3D) -> np.ndarray:
    """World centres [mm] of every other voxel not in the outside Avoid component (the brain's extent)."""
    inside = outside_depth(ws) > 0
    ijk = np.argwhere(inside[::2, ::2, ::2]) * 2
    return ws.volume.grid.voxel_to_world(ijk)


def ompl_vana_owen(ws, query, arrivals, brain, seconds: float, ob, og):
    """{label: (time [s], figures or None)} of the two RRT* runs (module docstring) to the goal
    states at the target point with the unit arrival tangents `arrivals` (M, 3), world frame."""
    frame = ChordFrame(query)
    lo, hi = frame.local(brain).min(axis=0) - 2.0, frame.local(brain).max(axis=0) + 2.0
    valid = _validity_checker(ws, frame)
    out = {}
    for label, stop_at_first in (("first solution", True), (f"RRT* {seconds:g} s", False)):
        space = ob.VanaOwenStateSpace(1.0 / query.kappa_max, OMPL_MAX_PITCH)
        bounds = ob.RealVectorBounds(3)
        for a in range(3):
            bounds.setLow(a, float(lo[a]))
            bounds.setHigh(a, float(hi[a]))
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)
        ss.setStateValidityChecker(valid)
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(CHECK_MM / space.getMaximumExtent())
        start = _state(space, frame, query.start_p, np.array(query.start_R)[:, 0])
        ss.setStartState(start)
        goal = ob.GoalStates(si)
        for t in arrivals:
            goal.addState(_state(space, frame, query.target_p, t))
        ss.setGoal(goal)
        elapsed, path = solve_rrt_star(ss, stop_at_first, seconds)
        if path is None:
            out[label] = (elapsed, None)
            continue
        length = path.length()
        path.interpolate(max(2, int(math.ceil(length / CHECK_MM)) + 1))
        local = np.array([[path.getState(i)[a] for a in range(3)] for i in range(path.getStateCount())])
        p = frame.world(local)
        clearance = float(ws.field.distance_at(p).min())
        max_k, jump = curvature_jump(p)
        out[label] = (elapsed, (length, clearance, max_k, jump))
    return out


def _state(space, frame, p, tangent):
    """A Vana-Owen state at world point p [mm] with world unit tangent, in the chord frame."""
    state = space.allocState()
    x = frame.local(p)
    state[0], state[1], state[2] = (float(v) for v in x)
    yaw, pitch = frame.yaw_pitch(tangent)
    state.setYaw(yaw)
    state.setPitch(pitch)
    return state


def our_figures(ws, result):
    """(length, clearance, max|kappa| estimated, curvature jump, max |pitch| in the chord frame,
    max angle from the chord) of the selected path."""
    chosen = result.selected_candidate
    samples = chosen.path.sample(CHECK_MM)
    frame = ChordFrame(result.query)
    pitch = max(abs(frame.yaw_pitch(t)[1]) for t in samples.T)
    off_chord = float(np.arccos(np.clip(samples.T @ frame.Q[:, 0], -1.0, 1.0)).max())
    max_k, jump = curvature_jump(samples.p)
    return chosen.length, chosen.min_clearance_mm, max_k, jump, pitch, off_chord


def _row(label, t, figures):
    if figures is None:
        return f"  {label:36s} {t:7.3f}s   no exact solution"
    length, clearance, max_k, jump = figures[:4]
    return f"  {label:36s} {t:7.3f}s {length:7.1f}mm {clearance:9.2f}mm {max_k:9.5f} {jump:12.2e}"


HEADER = f"  {'':36s} {'time':>8s} {'length':>8s} {'clearance':>10s} {'max|kappa|':>9s} {'kappa jump':>12s} (/mm)"
GOALS = ("our selected arrival", "the fan's arrivals")


def ompl_tables(ws, default_s, default_query, default_result, queries, results, seconds):
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError:
        print("OMPL baseline skipped: pip install ompl==2.0.1")
        return
    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(OMPL_SEED)  # RRT* samples at random: a fixed seed makes a run repeatable (on one machine)
    brain = brain_points(ws)
    print(f"OMPL Vana-Owen RRT* (R = 1/kappa_max, |pitch| <= {math.degrees(OMPL_MAX_PITCH):.0f} deg from the "
          f"chord plane, checked every {CHECK_MM} mm), default3d; goal: the target with {GOALS[0]} "
          f"(1 state) or {GOALS[1]} ({len(default_query.directions)} states):")
    print(HEADER)
    ours = our_figures(ws, default_result)
    print(_row("ours (selected; median plan time)", default_s, ours)
          + f"  (max |pitch| {math.degrees(ours[4]):.1f} deg, max angle to chord {math.degrees(ours[5]):.1f} deg)")
    for short, arrivals in (("our arrival", [default_result.selected_candidate.direction]),
                            ("fan's arrivals", default_query.directions)):
        for label, (t, figures) in ompl_vana_owen(ws, default_query, arrivals, brain, seconds, ob, og).items():
            print(_row(f"OMPL {label}, {short}", t, figures))
    if not queries:
        return
    rows = []
    for q, r in zip(queries, results):
        ours = our_figures(ws, r) if r is not None and r.selected is not None else None
        runs = {GOALS[1]: ompl_vana_owen(ws, q, q.directions, brain, seconds, ob, og)}
        if ours is not None:
            runs[GOALS[0]] = ompl_vana_owen(ws, q, [r.selected_candidate.direction], brain, seconds, ob, og)
        rows.append((ours, runs))
    print()
    solved_ours = [u for u, _ in rows if u is not None]
    print(f"OMPL Vana-Owen RRT* on {len(rows)} randomized queries; ours solved {len(solved_ours)}:")
    if solved_ours:
        print(f"  ours (selected): median clearance {statistics.median(u[1] for u in solved_ours):.2f} mm, median "
              f"curvature jump {statistics.median(u[3] for u in solved_ours):.2e} /mm (max {max(u[3] for u in solved_ours):.2e}), "
              f"max |pitch| from the chord plane {math.degrees(max(u[4] for u in solved_ours)):.1f} deg, "
              f"max angle to the chord {math.degrees(max(u[5] for u in solved_ours)):.1f} deg")
    for goal in GOALS[::-1]:
        asked = [(u, runs[goal]) for u, runs in rows if goal in runs]
        print(f"  goal {goal} ({len(asked)} queries):")
        for label in next(iter(asked))[1]:
            found = [o[label] for _, o in asked if o[label][1] is not None]
            line = f"    {label:16s} solved {len(found):3d} of {len(asked)}"
            if found:
                line += (f", median time {statistics.median(t for t, _ in found):.3f} s (max {max(t for t, _ in found):.3f}), "
                         f"median clearance {statistics.median(f[1] for _, f in found):.2f} mm, median max|kappa| "
                         f"{statistics.median(f[2] for _, f in found):.5f} /mm, median curvature jump "
                         f"{statistics.median(f[3] for _, f in found):.2e} /mm (max {max(f[3] for _, f in found):.2e})")
            print(line)
            both = [(u, o[label][1]) for u, o in asked if u is not None and o[label][1] is not None]
            if both:
                print(f"      on the {len(both)} both solved: median length OMPL / ours "
                      f"{statistics.median(f[0] / u[0] for u, f in both):.3f}, median clearance ours "
                      f"{statistics.median(u[1] for u, _ in both):.2f} mm vs OMPL {statistics.median(f[1] for _, f in both):.2f} mm")
        solved = [any(o[1] is not None for o in runs.values()) for _, runs in asked]
        print(f"    solved only by OMPL (either run): {sum(s and u is None for s, (u, _) in zip(solved, asked))}; "
              f"only by ours: {sum(not s and u is not None for s, (u, _) in zip(solved, asked))}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--queries", type=int, default=50)
    parser.add_argument("--ompl-queries", type=int, default=50, help="the first N of the randomized set")
    parser.add_argument("--seconds", type=float, default=1.0, help="RRT* time limit")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    t_all = time.perf_counter()
    default_s, query, result = default_table(args.repeats)
    print()
    t0 = time.perf_counter()
    ws = mni_workspace()
    queries = random_queries3d(ws, args.queries, seed=args.seed)
    print(f"(MNI workspace and {len(queries)} queries built in {time.perf_counter() - t0:.1f} s, seed {args.seed})")
    results = random_table(ws, queries)
    print()
    ompl_tables(ws, default_s, query, result, queries[: args.ompl_queries], results[: args.ompl_queries], args.seconds)
    print()
    print(f"(all in {time.perf_counter() - t_all:.0f} s; wall times on a shared 2-core machine, under load)")


if __name__ == "__main__":
    main()

"""The price of a certified clearance, in one process: the default 2-D plan and the default3d plan
on built workspaces, timed alternately with the certified verdict (planner.clearance) and with the
verdict it replaced (the minimum of the interpolated distance at the samples, which can overstate
the true clearance), as medians and their ratio; and how far the certified figure of every
candidate lies from a dense exact computation. Prints a table; not a test.

    python benchmarks/bench_clearance.py [--repeats N]
"""

import argparse
import statistics
import time
from contextlib import contextmanager

import numpy as np
from scipy.spatial import cKDTree

from planner import Workspace, Workspace3D, plan
from planner.cspace import ClearanceField
from planner.cspace3d import ClearanceField3D
from planner.path3d import sample_paths_3d


def interpolated_2d(self, s, x, y, max_kappa, required_mm=None):
    """The verdict before planner.clearance: the bilinear distance's minimum at the samples."""
    return np.where(self.grid.contains(x, y), self.distance_at(x, y), 0.0).min(axis=1)


def interpolated_3d(self, s, points, max_kappa, required_mm=None):
    inside = self.grid.contains(points)
    return np.where(inside, self.distance_at(points.reshape(-1, 3)).reshape(inside.shape), 0.0).min(axis=1)


@contextmanager
def interpolated_verdict():
    saved = ClearanceField.certified_clearance, ClearanceField3D.certified_clearance
    ClearanceField.certified_clearance, ClearanceField3D.certified_clearance = interpolated_2d, interpolated_3d
    try:
        yield
    finally:
        ClearanceField.certified_clearance, ClearanceField3D.certified_clearance = saved


def alternate(ws, repeats):
    """Median plan times [s] (certified, interpolated), the two timed in turn."""
    query = ws.query()
    plan(query, ws)
    certified, interpolated = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        plan(query, ws)
        certified.append(time.perf_counter() - t0)
        with interpolated_verdict():
            t0 = time.perf_counter()
            plan(query, ws)
            interpolated.append(time.perf_counter() - t0)
    return statistics.median(certified), statistics.median(interpolated)


def gaps_3d(ws):
    """(true - certified) [mm] of every default3d candidate, the truth from a KD-tree over the
    Avoid voxels near the paths, the paths sampled every 0.02 mm."""
    result = plan(ws.query(), ws)
    cands = [c for c in result.candidates if c.path is not None]
    _, p, _ = sample_paths_3d([c.path for c in cands], 0.02)
    lo, hi = p.reshape(-1, 3).min(0) - 12, p.reshape(-1, 3).max(0) + 12
    sites = ws.volume.grid.voxel_to_world(np.argwhere(ws.volume.avoid))
    sites = sites[np.all((sites >= lo) & (sites <= hi), axis=1)]
    truth = np.minimum(cKDTree(sites).query(p.reshape(-1, 3))[0].reshape(p.shape[:2]).min(1), 12.0)
    return truth, np.array([c.min_clearance_mm for c in cands])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    print(f"{'plan':10s} {'certified':>10s} {'interpolated':>13s} {'ratio':>6s}")
    for name, make, repeats in (("default", Workspace, args.repeats), ("default3d", Workspace3D, max(3, args.repeats // 3))):
        ws = make.from_scenario(name)
        certified, interpolated = alternate(ws, repeats)
        print(f"{name:10s} {certified * 1e3:8.1f} ms {interpolated * 1e3:11.1f} ms {certified / interpolated:6.3f}")
    truth, certified = gaps_3d(Workspace3D.from_scenario("default3d"))
    near = (truth >= 4.0) & (truth < 6.0)
    print(f"default3d, {len(truth)} candidates: certified - true clearance max {np.max(certified - truth):+.5f} mm "
          f"(never positive); within 2 mm of D_c ({near.sum()}) at most {np.max(truth[near] - certified[near]):.4f} mm under")


if __name__ == "__main__":
    main()

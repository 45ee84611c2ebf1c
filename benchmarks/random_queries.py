"""Randomized cortical-entry to deep-target queries on MNI152 coronal slices, for benchmarks.

The slices come from `sting_sim.atlas` (the atlas extra: nilearn). A query's entry is a point
5-6 mm inside the brain outline (its distance to the Avoid region outside the brain) whose
inward normal is within 1 rad of the direction to the target (a burr hole on the near side),
heading at the target within +-0.15 rad (aimed, as a surgeon would); its target is a point at
least 20 mm deep, in deep grey (Careful) or white matter, with at least 5 mm of clearance,
40-90 mm from the entry; the fan has 31 arrival headings within 0.4 rad of the chord. Seeded: the same seed gives the same set.
"""

import numpy as np
from scipy import ndimage as ndi

from planner import RiskMap, Workspace
from planner.bundled import DEFAULT_PROBE
from planner.probe import load_probe

SLICES_MNI_Y = (-20.0, -8.0, 0.0, 8.0)
KAPPA_MAX = 0.0065  # the tracking-margin bound the bundled scenarios plan at


def slice_workspaces() -> list[Workspace]:
    from sting_sim.atlas import build_riskmap

    probe = load_probe(DEFAULT_PROBE)
    return [Workspace(build_riskmap(y), probe) for y in SLICES_MNI_Y]


def _outside_distance(riskmap: RiskMap) -> np.ndarray:
    """Distance [mm] of each pixel centre to the Avoid component that touches the image border."""
    labels, _ = ndi.label(riskmap.avoid)
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    outside = np.isin(labels, border[border > 0])
    return ndi.distance_transform_edt(~outside, sampling=riskmap.mm_per_px)


def random_queries(workspaces, count: int, seed: int = 0):
    """`count` (workspace index, query) pairs, spread over the workspaces."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        k = i % len(workspaces)
        ws = workspaces[k]
        depth = _outside_distance(ws.riskmap)
        gy, gx = np.gradient(depth)  # rows grow downwards: world dy = -d/drow
        clearance = ws.field.distance_mm
        entries = np.argwhere((depth >= 5.0) & (depth <= 6.0) & (clearance >= 5.0))
        targets = np.argwhere((depth >= 20.0) & (clearance >= 5.0) & (ws.riskmap.levels <= 102))
        while True:
            er, ec = entries[rng.integers(len(entries))]
            tr, tc = targets[rng.integers(len(targets))]
            (ex, ey), (tx, ty) = ws.riskmap.grid.pixel_centre(er, ec), ws.riskmap.grid.pixel_centre(tr, tc)
            chord = float(np.arctan2(ty - ey, tx - ex))
            normal = float(np.arctan2(-gy[er, ec], gx[er, ec]))
            if 40.0 <= np.hypot(tx - ex, ty - ey) <= 90.0 and abs(np.angle(np.exp(1j * (normal - chord)))) < 1.0:
                break
        heading = chord + float(rng.uniform(-0.15, 0.15))
        thetas = tuple(np.linspace(chord - 0.4, chord + 0.4, 31))
        out.append((k, ws.query(start=(float(ex), float(ey), heading, 0.0), target=(float(tx), float(ty), 0.0),
                                thetas=thetas, kappa_max=KAPPA_MAX)))
    return out

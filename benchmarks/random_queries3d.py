"""Randomized cortical-entry to deep-target queries in the bundled MNI152 risk volume
(data/volumes/mni152_risk.nii.gz, 1 mm), for benchmarks: the 3-D twin of random_queries.py.

Rules, all in the volume's world frame (NIfTI RAS, mm):
- depth = the distance [mm] of a voxel centre to the Avoid component that touches the volume's
  border (the outside of the brain), by an exact EDT with the voxel sizes.
- entry: a voxel centre with 5 <= depth <= 6 mm and clearance (the workspace's distance to any
  Avoid) >= 5 mm, whose inward normal (the gradient of depth) is within 1 rad of the direction to
  the target: a burr hole on the near side; on the upper convexity (MNI z >= ENTRY_MIN_Z_MM) and
  in the target's hemisphere, both at least MIDLINE_MM from the midline (x = 0), as burr holes
  are (no entry on the medial fissure or the basal cisterns, no path across the midline).
- target: a voxel centre with depth >= 20 mm, clearance >= 5 mm and level Careful (deep grey),
  Common or Accessible (white matter), 50-90 mm from the entry.
- insertion direction: the entry-to-target chord tilted by a uniform random angle in [0, 0.1] rad
  about a uniform random axis perpendicular to it (aimed, as a surgeon would).
- fan: CONE_DEG = 12 deg around the chord, COUNT = 61 arrival directions (planner.fan3d.cone_directions);
  kappa_max = 0.0065 /mm, the tracking-margin bound the bundled scenarios plan at; the probe's
  dkappa_max and clearance (the bundled probe: D_c = 4 mm).
Seeded: the same seed gives the same set.
"""

import math

import numpy as np
from scipy import ndimage as ndi

from planner import Workspace3D
from planner.bundled import DEFAULT_PROBE, MNI_RISK_VOLUME
from planner.probe import load_probe
from planner.riskmap import LEVELS
from planner.volume import load_risk_volume

KAPPA_MAX = 0.0065
CONE_DEG, COUNT = 12.0, 61
ENTRY_DEPTH_MM = (5.0, 6.0)
TARGET_DEPTH_MM = 20.0
MIN_CLEARANCE_MM = 5.0
DISTANCE_MM = (50.0, 90.0)
MAX_NORMAL_ANGLE = 1.0  # rad, between the entry's inward normal and the direction to the target
MAX_TILT = 0.1  # rad, between the insertion direction and the chord
ENTRY_MIN_Z_MM = 0.0  # MNI z of the entry: above the AC-PC plane
MIDLINE_MM = 5.0  # |x| of entry and target
TARGET_LEVELS = LEVELS[:3]  # Accessible, Common, Careful


def mni_workspace() -> Workspace3D:
    """The bundled MNI152 risk volume with the bundled probe (volume load + 3-D EDT)."""
    return Workspace3D(load_risk_volume(MNI_RISK_VOLUME), load_probe(DEFAULT_PROBE))


def outside_depth(ws: Workspace3D) -> np.ndarray:
    """Distance [mm] of each voxel centre to the Avoid component that touches the volume's border."""
    labels, _ = ndi.label(ws.volume.avoid)
    faces = [labels[0], labels[-1], labels[:, 0], labels[:, -1], labels[:, :, 0], labels[:, :, -1]]
    border = np.unique(np.concatenate([f.ravel() for f in faces]))
    outside = np.isin(labels, border[border > 0])
    return ndi.distance_transform_edt(~outside, sampling=ws.volume.grid.voxel_sizes_mm)


def _inward_normals(depth: np.ndarray, ws: Workspace3D, voxels: np.ndarray) -> np.ndarray:
    """Unit world gradients of depth at integer voxels (N, 3): grad_world = A^-T grad_voxel."""
    g = np.stack([np.gradient(depth, axis=a)[tuple(voxels.T)] for a in range(3)], axis=1)
    g = g @ np.linalg.inv(ws.volume.grid.affine[:3, :3])
    return g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)


def _tilted(chord: np.ndarray, rng) -> np.ndarray:
    """The unit chord rotated by a uniform angle in [0, MAX_TILT] about a random perpendicular axis."""
    u = chord / np.linalg.norm(chord)
    helper = np.eye(3)[np.argmin(np.abs(u))]
    a = np.cross(u, helper)
    a /= np.linalg.norm(a)
    b = np.cross(u, a)
    phi, tilt = rng.uniform(0.0, 2 * math.pi), rng.uniform(0.0, MAX_TILT)
    return math.cos(tilt) * u + math.sin(tilt) * (math.cos(phi) * a + math.sin(phi) * b)


def random_queries3d(ws: Workspace3D, count: int, seed: int = 0) -> list:
    """`count` validated PlanQuery3D in `ws` (the MNI workspace) by the module's rules."""
    rng = np.random.default_rng(seed)
    depth = outside_depth(ws)
    clearance = ws.field.distance_mm
    entries = np.argwhere((depth >= ENTRY_DEPTH_MM[0]) & (depth <= ENTRY_DEPTH_MM[1]) & (clearance >= MIN_CLEARANCE_MM))
    targets = np.argwhere((depth >= TARGET_DEPTH_MM) & (clearance >= MIN_CLEARANCE_MM)
                          & np.isin(ws.volume.levels, TARGET_LEVELS))
    normals = _inward_normals(depth, ws, entries)
    entry_p, target_p = ws.volume.grid.voxel_to_world(entries), ws.volume.grid.voxel_to_world(targets)
    out = []
    while len(out) < count:
        e, t = rng.integers(len(entries)), rng.integers(len(targets))
        chord = target_p[t] - entry_p[e]
        distance = float(np.linalg.norm(chord))
        if not DISTANCE_MM[0] <= distance <= DISTANCE_MM[1]:
            continue
        if math.acos(np.clip(normals[e] @ chord / distance, -1.0, 1.0)) >= MAX_NORMAL_ANGLE:
            continue
        x_e, x_t = entry_p[e][0], target_p[t][0]
        if entry_p[e][2] < ENTRY_MIN_Z_MM or min(abs(x_e), abs(x_t)) < MIDLINE_MM or x_e * x_t < 0:
            continue
        out.append(ws.query(start_p=tuple(entry_p[e]), start_direction=tuple(_tilted(chord, rng)),
                            target_p=tuple(target_p[t]), cone_deg=CONE_DEG, count=COUNT, kappa_max=KAPPA_MAX))
    return out

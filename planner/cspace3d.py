"""The 3-D clearance field: distance to Avoid voxels, the twin of `planner.cspace` on a
`planner.frame3d.VoxelGrid` (the maths is the same, written once in cspace.distance_fields).

Distance convention: the distance of a world point to Avoid is the Euclidean distance [mm] to the
*centre* of the nearest Avoid voxel, exact at voxel centres (scipy's exact EDT with the voxel
sizes as `sampling`) and trilinear in between. EDT with per-axis sampling measures distances in
the frame spanned by the affine's columns, which equals the world distance exactly when the
columns are orthogonal: an axis-aligned, anisotropic, flipped or rotated (oblique) grid is fine,
since a rotation preserves distances. A sheared affine (columns not orthogonal) would get wrong
distances, so it is refused with InputError; resample such a volume onto an orthogonal grid first.
"""

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from planner.clearance import certified_distance, certified_min_clearance
from planner.cspace import distance_fields
from planner.errors import InputError
from planner.frame3d import VoxelGrid
from planner.volume import RiskVolume

SHEAR_TOLERANCE = 1e-6  # |cos| of the angle between two affine columns


@dataclass(frozen=True)
class ClearanceField3D:
    """Distance to Avoid at every voxel centre [mm] and the configuration space, on `grid`."""

    grid: VoxelGrid
    distance_mm: np.ndarray  # >= 0, 0 on Avoid voxels
    signed_mm: np.ndarray  # distance outside Avoid, minus the depth (to the nearest free centre) inside
    cspace: np.ndarray  # bool, True = voxel centre closer than D_c to an Avoid centre
    clearance_mm: float  # D_c

    def distance_at(self, points) -> np.ndarray:
        """Distance [mm] to the nearest Avoid voxel centre at world points [mm] (N, 3), trilinear."""
        return self.grid.sample_trilinear(self.distance_mm, points)

    @cached_property
    def avoid(self) -> np.ndarray:
        """The Avoid voxels (I, J, K): the only ones at distance 0."""
        return self.distance_mm == 0

    def certified_clearance(self, s, points, max_kappa, required_mm: float | None = None) -> np.ndarray:
        """Certified clearance [mm] of each of B paths sampled at arc lengths s (B, M) [mm] at
        world points (B, M, 3) [mm], of curvature at most max_kappa (B,) [1/mm]: a lower bound of
        the distance from the continuous path to the nearest Avoid voxel centre
        (planner.clearance.certified_min_clearance), exact where it decides whether the path
        keeps `required_mm` (default D_c). Samples outside the volume count as 0."""
        v = self.grid.world_to_voxel(points)
        interpolated = self.grid.interpolate_at_voxels(self.distance_mm, v)
        required = self.clearance_mm if required_mm is None else required_mm
        return certified_min_clearance(s, v, self.grid.contains(points), interpolated, self.avoid,
                                       self.grid.voxel_sizes_mm, max_kappa, required)

    def certified_distance_at(self, points, exact_below_mm: float | None = None) -> np.ndarray:
        """A certified lower bound [mm] of the distance to the nearest Avoid voxel centre at world
        points (N, 3) [mm] in the volume, exact where it is under `exact_below_mm` (default D_c)."""
        v = self.grid.world_to_voxel(points)
        interpolated = self.grid.interpolate_at_voxels(self.distance_mm, v)
        below = self.clearance_mm if exact_below_mm is None else exact_below_mm
        return certified_distance(v, interpolated, self.avoid, self.grid.voxel_sizes_mm, below)

    def signed_distance_at(self, points) -> np.ndarray:
        """Distance to Avoid outside it, minus the penetration depth inside it [mm], at world points (N, 3)."""
        return self.grid.sample_trilinear(self.signed_mm, points)

    def signed_with_gradient(self, points):
        """The trilinear signed distance [mm] at world points (N, 3) and its exact world gradient (N, 3)."""
        return self.grid.trilinear_with_gradient(self.signed_mm, points)


def check_orthogonal(grid: VoxelGrid) -> None:
    """InputError unless the affine's voxel axes are orthogonal (no shear)."""
    cols = grid.affine[:3, :3] / grid.voxel_sizes_mm
    cos = cols.T @ cols - np.eye(3)
    if np.abs(cos).max() > SHEAR_TOLERANCE:
        raise InputError("the volume's affine is sheared (voxel axes not orthogonal, max |cos| = "
                         f"{np.abs(cos).max():.3g}); distances need an orthogonal grid: resample it first")


def build_clearance_field_3d(volume: RiskVolume, clearance_mm: float) -> ClearanceField3D:
    """Distance field and configuration space of `volume` for required clearance D_c [mm].

    A volume with no Avoid voxel gets a distance larger than its diagonal everywhere.
    """
    grid = volume.grid
    check_orthogonal(grid)
    sizes = grid.voxel_sizes_mm
    diagonal = float(np.linalg.norm(sizes * np.array(grid.shape)))
    distance, signed = distance_fields(volume.avoid, sizes, 2.0 * diagonal)
    return ClearanceField3D(grid, distance, signed, distance < clearance_mm, float(clearance_mm))

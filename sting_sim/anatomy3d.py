"""Surface meshes of a risk volume's anatomy, in the world frame of `planner.frame3d` (NIfTI RAS+ mm).

Two surfaces, by marching cubes (scikit-image) on a lightly smoothed 0/1 mask:
  brain       the outer boundary of everything that is not outside the head: the complement of
              the Avoid voxels connected to the volume's faces (ventricles and other enclosed
              Avoid are filled in; fissures open to the outside stay open)
  ventricles  Avoid voxels enclosed by non-Avoid tissue within a coronal plane, as
              `sting_sim.atlas` defines them ("CSF enclosed by tissue", judged per coronal plane
              because in 3-D the ventricles reach the cisterns through thin channels), in pockets
              of at least VENTRICLE_MIN_VOXELS wrapped in the Warning band that the atlas puts
              around ventricles (a volume without that band, e.g. a user's segmentation mapped
              to Avoid only, shows no ventricles)
Marching cubes returns continuous voxel coordinates (voxel centres at integers, the convention of
`planner.frame3d`), which go to the world through the full affine, so oblique, flipped and
anisotropic volumes place their surfaces correctly; faces are wound counter-clockwise seen from
outside in the world (a flipped affine reverses them back).
"""

from dataclasses import dataclass

import numpy as np
from scipy import ndimage as ndi

from planner.errors import InputError
from planner.frame3d import VoxelGrid
from planner.riskmap import AVOID, LEVELS
from planner.volume import RiskVolume

WARNING = LEVELS[3]
VENTRICLE_MIN_VOXELS = 100  # [voxels] smaller enclosed pockets are cut sulci, not ventricles
VENTRICLE_MIN_WARNING = 0.5  # fraction of a pocket's non-Avoid neighbours that must be Warning
SMOOTHING_MM = 1.0  # Gaussian sigma before marching cubes: rounds off the voxel staircase
BRAIN_STEP_VOXELS = 2  # marching-cubes step: keeps the brain surface near 75 k triangles at 1 mm
VENTRICLE_STEP_VOXELS = 1


@dataclass(frozen=True)
class SurfaceMesh:
    """A closed triangle surface: `vertices_mm` (N, 3) world RAS [mm], `faces` (M, 3) int32
    indices, counter-clockwise seen from outside (normals point out)."""

    vertices_mm: np.ndarray
    faces: np.ndarray

    @property
    def n_triangles(self) -> int:
        return len(self.faces)

    def enclosed_volume_mm3(self) -> float:
        """Signed enclosed volume [mm^3] (divergence theorem): positive when faces wind outwards."""
        a, b, c = (self.vertices_mm[self.faces[:, i]] for i in range(3))
        return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


@dataclass(frozen=True)
class Anatomy:
    """The surfaces drawn in the 3-D views (world RAS mm)."""

    brain: SurfaceMesh
    ventricles: SurfaceMesh | None  # None when the volume has no ventricle


def brain_mask(levels: np.ndarray) -> np.ndarray:
    """Voxels inside the head: all but the Avoid voxels connected (face neighbours) to the volume's faces."""
    labels, _ = ndi.label(levels == AVOID)
    faces = np.concatenate([np.moveaxis(labels, axis, 0)[[0, -1]].ravel() for axis in range(3)])
    return ~np.isin(labels, np.unique(faces[faces > 0]))


def coronal_axis(grid: VoxelGrid) -> int:
    """The voxel axis (0, 1 or 2) that runs most nearly along world y (anterior): coronal planes are across it."""
    directions = grid.affine[:3, :3] / grid.voxel_sizes_mm
    return int(np.argmax(np.abs(directions[1])))


def ventricle_mask(levels: np.ndarray, grid: VoxelGrid, min_voxels: int = VENTRICLE_MIN_VOXELS) -> np.ndarray:
    """Avoid voxels enclosed by other levels within their coronal plane, in 3-D components of at
    least `min_voxels` that are wrapped in Warning (the atlas's band around the ventricles: most
    of their non-Avoid neighbours are Warning; enclosed sulcal pockets border cortex instead)."""
    avoid = levels == AVOID
    axis = coronal_axis(grid)
    in_plane = ndi.generate_binary_structure(3, 1)
    in_plane[tuple(0 if a == axis else 1 for a in range(3))] = False
    in_plane[tuple(2 if a == axis else 1 for a in range(3))] = False
    labels, _ = ndi.label(avoid, structure=in_plane)
    edge = np.zeros(levels.shape, bool)
    for a in range(3):
        if a != axis:  # the plane's own border; the faces across the coronal axis are planes themselves
            index = [slice(None)] * 3
            index[a] = [0, -1]
            edge[tuple(index)] = True
    enclosed = avoid & ~np.isin(labels, np.unique(labels[edge & avoid]))
    parts, n = ndi.label(enclosed)
    index = np.arange(1, n + 1)
    sizes = ndi.sum(enclosed, parts, index=index)
    shell = ndi.grey_dilation(parts, size=(3, 3, 3)) * ~avoid  # each component's non-Avoid neighbours
    warning = ndi.sum(levels == WARNING, shell, index=index) / np.maximum(ndi.sum(shell > 0, shell, index=index), 1)
    return np.isin(parts, index[(sizes >= min_voxels) & (warning >= VENTRICLE_MIN_WARNING)])


def mask_surface(mask: np.ndarray, grid: VoxelGrid, step_voxels: int = 1,
                 smoothing_mm: float = SMOOTHING_MM) -> SurfaceMesh | None:
    """The boundary of `mask` (bool, grid.shape) in world coordinates [mm]: the 0.5 level of the
    mask smoothed by a Gaussian of `smoothing_mm` (per axis in voxels by the voxel sizes), padded
    by one voxel so that it closes at the volume's faces; None when the mask is empty. A mask
    thinner than the smoothing (a brain one voxel thick, a speck) is drawn unsmoothed, and where
    marching cubes at `step_voxels` misses it (it samples every step-th voxel, so a sheet one voxel
    thick is found or not by the parity of its slice) it is drawn at every voxel."""
    from skimage.measure import marching_cubes

    if not mask.any():
        return None
    padded = np.pad(mask, 1).astype(np.float32)
    smooth = ndi.gaussian_filter(padded, smoothing_mm / grid.voxel_sizes_mm)
    level_set = smooth if smooth.max() > 0.5 else padded
    try:
        verts, faces, _, _ = marching_cubes(level_set, 0.5, step_size=step_voxels, allow_degenerate=False)
    except RuntimeError:  # "No surface found": the coarse step stepped over it
        verts, faces, _, _ = marching_cubes(level_set, 0.5, step_size=1, allow_degenerate=False)
    world = grid.voxel_to_world(verts - 1.0)  # undo the padding: voxel centres at integers
    mesh = SurfaceMesh(world, faces.astype(np.int32))
    if mesh.enclosed_volume_mm3() < 0:  # a left-handed (flipped) affine mirrors the winding
        mesh = SurfaceMesh(world, np.ascontiguousarray(faces[:, ::-1]))
    return mesh


def anatomy_meshes(volume: RiskVolume) -> Anatomy:
    """The brain and ventricle surfaces of `volume` (see the module docstring)."""
    brain = mask_surface(brain_mask(volume.levels), volume.grid, BRAIN_STEP_VOXELS)
    ventricles = mask_surface(ventricle_mask(volume.levels, volume.grid), volume.grid, VENTRICLE_STEP_VOXELS)
    if brain is None:
        raise InputError("the volume has no brain: every voxel is Avoid connected to its faces")
    return Anatomy(brain, ventricles)

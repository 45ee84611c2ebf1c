"""The 3-D world frame and its link to voxels: one affine, as in NIfTI.

World frame (mm): NIfTI RAS+ scanner/template coordinates, x to the subject's Right, y Anterior,
z Superior. A volume of shape (I, J, K) carries a 4x4 affine A; voxel (i, j, k) has its *centre*
at A @ [i, j, k, 1] and covers continuous voxel coordinates [i - 0.5, i + 0.5) x ... . The affine
may be oblique (rotated), anisotropic or flipped (negative diagonal); it must be finite and
invertible. Continuous voxel coordinates are the same numbers scipy.ndimage.map_coordinates takes.
"""

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import map_coordinates

from planner.errors import InputError


def check_affine(affine, where: str = "affine") -> np.ndarray:
    """The affine as a float 4x4 array; InputError unless finite, [0 0 0 1] at the bottom and invertible."""
    a = np.asarray(affine, float)
    if a.shape != (4, 4):
        raise InputError(f"{where}: an affine is 4x4, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{where}: the affine has non-finite entries")
    if not np.allclose(a[3], [0, 0, 0, 1]):
        raise InputError(f"{where}: the affine's last row must be [0, 0, 0, 1], got {a[3].tolist()}")
    if not np.linalg.cond(a[:3, :3]) < 1e12:  # scale-free: a 0.1 mm voxel is fine, a collapsed axis is not
        raise InputError(f"{where}: the affine is not invertible (a voxel has no volume)")
    return a


@dataclass(frozen=True, eq=False)
class VoxelGrid:
    """Volume geometry: `shape` = (I, J, K) voxels and the 4x4 voxel-centre -> world [mm] `affine`."""

    shape: tuple[int, int, int]
    affine: np.ndarray

    def __post_init__(self):
        shape = tuple(int(n) for n in np.atleast_1d(self.shape))
        if len(shape) != 3 or min(shape) < 1:
            raise InputError(f"a voxel grid is 3-D with at least one voxel per axis, got shape {self.shape}")
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "affine", check_affine(self.affine))
        object.__setattr__(self, "_inverse", np.linalg.inv(self.affine))

    def __eq__(self, other):
        return isinstance(other, VoxelGrid) and self.shape == other.shape and np.array_equal(self.affine, other.affine)

    @property
    def voxel_sizes_mm(self) -> np.ndarray:
        """Length [mm] of one voxel step along i, j, k: the column norms of the affine's 3x3 part."""
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    def voxel_to_world(self, ijk) -> np.ndarray:
        """World points [mm] (N, 3) of continuous voxel coordinates (N, 3)."""
        ijk = np.asarray(ijk, float)
        return ijk @ self.affine[:3, :3].T + self.affine[:3, 3]

    def world_to_voxel(self, points) -> np.ndarray:
        """Continuous voxel coordinates (N, 3) of world points [mm] (N, 3); integers at voxel centres."""
        points = np.asarray(points, float)
        return points @ self._inverse[:3, :3].T + self._inverse[:3, 3]

    def contains(self, points) -> np.ndarray:
        """True where a world point [mm] lies in a voxel of the grid (half-open: [-0.5, n - 0.5))."""
        v = self.world_to_voxel(points)
        return np.all((v >= -0.5) & (v < np.array(self.shape) - 0.5), axis=-1)

    def sample_trilinear(self, field: np.ndarray, points) -> np.ndarray:
        """Trilinear interpolation of a per-voxel-centre `field` (I, J, K) at world points [mm] (N, 3).

        Outside the box of voxel centres the nearest face value is held.
        """
        return self.interpolate_at_voxels(field, self.world_to_voxel(points))

    @staticmethod
    def interpolate_at_voxels(field: np.ndarray, v) -> np.ndarray:
        """Trilinear interpolation of a per-voxel-centre `field` at continuous voxel coordinates
        v (..., 3), the nearest face value held beyond the box of voxel centres."""
        v = np.asarray(v, float)
        return map_coordinates(field, v.reshape(-1, 3).T, order=1, mode="nearest").reshape(v.shape[:-1])

    def trilinear_with_gradient(self, field: np.ndarray, points):
        """Trilinear interpolant of a per-voxel-centre `field` at world points [mm] (N, 3) and its
        exact gradient in WORLD coordinates (N, 3) [field units per mm], for an optimiser.

        The interpolant is the one `sample_trilinear` evaluates. Its voxel-coordinate gradient g_v
        is carried to the world by the chain rule through v = A^-1 p: grad_p = A^-T g_v. Points
        beyond the outer voxel centres are clamped to them (zero outward gradient).
        """
        raw = self.world_to_voxel(points).reshape(-1, 3)
        n = np.array(self.shape)
        v = np.clip(raw, 0.0, n - 1.0)
        base = np.minimum(v.astype(np.intp), np.maximum(n - 2, 0))
        tx, ty, tz = (v - base).T
        strides = np.array([n[1] * n[2], n[2], 1]) * (n > 1)  # a one-voxel axis has no neighbour
        flat = base @ np.array([n[1] * n[2], n[2], 1])
        f = np.ravel(field)
        (f000, f001, f010, f011, f100, f101, f110, f111) = (
            f.take(flat + np.dot(corner, strides)) for corner in np.ndindex(2, 2, 2))
        # along x, then y, then z; the derivatives of each stage alongside
        a00, a01, a10, a11 = (lo + tx * (hi - lo) for lo, hi in ((f000, f100), (f001, f101), (f010, f110), (f011, f111)))
        dx00, dx01, dx10, dx11 = f100 - f000, f101 - f001, f110 - f010, f111 - f011
        b0, b1 = a00 + ty * (a10 - a00), a01 + ty * (a11 - a01)
        value = b0 + tz * (b1 - b0)
        g_v = np.empty((len(v), 3))
        g_v[:, 0] = (dx00 + ty * (dx10 - dx00)) * (1 - tz) + (dx01 + ty * (dx11 - dx01)) * tz
        g_v[:, 1] = (a10 - a00) * (1 - tz) + (a11 - a01) * tz
        g_v[:, 2] = b1 - b0
        g_v[raw != v] = 0.0  # clamped: the interpolant is constant along that voxel axis
        grad = g_v @ self._inverse[:3, :3]  # rows: g_v^T A^-1 = (A^-T g_v)^T
        shape = np.shape(points)[:-1]
        return value.reshape(shape), grad.reshape(shape + (3,))

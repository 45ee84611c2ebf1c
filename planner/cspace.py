"""Configuration space and the clearance (distance-to-Avoid) field.

Distance convention: the distance of a world point to Avoid is the Euclidean distance to the
*centre* of the nearest Avoid pixel. It is exact at pixel centres (an exact Euclidean distance
transform: OpenCV's in 2-D, scipy's in 3-D) and bilinearly interpolated between them, which is
exact along a straight Avoid edge and, near an isolated Avoid pixel at distance d, errs by at
most h²/(8 (d - 0.71 h)) (h = mm_per_px): 0.03 mm at d = 4 mm, h = 1 mm.
A point is safe when that distance is at least the required clearance D_c. The configuration
space is Avoid dilated by D_c: exactly the pixels whose centre is closer than D_c to an Avoid
centre (an OpenCV dilation with a disk; tests check it against the EDT threshold).
"""

import math
import numbers
from dataclasses import dataclass, replace
from functools import cached_property

import cv2
import numpy as np

from planner.clearance import certified_distance, certified_min_clearance
from planner.errors import InputError
from planner.frame import Grid, bilinear_cells, interpolate_linear
from planner.limits import MAX_CLEARANCE_PX
from planner.riskmap import RiskMap

EXACT_FLOAT32_EDT_PX = 2048.0  # OpenCV's float32 distance d gives round(d^2) exactly while d^2 < 2^22


@dataclass(frozen=True)
class ClearanceField:
    """Distance to Avoid at every pixel centre [mm] and the configuration space (PNG order)."""

    grid: Grid
    distance_mm: np.ndarray  # >= 0, 0 on Avoid pixels
    signed_mm: np.ndarray  # distance outside Avoid, minus the depth (to the nearest free centre) inside
    cspace: np.ndarray  # bool, True = closer than D_c to Avoid
    clearance_mm: float  # D_c

    def distance_at(self, x, y) -> np.ndarray:
        """Distance to the nearest Avoid pixel centre at world points (x, y) [mm]."""
        return self.grid.sample_bilinear(self.distance_mm, x, y)

    @cached_property
    def avoid(self) -> np.ndarray:
        """The Avoid pixels (PNG order): the only ones at distance 0."""
        return self.distance_mm == 0

    def certified_clearance(self, s, x, y, max_kappa, required_mm: float | None = None) -> np.ndarray:
        """Certified clearance [mm] of each of B paths sampled at arc lengths s (B, M) [mm] at
        world points (x, y) (B, M) [mm], of curvature at most max_kappa (B,) [1/mm]: a lower bound
        of the distance from the continuous path to the nearest Avoid pixel centre
        (planner.clearance.certified_min_clearance), exact where it decides whether the path keeps
        `required_mm` (default D_c). Samples off the map count as 0."""
        u = self.grid.index_coordinates(x, y)
        interpolated = interpolate_linear(self.distance_mm, u[..., 0], u[..., 1])
        h = (self.grid.mm_per_px,) * 2
        required = self.clearance_mm if required_mm is None else required_mm
        return certified_min_clearance(s, u, self.grid.contains(x, y), interpolated, self.avoid, h, max_kappa, required)

    def certified_distance_at(self, x, y, exact_below_mm: float | None = None) -> np.ndarray:
        """A certified lower bound [mm] of the distance to the nearest Avoid pixel centre at world
        points (x, y) [mm] on the map, exact where it is under `exact_below_mm` (default D_c)."""
        u = np.atleast_2d(self.grid.index_coordinates(x, y))
        interpolated = interpolate_linear(self.distance_mm, u[..., 0], u[..., 1])
        below = self.clearance_mm if exact_below_mm is None else exact_below_mm
        out = certified_distance(u, interpolated, self.avoid, (self.grid.mm_per_px,) * 2, below)
        return out.reshape(np.shape(np.asarray(x, float) + np.asarray(y, float)))

    def signed_distance_at(self, x, y) -> np.ndarray:
        """Distance to Avoid outside it, minus the penetration depth inside it [mm]."""
        return self.grid.sample_bilinear(self.signed_mm, x, y)

    def signed_with_gradient(self, x, y):
        """The bilinear signed distance [mm] at world points (x, y) [mm] and its exact gradient
        (d/dx, d/dy), from a coefficient table built on first use (for optimisers)."""
        return self.grid.bilinear_cells_with_gradient(self._signed_cells, x, y)

    @cached_property
    def _signed_cells(self) -> np.ndarray:
        return bilinear_cells(self.signed_mm)

    def with_clearance(self, clearance_mm: float) -> "ClearanceField":
        """This field with another required clearance D_c [mm] (dataclasses.replace, `cspace`
        kept), sharing the coefficient table of signed_with_gradient: an on-line replan asks for
        its own clearance every time, and the table over the whole map would be built again."""
        out = replace(self, clearance_mm=clearance_mm)
        out.__dict__["_signed_cells"] = self._signed_cells  # where cached_property keeps it
        return out


def ball_kernel(radius_px: float, ndim: int) -> np.ndarray:
    """uint8 n-D ball of cells whose centre is strictly closer than `radius_px` to the middle one
    (ndim = 2: a disk, 3: a ball), for OpenCV and scipy.ndimage morphology."""
    r = int(np.ceil(radius_px))
    offsets = np.mgrid[(slice(-r, r + 1),) * ndim]
    return ((offsets**2).sum(axis=0) < radius_px * radius_px).astype(np.uint8)


def disk_kernel(radius_px: float) -> np.ndarray:
    """uint8 disk of pixels whose centre is strictly closer than `radius_px` to the middle one."""
    return ball_kernel(radius_px, 2)


def distance_fields(avoid: np.ndarray, sampling_mm, no_avoid_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """(distance, signed) [mm] at every cell centre of an n-D Avoid mask with cell sizes
    `sampling_mm` along its axes: the exact EDT to the nearest Avoid centre, and that distance
    minus the depth (EDT to the nearest free centre) inside Avoid. Without Avoid the distance is
    `no_avoid_mm` everywhere."""
    if not avoid.any():
        distance = np.full(avoid.shape, float(no_avoid_mm))
        return distance, distance.copy()
    distance = exact_edt(~avoid, sampling_mm)
    depth = exact_edt(avoid, sampling_mm) if (~avoid).any() else np.zeros(avoid.shape)
    return distance, distance - depth


def exact_edt(mask: np.ndarray, sampling_mm) -> np.ndarray:
    """Euclidean distance [mm] from every True cell centre of an n-D `mask` to the nearest False
    one (0 on False cells), cell sizes `sampling_mm` (a number, or one per axis).

    A 2-D mask with square cells goes through OpenCV's exact transform (DIST_MASK_PRECISE),
    without importing scipy.ndimage (0.2 s of the command line's start-up). It returns float32,
    whose square rounds to the exact integer squared pixel distance below 2048 px; the distance
    is then sqrt of that integer, as scipy's (to the last bit at 1 mm per pixel; tests compare).
    Anything else, or a 2-D mask with a distance of 2048 px or more, goes to scipy's EDT."""
    if mask.ndim == 2 and np.ndim(sampling_mm) == 0:
        d32 = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        if d32.max() < EXACT_FLOAT32_EDT_PX:
            d_px = np.sqrt(np.rint(np.square(d32, dtype=np.float64)))
            return d_px if sampling_mm == 1 else d_px * float(sampling_mm)
    from scipy.ndimage import distance_transform_edt  # 3-D volumes, huge 2-D maps

    return distance_transform_edt(mask, sampling=sampling_mm)


def configuration_space(avoid: np.ndarray, clearance_mm: float, mm_per_px: float) -> np.ndarray:
    """Avoid dilated by D_c = `clearance_mm` with a disk (OpenCV); bool, PNG order."""
    kernel = disk_kernel(clearance_mm / mm_per_px)
    dilated = cv2.dilate(avoid.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return dilated.astype(bool)


def build_clearance_field(riskmap: RiskMap, clearance_mm: float) -> ClearanceField:
    """Distance field and configuration space of `riskmap` for required clearance D_c [mm].

    A map with no Avoid pixel gets a distance larger than its diagonal everywhere. InputError
    when D_c is not smaller than the map, or is more than MAX_CLEARANCE_PX pixels (the dilation
    would take minutes).
    """
    grid = riskmap.grid
    if isinstance(clearance_mm, bool) or not isinstance(clearance_mm, numbers.Real) or not (
            math.isfinite(clearance_mm) and clearance_mm > 0):
        raise InputError(f"the required clearance must be a positive finite number of mm, got {clearance_mm!r}")
    if not clearance_mm < min(grid.width_mm, grid.height_mm):
        raise InputError(f"the required clearance {clearance_mm:g} mm is not smaller than the map "
                         f"({grid.width_mm:g} x {grid.height_mm:g} mm)")
    if clearance_mm / grid.mm_per_px > MAX_CLEARANCE_PX:
        raise InputError(f"the required clearance {clearance_mm:g} mm is {clearance_mm / grid.mm_per_px:.0f} px at "
                         f"{grid.mm_per_px:g} mm/px, beyond the limit of {MAX_CLEARANCE_PX} px (use a coarser map)")
    avoid = riskmap.avoid
    distance, signed = distance_fields(avoid, grid.mm_per_px, 2.0 * np.hypot(grid.width_mm, grid.height_mm))
    cspace = configuration_space(avoid, clearance_mm, grid.mm_per_px)
    return ClearanceField(grid, distance, signed, cspace, float(clearance_mm))

"""The world frame shared by every module, and its link to image pixels.

World frame (mm, rad): origin at the bottom-left corner of the map image, x to the right
(image columns), y up (image rows counted from the bottom), heading theta counter-clockwise
from +x. Rasters are stored in PNG order (row 0 is the *top* of the image), so PNG pixel
(row r, column c) covers x in [c, c+1)*mm_per_px and y in [H-1-r, H-r)*mm_per_px, and its
centre is at ((c + 0.5)*mm_per_px, (H - r - 0.5)*mm_per_px).
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Grid:
    """Raster geometry: `shape` = (rows, cols) in PNG order, square pixels of `mm_per_px`."""

    shape: tuple[int, int]
    mm_per_px: float = 1.0

    @property
    def width_mm(self) -> float:
        return self.shape[1] * self.mm_per_px

    @property
    def height_mm(self) -> float:
        return self.shape[0] * self.mm_per_px

    def contains(self, x, y) -> np.ndarray:
        """True where world point (x, y) [mm] lies on the map (half-open at the far edges)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        return (x >= 0) & (x < self.width_mm) & (y >= 0) & (y < self.height_mm)

    def pixel_index(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) integer indices of the pixels containing world points (x, y) [mm]."""
        col = np.floor(np.asarray(x, float) / self.mm_per_px).astype(int)
        row = self.shape[0] - 1 - np.floor(np.asarray(y, float) / self.mm_per_px).astype(int)
        return row, col

    def pixel_centre(self, row, col) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) [mm] of the centres of PNG pixels (row, col)."""
        x = (np.asarray(col, float) + 0.5) * self.mm_per_px
        y = (self.shape[0] - np.asarray(row, float) - 0.5) * self.mm_per_px
        return x, y

    def sample_bilinear(self, field: np.ndarray, x, y) -> np.ndarray:
        """Bilinear interpolation of a per-pixel-centre `field` (PNG order) at world (x, y) [mm].

        Outside the ring of pixel centres the nearest edge value is held.
        """
        u = self.index_coordinates(x, y)
        return np.asarray(interpolate_linear(field, u[..., 0], u[..., 1]))

    def index_coordinates(self, x, y) -> np.ndarray:
        """Continuous (row, col) pixel indices (..., 2) of world points (x, y) [mm]: pixel centres
        at the integers, one index a pixel (mm_per_px mm) along each axis."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        return np.stack([self.shape[0] - 0.5 - y / self.mm_per_px, x / self.mm_per_px - 0.5], axis=-1)

    def bilinear_with_gradient(self, field: np.ndarray, x, y):
        """Bilinear interpolant of a per-pixel-centre `field` at world (x, y) [mm] and its exact
        gradient (d/dx, d/dy per mm), so that an optimiser sees one consistent function.
        Points beyond the outer pixel centres are clamped to them (zero outward gradient)."""
        return self.bilinear_cells_with_gradient(bilinear_cells(field), x, y)

    def bilinear_cells_with_gradient(self, cells: np.ndarray, x, y):
        """bilinear_with_gradient from the field's `bilinear_cells` table, for a field sampled
        many times: one gather of four coefficients per point."""
        h = self.mm_per_px
        rows, cols = self.shape
        u = np.clip(np.asarray(x, float) / h - 0.5, 0.0, cols - 1.0)  # column coordinate
        v = np.clip(rows - 0.5 - np.asarray(y, float) / h, 0.0, rows - 1.0)  # row coordinate
        c0 = np.minimum(u.astype(np.intp), cols - 2)
        r0 = np.minimum(v.astype(np.intp), rows - 2)
        fu, fv = u - c0, v - r0
        k = cells.reshape(-1, 4).take(r0 * (cols - 1) + c0, axis=0)  # one gather of a cell's four
        a, b, c, d = k[..., 0], k[..., 1], k[..., 2], k[..., 3]
        d_du = b + d * fv
        return a + fu * d_du + c * fv, d_du / h, -(c + d * fu) / h  # row index grows downwards, y upwards

    def extent_mm(self) -> tuple[float, float, float, float]:
        """(left, right, bottom, top) in mm, for matplotlib's imshow(extent=...)."""
        return (0.0, self.width_mm, 0.0, self.height_mm)


def bilinear_cells(field: np.ndarray) -> np.ndarray:
    """(rows-1, cols-1, 4) coefficients (a, b, c, d) of the bilinear interpolant of a
    per-pixel-centre `field` in each cell between four centres: f = a + b fu + c fv + d fu fv,
    fu along columns and fv along rows, both 0..1 from the cell's top-left centre."""
    f00, f01, f10, f11 = field[:-1, :-1], field[:-1, 1:], field[1:, :-1], field[1:, 1:]
    return np.stack([f00, f01 - f00, f10 - f00, f11 - f10 - f01 + f00], axis=-1)  # contiguous


def interpolate_linear(field: np.ndarray, row, col) -> np.ndarray:
    """Linear interpolation of a 2-D `field` at fractional (row, col) indices, the edge cells
    repeated beyond it: numerically the same as scipy.ndimage.map_coordinates(field, [row, col],
    order=1, mode="nearest"), to the last bit (the same weights, products and sum order; a test
    checks it), without importing scipy.ndimage (0.2 s of the command line's start-up)."""
    rows, cols = field.shape
    with np.errstate(invalid="ignore"):  # NaN or infinite coordinates give NaN, as scipy's do
        r0, c0 = np.floor(row), np.floor(col)
        wr0, wc0 = 1.0 - (row - r0), 1.0 - (col - c0)
        wr1, wc1 = 1.0 - wr0, 1.0 - wc0  # scipy's spline weights: the last is 1 minus the others
        r0, c0 = r0.astype(np.intp), c0.astype(np.intp)
    r1, c1 = np.clip(r0 + 1, 0, rows - 1) * cols, np.clip(c0 + 1, 0, cols - 1)
    r0, c0 = np.clip(r0, 0, rows - 1) * cols, np.clip(c0, 0, cols - 1)
    f = field.ravel()
    return (f[r0 + c0] * wr0 * wc0 + f[r0 + c1] * wr0 * wc1) + f[r1 + c0] * wr1 * wc0 + f[r1 + c1] * wr1 * wc1

"""The world frame shared by every module, and its link to image pixels.

World frame (mm, rad): origin at the bottom-left corner of the map image, x to the right
(image columns), y up (image rows counted from the bottom), heading theta counter-clockwise
from +x. Rasters are stored in PNG order (row 0 is the *top* of the image), so PNG pixel
(row r, column c) covers x in [c, c+1)*mm_per_px and y in [H-1-r, H-r)*mm_per_px, and its
centre is at ((c + 0.5)*mm_per_px, (H - r - 0.5)*mm_per_px).
"""

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import map_coordinates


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
        x, y = np.asarray(x, float), np.asarray(y, float)
        col = x / self.mm_per_px - 0.5
        row = self.shape[0] - 0.5 - y / self.mm_per_px
        coords = np.stack([row.ravel(), col.ravel()])
        values = map_coordinates(field, coords, order=1, mode="nearest")
        return values.reshape(x.shape)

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

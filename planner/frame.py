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

    def extent_mm(self) -> tuple[float, float, float, float]:
        """(left, right, bottom, top) in mm, for matplotlib's imshow(extent=...)."""
        return (0.0, self.width_mm, 0.0, self.height_mm)

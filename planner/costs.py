"""Obstacle costs of a path, each the integral over arc length of an integrand f(x, y):

    cost = int_0^S f(x(s), y(s)) ds

Every cost offers `integrand(x, y) -> (f, df/dx, df/dy)` at world points [mm], exact for the
bilinear field it samples, so an optimiser sees one consistent function.
"""

from dataclasses import dataclass

import numpy as np

from planner.cspace import ClearanceField
from planner.frame import Grid


@dataclass(frozen=True)
class FieldCost:
    """f = a per-pixel-centre field, sampled bilinearly."""

    name: str
    grid: Grid
    field: np.ndarray

    def integrand(self, x, y):
        return self.grid.bilinear_with_gradient(self.field, x, y)


def gaussian_window(clearance_px: int, sigma_px: float) -> np.ndarray:
    """The paper's (2 D_c + 1)² window: a 2-D Gaussian G(k, l), normalised to sum 1."""
    k = np.arange(-clearance_px, clearance_px + 1)
    g = np.exp(-(k[:, None] ** 2 + k[None, :] ** 2) / (2 * sigma_px**2))
    return g / g.sum()


def window_cost(field: ClearanceField, lam: float = 1.0, sigma_mm: float | None = None,
                floor: float = 0.01) -> FieldCost:
    """The paper's L_new (eq. 7-9) as an integrand: f = lambda / D - lambda / D_c with
    D = D_c - D_c O (eq. 7) and O = I * G (eq. 8), I the configuration space (1 = obstacle; the
    world outside the map counts as obstacle), G a normalised Gaussian of std `sigma_mm` (default
    D_c / 2) on a (2 D_c + 1)² window. One convolution per map. D is floored at floor * D_c so
    that f stays finite inside obstacles. Integrating f gives eq. 9: int lambda/D ds - S lambda/D_c.
    """
    from scipy import ndimage as ndi  # here: the default (sting) method does not need scipy.ndimage

    grid, d_c = field.grid, field.clearance_mm
    half = max(1, int(round(d_c / grid.mm_per_px)))
    sigma_px = (sigma_mm if sigma_mm is not None else d_c / 2) / grid.mm_per_px
    occupancy = ndi.convolve(field.cspace.astype(float), gaussian_window(half, sigma_px),
                             mode="constant", cval=1.0)
    D = np.maximum(d_c - d_c * occupancy, floor * d_c)
    return FieldCost("L_new", grid, lam / D - lam / d_c)


def inverse_distance_cost(avoid: np.ndarray, grid: Grid, lam: float = 1.0, floor_mm: float = 0.5) -> FieldCost:
    """Thompson and Kagami's L (eq. 6) as an integrand: f = sum_i lambda / nu_i over the Avoid
    components i (8-connected), nu_i the distance to component i floored at `floor_mm`."""
    from scipy import ndimage as ndi  # here: the default (sting) method does not need scipy.ndimage

    labels, n = ndi.label(avoid, structure=np.ones((3, 3)))
    total = np.zeros(avoid.shape)
    for i in range(1, n + 1):
        nu = ndi.distance_transform_edt(labels != i, sampling=grid.mm_per_px)
        total += lam / np.maximum(nu, floor_mm)
    return FieldCost("L_thompson_kagami", grid, total)


@dataclass(frozen=True)
class PenetrationCost:
    """f = max(0, D_c + margin - sd)², sd the signed distance to Avoid (negative inside): zero
    where the clearance is met, and a gradient that points out of an obstacle from anywhere
    inside it (the paper's window cost is flat deep inside a large obstacle)."""

    field: ClearanceField
    margin_mm: float = 0.5
    name: str = "penetration"

    def integrand(self, x, y):
        sd, gx, gy = self.field.signed_with_gradient(x, y)
        short = np.maximum(0.0, self.field.clearance_mm + self.margin_mm - sd)
        return short**2, -2 * short * gx, -2 * short * gy

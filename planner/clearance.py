"""Certified clearance, in 2-D and 3-D alike: a lower bound [mm] of the true distance from a
path's continuous centreline to the nearest Avoid cell centre (pixel or voxel), never an estimate.

The clearance fields (planner.cspace, planner.cspace3d) keep the exact distance d(c) at every
cell centre c (an exact Euclidean distance transform). Everything here works in continuous index
coordinates u (cell centres at the integers, axis k spaced h_k mm; the axes are orthogonal, so
index offsets scaled by h are world distances). Three bounds make the verdict certain:

1. Between cell centres. For a point p with multilinear weights w_c over its cell's corners, a*
   the Avoid centre nearest p and r = d(p) = |p - a*|, since d(c) <= |c - a*|,
   sqrt(r² + x) <= r + x / 2r, sum w_c (c - p) = 0 and sum w_c |c - p|² = 2E:
       I(p) = sum w_c d(c) <= r + E / r,        E = 1/2 sum_k h_k² t_k (1 - t_k),
   t_k the position in the cell. So d(p) >= (I + sqrt(I² - 4E)) / 2, the larger root, once
   d(p) >= I - |h| (d is 1-Lipschitz and the cell is |h| across) rules out the smaller one, which
   is at most sqrt(E): that is when I > sqrt(E) + |h|. And d(p) <= I + sqrt(2E) (Lipschitz and
   Jensen). Beyond the outer centres the samplers hold the edge value: the bounds are those of
   the nearest point inside, widened by the distance to it.
2. Exact where it decides: on a path that may come within TIGHT_BAND_MM of the required
   clearance, the samples that may hold its smallest distance get the exact one, the nearest
   Avoid centre searched among all cells within their upper bound.
3. Between samples. If an Avoid centre is at least m from two points a chord c apart, it is at
   least sqrt(m² - c²/4) from the chord between them; a path of curvature at most K leaves the
   chord of an arc of length ds by at most K ds² / 8. So the path keeps
       sqrt(m² - ds²/4) - K ds²/8
   where m is the smallest distance at its samples (0.002 mm under m at 4 mm and 0.25 mm
   spacing), less the samples' own integration error.
"""

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

POSITION_TOL_MM = 1e-9  # error of the sample positions themselves (about 1e-13 mm; planner.curvature_path, path3d)
_WINDOW_CELLS = 1 << 20  # points x window cells in one pass of the exact search
WINDOW_STEP_MM = 0.5  # search radii are rounded up to a multiple of this, so that few windows are built
# Paths whose clearance bound is within this of the required clearance get the exact minimum over
# their samples (and so a verdict exact but for bound 3); farther ones keep the cheap lower bound,
# which is then at most sum h_k^2 / (8 d) under it (0.06 mm at 1 mm cells and d = 4 mm).
TIGHT_BAND_MM = 2.0


def interpolation_bounds(interpolated, u, shape, spacing_mm):
    """(lower, upper) bounds [mm] of the distance to the nearest Avoid centre at points of
    continuous index coordinates u (..., d), from `interpolated` (...), the multilinear
    interpolation there of the exact distances at the cell centres of a grid of `shape`, the
    edge values held beyond the outer centres (bound 1 of the module docstring)."""
    E = beyond = 0.0
    for k, h in enumerate(spacing_mm):  # axis by axis: a reduction over a last axis of 2 or 3 is slow
        uk = u[..., k]
        inside = np.minimum(np.maximum(uk, 0.0), shape[k] - 1.0)
        t = inside - np.floor(inside)
        E = E + (0.5 * h * h) * (t - t * t)
        beyond = beyond + np.square((uk - inside) * h)
    I = np.asarray(interpolated, float)
    diagonal = math.hypot(*spacing_mm)
    root = np.sqrt(np.maximum(I * I - 4.0 * E, 0.0))
    lower = np.where(I > np.sqrt(E) + diagonal, 0.5 * (I + root), 0.0)
    beyond = np.sqrt(beyond)
    return np.maximum(lower - beyond, 0.0), I + np.sqrt(2.0 * E) + beyond


def nearest_centre_distance(avoid: np.ndarray, spacing_mm, u, radius_mm) -> np.ndarray:
    """Exact distance [mm] from points at continuous index coordinates u (N, d) to the nearest
    True cell centre of `avoid` (a d-D bool grid, axis k spaced spacing_mm[k]) where that is at
    most the point's `radius_mm` (a number, or one per point), and that radius where none is so
    near (a lower bound then): every cell within the radius of the point's cell is looked at."""
    u = np.asarray(u, float).reshape(-1, avoid.ndim)
    radius = np.full(len(u), radius_mm, float) if np.ndim(radius_mm) == 0 else np.array(radius_mm, float)
    w = _window(tuple(map(float, spacing_mm)), math.ceil(radius.max(initial=0.0) / WINDOW_STEP_MM) * WINDOW_STEP_MM,
                avoid.shape)
    base = np.floor(u).astype(np.intp)
    frac_mm = (u - base) * w.spacing_mm
    flat = avoid.ravel()
    within = np.all((base + w.low >= 0) & (base + w.high < avoid.shape), axis=1)
    step = max(1, _WINDOW_CELLS // len(w.flat))
    for k in range(0, len(u), step):
        rows = slice(k, k + step)
        cells = (base[rows] @ w.strides)[:, None] + w.flat  # the cells' flat indices, where on the grid
        if within[rows].all():
            hit = flat[cells]
        else:
            on_grid = np.all((base[rows, None, :] + w.offsets >= 0) & (base[rows, None, :] + w.offsets < avoid.shape), axis=-1)
            hit = on_grid & flat[np.where(on_grid, cells, 0)]
        d2 = np.zeros(cells.shape)
        for axis, offset_mm in enumerate(w.offsets_mm):  # not a matmul: over 2 or 3 terms BLAS is slower
            d2 += np.square(offset_mm - frac_mm[rows, axis, None])
        np.minimum(radius[rows], np.sqrt(np.where(hit, d2, np.inf).min(axis=1)), out=radius[rows])
    return radius


@dataclass(frozen=True)
class _Window:
    """The cells within a search radius of a point's cell on one grid: integer offsets (W, d),
    their flat index offsets, each axis' offsets in mm and the offsets' range per axis."""

    offsets: np.ndarray
    flat: np.ndarray
    offsets_mm: tuple
    low: np.ndarray
    high: np.ndarray
    strides: np.ndarray
    spacing_mm: np.ndarray


@lru_cache(maxsize=64)
def _window(spacing_mm: tuple, radius_mm: float, shape: tuple) -> _Window:
    """The cells whose centre is within radius_mm [mm] of some point of the cell [0, 1]^d (index
    units, axis k spaced spacing_mm[k] mm) on a grid of `shape`; kept for the next search."""
    h = np.array(spacing_mm)
    reach = np.ceil(radius_mm / h).astype(int)
    box = np.stack(np.meshgrid(*[np.arange(-r, r + 2) for r in reach], indexing="ij"), axis=-1).reshape(-1, len(h))
    gap = np.maximum(0, np.maximum(-box, box - 1)) * h
    offsets = box[np.sum(gap * gap, axis=1) <= radius_mm * radius_mm]
    strides = np.cumprod((*shape[1:], 1)[::-1])[::-1].astype(np.intp)
    return _Window(offsets, offsets @ strides, tuple(offsets[:, k] * h[k] for k in range(len(h))),
                   offsets.min(axis=0), offsets.max(axis=0), strides, h)


def along_samples(m, ds, max_kappa):
    """Bound 3 of the module docstring: the clearance [mm] kept between samples at most `ds` [mm]
    of arc apart, each at least m [mm] from Avoid, on a path of curvature at most max_kappa [1/mm]."""
    ds = np.asarray(ds, float)
    kept = np.sqrt(np.maximum(np.square(m) - ds * ds / 4.0, 0.0)) - np.asarray(max_kappa) * ds * ds / 8.0
    return np.maximum(kept - POSITION_TOL_MM, 0.0)


def certified_min_clearance(s, u, on_grid, interpolated, avoid, spacing_mm, max_kappa, required_mm: float):
    """A certified lower bound [mm] of each path's clearance: the distance from its continuous
    centreline to the nearest Avoid cell centre, for B paths sampled at arc lengths s (B, M)
    [mm], the samples at continuous index coordinates u (B, M, d), on the grid where `on_grid`
    (B, M) (off it a sample counts as clearance 0), `interpolated` (B, M) the multilinear
    interpolation of the exact cell-centre distances there, `avoid` the grid's Avoid cells (a
    d-D bool array, axis k spaced spacing_mm[k] mm), max_kappa (B,) [1/mm] a bound on each
    path's curvature. A path reported at `required_mm` or more keeps it.

    On a path that surely comes closer than required_mm (a sample's upper bound is under it)
    the cheap lower bounds stand. On every other path within TIGHT_BAND_MM of it, the smallest
    distance over the samples is made exact: first at the sample of least lower bound, then at
    every sample whose lower bound is under that."""
    lower, upper = interpolation_bounds(interpolated, u, avoid.shape, spacing_mm)
    lower, upper = np.where(on_grid, lower, 0.0), np.where(on_grid, upper, 0.0)
    rows = np.nonzero((upper.min(axis=1) >= required_mm) & (lower.min(axis=1) < required_mm + TIGHT_BAND_MM))[0]
    if len(rows):
        first = lower[rows].argmin(axis=1)
        best = nearest_centre_distance(avoid, spacing_mm, u[rows, first], upper[rows, first])
        lower[rows, first] = np.maximum(lower[rows, first], best)
        k, cols = np.nonzero(lower[rows] < best[:, None])
        exact = nearest_centre_distance(avoid, spacing_mm, u[rows[k], cols], best[k])
        lower[rows[k], cols] = np.maximum(lower[rows[k], cols], exact)
    ds = np.diff(s, axis=1).max(axis=1, initial=0.0)
    return along_samples(lower.min(axis=1), ds, max_kappa)


def certified_distance(u, interpolated, avoid, spacing_mm, exact_below_mm: float) -> np.ndarray:
    """A certified lower bound [mm] of the distance to the nearest Avoid cell centre at points of
    continuous index coordinates u (N, d) on the grid (`interpolated`, `avoid` and `spacing_mm`
    as in certified_min_clearance): exact where the cheap bound is under `exact_below_mm`."""
    lower, upper = interpolation_bounds(interpolated, u, avoid.shape, spacing_mm)
    _make_exact(lower, upper, lower < exact_below_mm, u, avoid, spacing_mm)
    return lower


def _make_exact(lower, upper, where, u, avoid, spacing_mm) -> None:
    """lower[where] := the exact distance (in place), searched within the upper bounds."""
    if np.any(where):
        exact = nearest_centre_distance(avoid, spacing_mm, u[where], float(upper[where].max()))
        lower[where] = np.maximum(lower[where], exact)

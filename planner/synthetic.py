"""Seeded synthetic risk maps for tests (numpy only): ellipses of random level on Accessible."""

import numpy as np

from planner.riskmap import AVOID, LEVELS, RiskMap


def synthetic_map(seed: int, shape=(160, 160), n_blobs: int = 8, mm_per_px: float = 1.0,
                  avoid_border_px: int = 2) -> RiskMap:
    """A reproducible map: Accessible background, `n_blobs` random ellipses (one in three
    Avoid, others a random intermediate level), and an Avoid frame `avoid_border_px` wide."""
    rng = np.random.default_rng(seed)
    rows, cols = shape
    levels = np.zeros(shape, np.uint8)
    r, c = np.mgrid[0:rows, 0:cols]
    for k in range(n_blobs):
        cr, cc = rng.uniform(0, rows), rng.uniform(0, cols)
        ar, ac = rng.uniform(4, rows / 6), rng.uniform(4, cols / 6)
        phi = rng.uniform(0, np.pi)
        u = ((r - cr) * np.cos(phi) + (c - cc) * np.sin(phi)) / ar
        v = (-(r - cr) * np.sin(phi) + (c - cc) * np.cos(phi)) / ac
        level = AVOID if k % 3 == 0 else LEVELS[rng.integers(1, 5)]
        inside = u * u + v * v <= 1
        levels[inside] = np.maximum(levels[inside], level)
    if avoid_border_px:
        b = avoid_border_px
        levels[:b, :] = levels[-b:, :] = levels[:, :b] = levels[:, -b:] = AVOID
    return RiskMap(levels=levels, mm_per_px=mm_per_px, provenance=f"synthetic_map(seed={seed})")

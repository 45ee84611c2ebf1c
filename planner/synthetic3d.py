"""Seeded random 3-D end-point queries for tests and benchmarks (numpy only)."""

import numpy as np

from planner.path3d import frame_from_tangent


def directions_in_cone(axis, max_angle_rad: float, rng) -> np.ndarray:
    """Unit vectors (B, 3) uniform over the solid angle within max_angle_rad of the unit axes (B, 3)."""
    axis = np.asarray(axis, float)
    F = frame_from_tangent(axis)
    cos_a = rng.uniform(np.cos(max_angle_rad), 1.0, len(axis))
    sin_a = np.sqrt(1.0 - cos_a**2)
    phi = rng.uniform(0.0, 2 * np.pi, len(axis))
    side = np.cos(phi)[:, None] * F[:, :, 1] + np.sin(phi)[:, None] * F[:, :, 2]
    return cos_a[:, None] * axis + sin_a[:, None] * side


def random_frames_about(T, rng) -> np.ndarray:
    """Start frames [T N1 N2] (B, 3, 3) with the given unit tangents (B, 3) and a random roll."""
    F = frame_from_tangent(T)
    roll = rng.uniform(0.0, 2 * np.pi, len(T))
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    N1 = c * F[:, :, 1] + s * F[:, :, 2]
    return np.stack([F[:, :, 0], N1, np.cross(F[:, :, 0], N1)], axis=-1)


def random_spiral3d_queries(count: int, seed: int = 0, chord_mm=(40.0, 100.0), arrival_cone_deg: float = 40.0,
                            start_cone_deg: float = 20.0, kappa_max: float = 0.0):
    """`count` deep-brain-like queries (start_p, start_R, start_kappa, goal_p, goal_T, goal_kappa)
    for planner.spiral3d, world frame [mm, 1/mm]: start points in a 120 mm box, chords of
    chord_mm length in random directions, start tangents within start_cone_deg and arrival
    tangents within arrival_cone_deg of the chord, start frames rolled at random, start and goal
    curvature vectors uniform in the disc of radius kappa_max. Seeded: same seed, same queries."""
    rng = np.random.default_rng(seed)
    start_p = rng.uniform(-60.0, 60.0, (count, 3))
    chord = rng.normal(size=(count, 3))
    chord /= np.linalg.norm(chord, axis=1, keepdims=True)
    goal_p = start_p + chord * rng.uniform(*chord_mm, count)[:, None]
    start_R = random_frames_about(directions_in_cone(chord, np.deg2rad(start_cone_deg), rng), rng)
    goal_T = directions_in_cone(chord, np.deg2rad(arrival_cone_deg), rng)

    def kappas():
        r, a = kappa_max * np.sqrt(rng.uniform(size=count)), rng.uniform(0, 2 * np.pi, count)
        return np.column_stack([r * np.cos(a), r * np.sin(a)])

    return start_p, start_R, kappas(), goal_p, goal_T, kappas()

"""A sampled 3-D path as a tracking reference: projection of a tip pose onto it and the errors
in the path's rotation-minimising frame (plain numpy, no Drake).

World frame of the risk volume (NIfTI RAS+ mm), mm, rad. The path arrives as samples (the
interface of planner plan3d, issue 11): arc length s (N,), centreline p (N, 3), frames
R (N, 3, 3) = [T N1 N2] (columns), curvatures kappa1, kappa2 (N,) [1/mm] in that frame, with
dp/ds = T, dT/ds = kappa1 N1 + kappa2 N2, dN1/ds = -kappa1 T, dN2/ds = -kappa2 T, sampled every
<= 0.5 mm. Between samples the path is continued from the nearest sample by its local Taylor
model (second order in position, the frame by exp of the midpoint body rate), accurate to about
|kappa'| ds^3 / 6 ~ 1e-6 mm at 0.5 mm spacing.
"""

from dataclasses import dataclass

import numpy as np

from controllers.reference import kd_tree, polyline_distances
from controllers.so3 import rmf_step
from planner.errors import InputError

WINDOW_MM = 10.0  # search window around the previous progress (as in 2-D)
MAX_SPACING_MM = 0.5 + 1e-9
SCORING_STEP_MM = 0.05  # dense vertices of the polyline that scores lateral errors


@dataclass(frozen=True)
class RMFError:
    """The tip relative to the path at its projected progress s [mm]: lateral errors e (2,) [mm]
    along N1 and N2, the relative rotation Q = R_ref^T R_tip (3, 3) (its first column is the tip
    tangent (c, a1, a2) in the path frame), the path's curvature kappa_ref (2,) [1/mm] and its
    derivative dkappa_ref (2,) [1/mm²]."""

    s: float
    e: np.ndarray
    Q: np.ndarray
    kappa_ref: np.ndarray
    dkappa_ref: np.ndarray

    @property
    def angular(self) -> np.ndarray:
        """The two angular errors [rad]: the tip tangent's angle out of the path tangent towards
        N1 and towards N2, atan2(a_i, c)."""
        c, a1, a2 = self.Q[:, 0]
        return np.array([np.arctan2(a1, c), np.arctan2(a2, c)])


class PathReference3D:
    """Samples of a 3-D path with its rotation-minimising frame, checked once, shared (never
    copied per step)."""

    def __init__(self, s, p, R, kappa1, kappa2):
        self.s = np.asarray(s, float)
        self.p = np.asarray(p, float)
        self.R = np.asarray(R, float)
        self.kappa = np.column_stack([np.asarray(kappa1, float), np.asarray(kappa2, float)])
        _check_samples(self.s, self.p, self.R, self.kappa)
        self.length = float(self.s[-1])
        self.dkappa = np.gradient(self.kappa, self.s, axis=0)
        self._tree = None

    @property
    def start_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(p0 (3,) [mm], R0 (3, 3)) of the path's first sample."""
        return self.p[0].copy(), self.R[0].copy()

    def nearest_sample(self, x: np.ndarray, s_hint: float) -> int:
        """Index of the sample nearest the world point x (3,) [mm] within WINDOW_MM of arc length s_hint [mm]."""
        lo = np.searchsorted(self.s, s_hint - WINDOW_MM)
        hi = np.searchsorted(self.s, s_hint + WINDOW_MM) + 1
        d2 = ((self.p[lo:hi] - x) ** 2).sum(axis=1)
        return int(lo + np.argmin(d2))

    def local(self, i: int, sigma: float) -> tuple[np.ndarray, np.ndarray]:
        """(p, R) at s_i + sigma [mm] from sample i's Taylor model."""
        k1, k2 = self.kappa[i] + 0.5 * sigma * self.dkappa[i]  # the midpoint curvature
        Ri = self.R[i]
        p = self.p[i] + sigma * Ri[:, 0] + 0.5 * sigma * sigma * (self.kappa[i, 0] * Ri[:, 1] + self.kappa[i, 1] * Ri[:, 2])
        return p, Ri @ rmf_step(k1 * sigma, k2 * sigma)

    def locate(self, x: np.ndarray, s_hint: float) -> tuple[int, float]:
        """(i, sigma): the point of the path nearest to x (3,) is s_i + sigma [mm], searched within
        WINDOW_MM of s_hint: the nearest sample, then two Newton steps on (x - p(s)) . T(s) = 0
        with sample i's Taylor model, held to [0, S]."""
        i = self.nearest_sample(x, s_hint)
        (T1, n11, n21), (T2, n12, n22), (T3, n13, n23) = self.R[i].tolist()  # floats: numpy scalars are slow
        k1, k2 = self.kappa[i].tolist()
        T = (T1, T2, T3)
        K = (k1 * n11 + k2 * n21, k1 * n12 + k2 * n22, k1 * n13 + k2 * n23)
        d = [a - b for a, b in zip(x.tolist(), self.p[i].tolist())]
        sigma = _dot(d, T) / max(1.0 - _dot(d, K), 0.1)
        d = [dj - sigma * tj - 0.5 * sigma * sigma * kj for dj, tj, kj in zip(d, T, K)]
        sigma += _dot(d, [tj + sigma * kj for tj, kj in zip(T, K)]) / max(1.0 - _dot(d, K), 0.1)
        si = float(self.s[i])
        sigma = min(max(si + sigma, 0.0), self.length) - si
        if i + 1 < len(self.s) and sigma > 0.5 * (self.s[i + 1] - si):
            i, sigma = i + 1, sigma - float(self.s[i + 1] - si)  # continue from the nearer sample
        elif i > 0 and sigma < -0.5 * (si - self.s[i - 1]):
            i, sigma = i - 1, sigma + float(si - self.s[i - 1])
        return i, sigma

    def project(self, x, s_hint: float) -> float:
        """Progress s in [0, S] [mm] of the point of the path nearest to x (3,) (see locate)."""
        i, sigma = self.locate(np.asarray(x, float), s_hint)
        return float(self.s[i] + sigma)

    def errors(self, x, R_tip, s_hint: float) -> RMFError:
        """RMF errors of the tip at position x (3,) [mm] with frame R_tip (3, 3), at its
        projected progress."""
        x = np.asarray(x, float)
        i, sigma = self.locate(x, s_hint)
        p, R = self.local(i, sigma)
        d = x - p
        return RMFError(float(self.s[i] + sigma), np.array([d @ R[:, 1], d @ R[:, 2]]), R.T @ R_tip,
                        self.kappa[i] + sigma * self.dkappa[i], self.dkappa[i])

    def lateral_errors(self, points) -> np.ndarray:
        """Distance [mm] of each point (n, 3) to the path (for scoring): to the polyline through
        vertices every SCORING_STEP_MM on the Taylor model (chord error ~3e-6 mm)."""
        if self._tree is None:
            self._tree = kd_tree(self.dense_points(SCORING_STEP_MM))
        return polyline_distances(self._tree, np.asarray(points, float).reshape(-1, 3))

    def dense_points(self, step_mm: float) -> np.ndarray:
        """Points (m, 3) [mm] every <= step_mm of arc length, the samples included."""
        out = [self.p[:1]]
        for i in range(len(self.s) - 1):
            n = max(int(np.ceil((self.s[i + 1] - self.s[i]) / step_mm)), 1)
            sig = (self.s[i + 1] - self.s[i]) * np.arange(1, n + 1) / n
            Ri, k1, k2 = self.R[i], *self.kappa[i]
            out.append(self.p[i] + sig[:, None] * Ri[:, 0]
                       + 0.5 * sig[:, None] ** 2 * (k1 * Ri[:, 1] + k2 * Ri[:, 2]))
        return np.vstack(out)


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _check_samples(s, p, R, kappa) -> None:
    n = len(s)
    if n < 2 or p.shape != (n, 3) or R.shape != (n, 3, 3) or kappa.shape != (n, 2):
        raise InputError(f"a 3-D path needs s (N,), p (N, 3), R (N, 3, 3), kappa1 and kappa2 (N,), N >= 2; "
                         f"got {s.shape}, {p.shape}, {R.shape}, {kappa.shape}")
    if not (np.isfinite(s).all() and np.isfinite(p).all() and np.isfinite(R).all() and np.isfinite(kappa).all()):
        raise InputError("a 3-D path's samples must be finite")
    ds = np.diff(s)
    if s[0] != 0 or ds.min() <= 0 or ds.max() > MAX_SPACING_MM:
        raise InputError(f"a 3-D path's arc length must start at 0 and increase by at most 0.5 mm a sample "
                         f"(steps {ds.min():.3g} to {ds.max():.3g} mm)")
    gap = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max()
    if gap > 1e-6 or np.linalg.det(R).min() <= 0:
        raise InputError(f"a 3-D path's frames must be rotations (R^T R - I up to {gap:.2g}, "
                         f"det down to {np.linalg.det(R).min():.3g})")

"""The planned path as a tracking reference: projection of a tip pose onto it, Frenet errors.

Poses are in the world frame of `planner.frame` (mm, rad). Progress along the path is found by
projecting the tip onto the path (not from time), searching a window around the last progress
so that a path that passes near itself cannot make the projection jump.
"""

from dataclasses import dataclass

import numpy as np

from planner.curvature_path import CurvaturePath, polyder, polyval
from planner.spiral import wrap_angle

SAMPLE_MM = 0.05  # spacing of the projection samples
WINDOW_MM = 10.0  # search window around the previous progress


@dataclass(frozen=True)
class FrenetError:
    """Tip relative to the path at progress s [mm]: lateral error e_y [mm] (positive to the left
    of the path), heading error e_theta [rad], and the reference curvature and its derivative."""

    s: float
    e_y: float
    e_theta: float
    kappa_ref: float
    dkappa_ref: float


class PathReference:
    """Dense samples of a CurvaturePath, computed once and shared (never copied per step)."""

    def __init__(self, path: CurvaturePath):
        self.path = path
        smp = path.sample(SAMPLE_MM)
        self.s, self.x, self.y, self.theta = smp.s, smp.x, smp.y, smp.theta
        self.length = path.length
        self._dkappa = polyder(path.coeffs)
        self._tree = None  # built on first use by lateral_errors

    def project(self, x: float, y: float, s_hint: float) -> float:
        """Progress s in [0, S] of the point of the path nearest to (x, y), searched within
        WINDOW_MM of s_hint and refined on the nearest segment."""
        lo = np.searchsorted(self.s, s_hint - WINDOW_MM)
        hi = np.searchsorted(self.s, s_hint + WINDOW_MM) + 1
        d2 = (self.x[lo:hi] - x) ** 2 + (self.y[lo:hi] - y) ** 2
        i = lo + int(np.argmin(d2))
        best_s, best_d2 = self.s[i], d2[i - lo]
        for j in (i - 1, i):  # the two segments touching sample i
            if 0 <= j < len(self.s) - 1:
                dx, dy = self.x[j + 1] - self.x[j], self.y[j + 1] - self.y[j]
                t = min(max(((x - self.x[j]) * dx + (y - self.y[j]) * dy) / (dx * dx + dy * dy), 0.0), 1.0)
                px, py = self.x[j] + t * dx, self.y[j] + t * dy
                dd = (px - x) ** 2 + (py - y) ** 2
                if dd < best_d2:
                    best_d2, best_s = dd, self.s[j] + t * (self.s[j + 1] - self.s[j])
        return float(best_s)

    def point(self, s: float) -> tuple[float, float]:
        """(x, y) [mm] of the path at progress s: the nearest sample and a first-order step."""
        i = min(int(round(s / (self.s[1] - self.s[0]))), len(self.s) - 1)
        th = self.path.theta(s)
        return float(self.x[i] + np.cos(th) * (s - self.s[i])), float(self.y[i] + np.sin(th) * (s - self.s[i]))

    def errors(self, x: float, y: float, theta: float, s_hint: float) -> FrenetError:
        """Frenet errors of the tip pose (x, y, theta) at its projected progress."""
        s = self.project(x, y, s_hint)
        i = min(int(round(s / (self.s[1] - self.s[0]))), len(self.s) - 1)
        th_ref = self.path.theta(s)
        px = self.x[i] + np.cos(th_ref) * (s - self.s[i])  # first-order step from the sample
        py = self.y[i] + np.sin(th_ref) * (s - self.s[i])
        e_y = -np.sin(th_ref) * (x - px) + np.cos(th_ref) * (y - py)
        return FrenetError(s, float(e_y), float(wrap_angle(theta - th_ref)), float(self.path.kappa(s)),
                           float(polyval(self._dkappa, s)))

    def lateral_errors(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Distance [mm] of each point to the path (for scoring a logged run), by
        polyline_distances over the dense samples."""
        if self._tree is None:
            self._tree = kd_tree(np.column_stack([self.x, self.y]))
        return polyline_distances(self._tree, np.column_stack([np.asarray(x, float), np.asarray(y, float)]))


def kd_tree(vertices: np.ndarray):
    """A KD-tree over polyline vertices (n, d) for polyline_distances."""
    from scipy.spatial import cKDTree  # scoring only: the command line need not import it

    return cKDTree(vertices)


def polyline_distances(tree, points: np.ndarray) -> np.ndarray:
    """Distance [mm] of each point (m, d) to the polyline through the tree's vertices (n, d), in
    any dimension d: nearest vertex by the KD-tree, refined on the two segments that meet there.
    The first and last segments extend as lines, so a tip a little past the end is scored by its
    lateral offset only, not by how far it has gone on."""
    vertices = tree.data
    best, i = tree.query(points)
    last = len(vertices) - 2
    for j in (i - 1, i):
        jj = np.clip(j, 0, last)
        a = vertices[jj]
        d = vertices[jj + 1] - a
        t = np.einsum("ij,ij->i", points - a, d) / np.einsum("ij,ij->i", d, d)
        t = np.clip(t, np.where(jj == 0, -np.inf, 0.0), np.where(jj == last, np.inf, 1.0))
        dist = np.linalg.norm(a + t[:, None] * d - points, axis=1)
        best = np.where((j >= 0) & (j <= last), np.minimum(best, dist), best)
    return best

"""The planned path as a tracking reference: projection of a tip pose onto it, Frenet errors.

Poses are in the world frame of `planner.frame` (mm, rad). Progress along the path is found by
projecting the tip onto the path (not from time), searching a window around the last progress
so that a path that passes near itself cannot make the projection jump.
"""

import math
from dataclasses import dataclass

import numpy as np

from planner.curvature_path import CurvaturePath, polyder, polyval, theta_coeffs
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
    """Dense samples of a CurvaturePath, computed once and shared (never copied per step).

    The per-sample methods (project, point, errors) run every controller period, so they work on
    Python floats (lists of the samples and of the polynomial coefficients) and the math module:
    the same operations as the numpy forms, hence the same values, at a fraction of the cost."""

    def __init__(self, path: CurvaturePath):
        self.path = path
        smp = path.sample(SAMPLE_MM)
        self.s, self.x, self.y, self.theta = smp.s, smp.x, smp.y, smp.theta
        self.length = path.length
        self._dkappa = polyder(path.coeffs)
        self._tree = None  # built on first use by lateral_errors
        self._s_list, self._x_list, self._y_list = self.s.tolist(), self.x.tolist(), self.y.tolist()
        self._spacing = float(self.s[1] - self.s[0])
        self._theta_c = theta_coeffs(path.start[2], path.coeffs).tolist()
        self._kappa_c = np.asarray(path.coeffs, float).tolist()
        self._dkappa_c = self._dkappa.tolist()
        self._last = None  # (x, y, theta, s_hint, FrenetError) of the last errors() call
        self._end_state = None

    def end_state(self) -> np.ndarray:
        """The path's (x, y, theta, kappa) at s = S (CurvaturePath.end_state, computed once)."""
        if self._end_state is None:
            self._end_state = self.path.end_state()
        return self._end_state

    def project(self, x: float, y: float, s_hint: float) -> float:
        """Progress s in [0, S] of the point of the path nearest to (x, y), searched within
        WINDOW_MM of s_hint and refined on the nearest segment."""
        lo = int(self.s.searchsorted(s_hint - WINDOW_MM))
        hi = int(self.s.searchsorted(s_hint + WINDOW_MM)) + 1
        d2 = (self.x[lo:hi] - x) ** 2 + (self.y[lo:hi] - y) ** 2
        k = int(d2.argmin())
        i = lo + k
        best_d2 = float(d2[k])
        S, X, Y = self._s_list, self._x_list, self._y_list
        best_s = S[i]
        for j in (i - 1, i):  # the two segments touching sample i
            if 0 <= j < len(S) - 1:
                dx, dy = X[j + 1] - X[j], Y[j + 1] - Y[j]
                t = min(max(((x - X[j]) * dx + (y - Y[j]) * dy) / (dx * dx + dy * dy), 0.0), 1.0)
                px, py = X[j] + t * dx, Y[j] + t * dy
                dd = (px - x) ** 2 + (py - y) ** 2
                if dd < best_d2:
                    best_d2, best_s = dd, S[j] + t * (S[j + 1] - S[j])
        return float(best_s)

    def point(self, s: float) -> tuple[float, float]:
        """(x, y) [mm] of the path at progress s: the nearest sample and a first-order step."""
        i = min(int(round(s / self._spacing)), len(self._s_list) - 1)
        th = polyval(self._theta_c, float(s))
        ds = s - self._s_list[i]
        return float(self._x_list[i] + math.cos(th) * ds), float(self._y_list[i] + math.sin(th) * ds)

    def errors(self, x: float, y: float, theta: float, s_hint: float) -> FrenetError:
        """Frenet errors of the tip pose (x, y, theta) at its projected progress. The last call's
        answer is kept: the replanner and the controller ask for the same sample in turn."""
        key = (x, y, theta, s_hint)
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        x, y, theta = float(x), float(y), float(theta)
        s = self.project(x, y, float(s_hint))
        i = min(int(round(s / self._spacing)), len(self._s_list) - 1)
        th_ref = polyval(self._theta_c, s)
        c, sn = math.cos(th_ref), math.sin(th_ref)
        px = self._x_list[i] + c * (s - self._s_list[i])  # first-order step from the sample
        py = self._y_list[i] + sn * (s - self._s_list[i])
        e_y = -sn * (x - px) + c * (y - py)
        err = FrenetError(s, e_y, wrap_angle(theta - th_ref), polyval(self._kappa_c, s), polyval(self._dkappa_c, s))
        self._last = (key, err)
        return err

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

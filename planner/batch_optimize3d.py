"""The penetration-cost optimisation of many 3-D fan candidates at once: the 3-D residual model
for planner.batch_optimize's Levenberg-Marquardt SQP loop (`iterate`), which it shares with 2-D.

Each candidate b has two curvature polynomials of order n (planner.path3d) with
p = [c1_1 .. c1_n, c2_1 .. c2_n, S] (c1_0, c2_0, the start curvature, fixed), in chord-scaled
variables z = [c_k L^(k+1) (both), S / L]. The residuals are those of the 2-D model:

    r = [ sqrt(S w_j) short_j ,  sqrt(rho) max(0, |kappa|(s_i) / kappa_lim - 1),
          sqrt(rho) max(0, |kappa'|(s_i) / dkappa_lim - 1) ]

short_j = max(0, D_c + margin - sd(p_j)) at the trapezoid points s_j = S j / M (<= 1 mm apart),
sd the trilinear signed distance of the 3-D clearance field, |kappa| = |(kappa1, kappa2)| and
|kappa'| = |(kappa1', kappa2')| at 41 points at 99.5 % of the limits; the seven end-point
equalities (position, arrival tangent, arrival curvature: planner.path3d.residual_and_jacobian_3d,
rows scaled by 1/L, 1, L) are kept in every step. World frame of planner.frame3d, mm, 1/mm.
"""

from dataclasses import dataclass, replace

import numpy as np

from planner.batch_optimize import (CHECK_POINTS, HINGE_WEIGHT, MAX_ITER, ORDER4_MAX_ITER, BatchOutcome,
                                    hinge_residuals, iterate, make_state, min_norm_step)
from planner.cspace3d import ClearanceField3D
from planner.optimize import BOUND_MARGIN
from planner.path3d import end_residuals, pad_coeffs, positions_and_jacobian, residual_and_jacobian_3d
from planner.spiral import ACCEPT_KAPPA, ACCEPT_MM, ACCEPT_RAD, TOL_KAPPA, TOL_MM, TOL_RAD

_ROW_POWERS = np.array([-1.0] * 3 + [0.0] * 2 + [1.0] * 2)  # end residual rows times L^power
_ACCEPT = np.array([ACCEPT_MM] * 3 + [ACCEPT_RAD] * 2 + [ACCEPT_KAPPA] * 2)
_TOL = np.array([TOL_MM] * 3 + [TOL_RAD] * 2 + [TOL_KAPPA] * 2)
POLISH_STEPS = 8
_PER_ROW = ("start_p", "start_R", "start_kappa", "goal_p", "goal_T", "goal_kappa")


@dataclass(frozen=True)
class BatchProblem3D:
    """B 3-D end-point problems of one polynomial order, world frame (mm, 1/mm): start points
    (B, 3), start frames (B, 3, 3) = [T0 N1 N2], start curvatures (B, 2); goal points (B, 3),
    unit arrival tangents (B, 3), arrival curvatures (B, 2)."""

    start_p: np.ndarray
    start_R: np.ndarray
    start_kappa: np.ndarray
    goal_p: np.ndarray
    goal_T: np.ndarray
    goal_kappa: np.ndarray
    kappa_max: float
    dkappa_max: float
    field: ClearanceField3D
    margin_mm: float = 0.5

    def rows(self, index) -> "BatchProblem3D":
        """The problems `index` selects (an index array), with the same limits and field."""
        return replace(self, **{name: getattr(self, name)[index] for name in _PER_ROW})


def optimize_batch_3d(problem: BatchProblem3D, coeffs1, coeffs2, lengths, order: int, accept=None,
                      spacing_mm: float = 1.0) -> BatchOutcome:
    """Deform B initial 3-D paths (any lower order, padded with zeros) into order-`order` paths
    that meet the goals, leave the clearance with a margin and keep the bounds (the 3-D twin of
    planner.batch_optimize.optimize_batch). `accept(rows, coeffs1, coeffs2, S) -> bool mask`, if
    given, is the caller's exact feasibility check, offered near-feasible rows mid-way.
    BatchOutcome.coeffs is (B, 2, order+1): kappa1's and kappa2's coefficients."""
    c1, c2 = pad_coeffs(coeffs1, coeffs2)
    B = len(c1)
    init = np.zeros((B, 2, order + 1))
    init[:, 0, : c1.shape[1]], init[:, 1, : c2.shape[1]] = c1, c2
    init[:, :, 0] = problem.start_kappa
    model = _Residuals3D(problem, order, max(16, int(np.ceil(np.max(lengths) / spacing_mm))))
    z = model.to_z(init, np.asarray(lengths, float), np.arange(B))
    model.cost0 = np.maximum(model.penetration_cost(z), 1e-12)

    def offer(rows, z_rows):  # the caller's check sees coefficients and lengths
        coeffs, S = model.from_z(z_rows, rows)
        return accept(rows, coeffs[:, 0], coeffs[:, 1], S)

    z, state, nit = iterate(model, z, ORDER4_MAX_ITER if order == 4 else MAX_ITER, project=order > 4,
                            accept=offer if accept is not None else None)
    z, polished = model.polish(z, np.arange(B))
    coeffs, S = model.from_z(z, np.arange(B))
    success = polished & np.isfinite(coeffs).all(axis=(1, 2))
    return BatchOutcome(success, state.done.copy(), coeffs, S, nit, state.merit.copy())


class _Residuals3D:
    """The 3-D batch's residuals and Jacobians at z (see the module docstring)."""

    S_COLUMN = -1

    def __init__(self, problem: BatchProblem3D, order: int, n_intervals: int):
        self.p, self.n, self.M = problem, order, n_intervals
        self.L = np.maximum(np.linalg.norm(problem.goal_p - problem.start_p, axis=1), 1.0)
        kpow = np.arange(2, order + 2)
        per_poly = 1.0 / self.L[:, None] ** kpow
        self.to_p = np.column_stack([per_poly, per_poly, self.L])  # dp/dz (B, 2n+1)
        self.row_scale = self.L[:, None] ** _ROW_POWERS
        self.omega = np.full(n_intervals + 1, 1.0 / n_intervals)
        self.omega[[0, -1]] /= 2
        self.vander = CHECK_POINTS[:, None] ** np.arange(order + 1)
        self.cost0 = np.ones(len(self.L))

    def to_z(self, coeffs, S, rows):
        """z (R, 2n+1) of coefficients (R, 2, n+1) and lengths (R,) [mm]."""
        return np.column_stack([coeffs[:, 0, 1:], coeffs[:, 1, 1:], S]) / self.to_p[rows]

    def from_z(self, z, rows):
        """(coeffs (R, 2, n+1), S (R,)) of z (R, 2n+1), the start curvature in column 0."""
        p = z * self.to_p[rows]
        n = self.n
        coeffs = np.empty((len(z), 2, n + 1))
        coeffs[:, :, 0] = self.p.start_kappa[rows]
        coeffs[:, 0, 1:], coeffs[:, 1, 1:] = p[:, :n], p[:, n : 2 * n]
        return coeffs, p[:, -1]

    def penetration_cost(self, z) -> np.ndarray:
        """int short^2 ds (trapezoid) of every row at z: the normalisation of its residuals."""
        rows = np.arange(len(z))
        coeffs, S = self.from_z(z, rows)
        r_pen, _, _, _ = self._penetration(rows, coeffs, S)
        return np.einsum("br,br->b", r_pen, r_pen)

    def evaluate(self, z, rows):
        coeffs, S = self.from_z(z, rows)
        r_pen, J_pen, short, end = self._penetration(rows, coeffs, S)
        r_hinge, J_hinge = self._hinges(coeffs, S)
        norm = np.sqrt(self.cost0[rows])
        r = np.concatenate([r_pen / norm[:, None], r_hinge], axis=1)
        J = np.concatenate([J_pen / norm[:, None, None], J_hinge], axis=1) * self.to_p[rows][:, None, :]
        h, A, _ = self._scaled(rows, *end_residuals(end, *self._goal(rows)))
        return make_state(r, J, h, A, short.max(axis=1), r_hinge.max(axis=1, initial=0.0) / np.sqrt(HINGE_WEIGHT),
                          self.p.margin_mm)

    def project(self, z, rows):
        """z moved back onto the end-point equalities by one minimum-norm Newton step."""
        coeffs, S = self.from_z(z, rows)
        h, A, _ = self._end(rows, coeffs, S)
        return z + min_norm_step(A, h)

    def polish(self, z, rows):
        """z of `rows` with the seven end-point equalities met to ACCEPT_* by minimum-norm Newton
        steps, and which rows met them with S > 0 and the arrival tangent pointing forward."""
        z = z.copy()
        for _ in range(POLISH_STEPS):
            coeffs, S = self.from_z(z, rows)
            h, A, _ = self._end(rows, coeffs, S)
            if np.all(np.abs(h / self.row_scale[rows]) <= _TOL):
                break
            z += min_norm_step(A, h)
        coeffs, S = self.from_z(z, rows)
        r, _, alignment = residual_and_jacobian_3d(*self._start(rows), coeffs[:, 0], coeffs[:, 1], S,
                                                   *self._goal(rows))
        ok = np.all(np.abs(r) <= _ACCEPT, axis=1) & (S > 0) & (alignment > 0)
        return z, ok

    def _start(self, rows):
        return self.p.start_p[rows], self.p.start_R[rows]

    def _goal(self, rows):
        return self.p.goal_p[rows], self.p.goal_T[rows], self.p.goal_kappa[rows]

    def _end(self, rows, coeffs, S):
        """The scaled end-point residual h (R, 7), its Jacobian in z (R, 7, 2n+1), alignment (R,)."""
        return self._scaled(rows, *residual_and_jacobian_3d(*self._start(rows), coeffs[:, 0], coeffs[:, 1], S,
                                                             *self._goal(rows)))

    def _scaled(self, rows, r, J, alignment):
        scale = self.row_scale[rows]
        return r * scale, J * scale[:, :, None] * self.to_p[rows][:, None, :], alignment

    def _penetration(self, rows, coeffs, S):
        """r_j = sqrt(S w_j) short_j at the trapezoid points, dr/dp (R, M+1, 2n+1), short, and the
        end state of the same integration."""
        points, dp, end = positions_and_jacobian(*self._start(rows), coeffs[:, 0], coeffs[:, 1], S, self.M, with_end=True)
        R, m1 = points.shape[:2]
        sd, grad = self.p.field.signed_with_gradient(points.reshape(-1, 3))
        sd, grad = sd.reshape(R, m1), grad.reshape(R, m1, 3)
        short = np.maximum(0.0, self.p.field.clearance_mm + self.p.margin_mm - sd)
        root = np.sqrt(S[:, None] * self.omega)  # sqrt(S w_j)
        g = np.where((short > 0)[..., None], grad, 0.0) * root[..., None]
        J = -np.einsum("bjd,bjdz->bjz", g, dp)
        J[..., -1] += short * np.sqrt(self.omega) / (2 * np.sqrt(S[:, None]))
        return root * short, J, short, end

    def _hinges(self, coeffs, S):
        """The bound hinges of |kappa| and |kappa'| at the check points and their Jacobian in p:
        d|v| = v . dv / |v| for v = (kappa1, kappa2) or their derivatives, kappa_i(S u) =
        sum_k c_ik S^k u^k."""
        n1 = coeffs.shape[2]
        V = self.vander[:, :n1]  # u^k (41, n+1)
        k = np.arange(n1)
        S_pow = S[:, None] ** k
        a = coeffs * S_pow[:, None, :]  # (R, 2, n+1): kappa_i(S u) = V a_i
        kap = a @ V.T  # (R, 2, 41)
        da = a[:, :, 1:] * k[1:] / S[:, None, None]
        dkap = da @ V[:, : n1 - 1].T  # kappa_i'(S u)
        ddkap = (a[:, :, 2:] * (k[2:] * k[1:-1]) / S[:, None, None] ** 2) @ V[:, : n1 - 2].T
        norm_k = np.linalg.norm(kap, axis=1)  # (R, 41)
        norm_dk = np.linalg.norm(dkap, axis=1)
        lim_k, lim_dk = BOUND_MARGIN * self.p.kappa_max, BOUND_MARGIN * self.p.dkappa_max
        r, w = hinge_residuals(np.concatenate([norm_k / lim_k, norm_dk / lim_dk], axis=1))
        m = len(CHECK_POINTS)
        with np.errstate(invalid="ignore", divide="ignore"):
            unit_k = np.where(norm_k[:, None] > 0, kap / norm_k[:, None], 0.0)  # (R, 2, 41)
            unit_dk = np.where(norm_dk[:, None] > 0, dkap / norm_dk[:, None], 0.0)
        n = n1 - 1
        J = np.zeros((len(S), 2 * m, 2 * n + 1))
        su = S_pow[:, None, 1:] * V[None, :, 1:]  # d kappa_i(S u) / d c_ik = (S u)^k, (R, 41, n)
        dsu = k[1:] * S_pow[:, None, :-1] * V[None, :, :-1]  # d kappa_i'(S u) / d c_ik = k (S u)^(k-1)
        wk, wdk = w[:, :m] / lim_k, w[:, m:] / lim_dk
        for i in range(2):
            cols = slice(i * n, (i + 1) * n)
            J[:, :m, cols] = (wk * unit_k[:, i])[..., None] * su
            J[:, m:, cols] = (wdk * unit_dk[:, i])[..., None] * dsu
        J[:, :m, -1] = wk * CHECK_POINTS * np.einsum("bit,bit->bt", unit_k, dkap)
        J[:, m:, -1] = wdk * CHECK_POINTS * np.einsum("bit,bit->bt", unit_dk, ddkap)
        return r, J

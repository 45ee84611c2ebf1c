"""Obstacle-avoiding curvature polynomials (paper section III-B2, extended).

Minimises an obstacle cost int_0^S f(x(s), y(s)) ds over p = [c_1 .. c_n, S] for a curvature
polynomial of order n >= 4, subject to the four end-point equalities (x, y, theta, kappa)(S) =
goal and, optionally, |kappa(s)| <= kappa_max and |dkappa/ds| <= dkappa_max at sample points.

Method: SLSQP (scipy) with analytic gradients on scaled variables z = [c_k L^(k+1), S / L]
(L the chord), started from a lower-order solution padded with zeros; then a few minimum-norm
Newton steps on the end-point equalities alone, so the end point meets the cubic solver's
tolerance. Converged means SLSQP reported success (its KKT test at ftol) and the polished end
point is within planner.spiral's ACCEPT_* tolerances (1e-9 mm, 1e-9 rad, 1e-12 /mm). The caller re-checks the curvature bounds
exactly and the clearance by dense sampling.
"""

from dataclasses import dataclass

import numpy as np

from planner.curvature_path import CurvaturePath, end_state_and_jacobian, polyder, polyval, theta_coeffs
from planner.spiral import ACCEPT_KAPPA, ACCEPT_MM, ACCEPT_RAD, TOL_KAPPA, TOL_MM, TOL_RAD, wrap_angle

_GL3_T, _GL3_W = np.polynomial.legendre.leggauss(3)
BOUND_MARGIN = 0.995  # curvature constraints at 99.5 % of the bound, for the exact re-check


@dataclass(frozen=True)
class Goal:
    """End postures and limits of one path problem, world frame (mm, rad, 1/mm, 1/mm²)."""

    start: tuple[float, float, float, float]
    goal: tuple[float, float, float, float]
    kappa_max: float
    dkappa_max: float


@dataclass(frozen=True)
class OptimizeOutcome:
    success: bool
    message: str
    path: CurvaturePath
    nit: int
    cost: float


def path_cost(start, coeffs, S, cost, n_intervals):
    """int_0^S f(x(s), y(s)) ds by the trapezoid rule at s_j = S j / M (M = n_intervals), and its
    gradient w.r.t. p = [c_1 .. c_n, S].

    x_j, y_j come from 3-point Gauss-Legendre on each interval. Interval i moves every point after
    it, so instead of forming d(x_j, y_j)/dp the gradient sums each interval's contribution
    against the suffix sums of S omega_j (df/dx, df/dy) over those points (an adjoint pass)."""
    u = np.linspace(0.0, 1.0, n_intervals + 1)
    h = 1.0 / n_intervals
    s_nodes = S * (u[:-1, None] + h * (_GL3_T + 1) / 2)  # (M, 3)
    wq = S * h / 2 * _GL3_W
    th_poly = theta_coeffs(start[2], coeffs)
    theta = polyval(th_poly, s_nodes)
    cos_w, sin_w = np.cos(theta) * wq, np.sin(theta) * wq
    x = start[0] + np.concatenate([[0.0], np.cumsum(cos_w.sum(axis=1))])
    y = start[1] + np.concatenate([[0.0], np.cumsum(sin_w.sum(axis=1))])
    f, fx, fy = cost.integrand(x, y)
    omega = np.full(len(u), h)
    omega[[0, -1]] /= 2
    value = S * omega @ f
    # suffix sums over the points after interval i: A_i = sum_{j > i} S omega_j df/dx(x_j, y_j)
    a, b = S * omega * fx, S * omega * fy
    A, B = np.cumsum(a[::-1])[::-1][1:], np.cumsum(b[::-1])[::-1][1:]
    k = np.arange(1, len(coeffs))
    P = s_nodes[..., None] ** (k + 1) / (k + 1)  # d theta(s) / d c_k at the nodes, (M, 3, n)
    weight = cos_w * B[:, None] - sin_w * A[:, None]  # d cost / d theta at each node
    grad = np.empty(len(coeffs))
    grad[:-1] = np.einsum("mq,mqk->k", weight, P)
    theta_u = polyval(th_poly, S * u)  # d s_j / d S = u_j: a point moves along the path
    grad[-1] = omega @ f + u @ (a * np.cos(theta_u) + b * np.sin(theta_u))
    return value, grad


def _curvature_rows(coeffs, S, u):
    """kappa(S u), dkappa/ds(S u) and their derivatives w.r.t. p, at the points u."""
    n1 = len(coeffs)
    s = S * u
    k = np.arange(1, n1)
    d1 = polyder(coeffs)
    kap, dkap = polyval(coeffs, s), polyval(d1, s)
    dkap_dp = np.column_stack([s[:, None] ** k, u * dkap])
    ddkap_dp = np.column_stack([k * s[:, None] ** (k - 1), u * polyval(polyder(d1), s)])
    return kap, dkap, dkap_dp, ddkap_dp


def _last_point_memo(fn):
    """Cache fn(z) for the last z: SLSQP asks for a constraint's value and Jacobian separately."""
    last = {}

    def wrapped(z):
        key = z.tobytes()
        if key not in last:
            last.clear()
            last[key] = fn(z)
        return last[key]

    return wrapped


def optimize_path(goal: Goal, init: CurvaturePath, order: int, cost, *, constrain_curvature: bool,
                  max_iter: int = 100, spacing_mm: float = 1.0) -> OptimizeOutcome:
    """Minimise `cost` over order-`order` curvature polynomials meeting `goal`'s end postures,
    starting from `init` (any lower order, padded with zero coefficients)."""
    start = np.asarray(goal.start, float)
    target = np.asarray(goal.goal, float)
    L = max(float(np.hypot(*(target[:2] - start[:2]))), 1.0)
    coeffs0 = np.zeros(order + 1)
    coeffs0[: len(init.coeffs)] = init.coeffs
    kpow = np.arange(2, order + 2)  # c_k scaled by L^(k+1), k = 1 .. n
    to_p = np.append(1.0 / L**kpow, L)  # dp/dz (diagonal)
    z0 = np.append(coeffs0[1:] / to_p[:-1], init.length / L)
    n_intervals = max(32, int(np.ceil(init.length / spacing_mm)))
    u_check = np.linspace(0.0, 1.0, 41)
    kappa_lim, dkappa_lim = BOUND_MARGIN * goal.kappa_max, BOUND_MARGIN * goal.dkappa_max
    row_scale = np.array([1 / L, 1 / L, 1.0, L])  # dx/L, dy/L, dtheta, L dkappa

    def unpack(z):
        return np.concatenate([start[3:4], z[:-1] * to_p[:-1]]), z[-1] * L

    cost0 = max(path_cost(start[:3], coeffs0, init.length, cost, n_intervals)[0], 1e-12)

    def objective(z):
        coeffs, S = unpack(z)
        value, grad = path_cost(start[:3], coeffs, S, cost, n_intervals)
        return value / cost0, grad * to_p / cost0

    @_last_point_memo
    def end_residual(z):
        coeffs, S = unpack(z)
        end, J = end_state_and_jacobian(start[None, :3], coeffs[None], np.array([S]))
        r = end[0] - target
        r[2] = wrap_angle(r[2])
        return r * row_scale, (J[0] * row_scale[:, None]) * to_p

    constraints = [{"type": "eq", "fun": lambda z: end_residual(z)[0], "jac": lambda z: end_residual(z)[1]}]
    if constrain_curvature:
        @_last_point_memo
        def curvature_bounds(z):  # (value, Jacobian) of the scaled margins, all >= 0 when feasible
            coeffs, S = unpack(z)
            kap, dkap, dk, ddk = _curvature_rows(coeffs, S, u_check)
            k, dk_max = kap / goal.kappa_max, dkap / goal.dkappa_max
            klim, dlim = kappa_lim / goal.kappa_max, dkappa_lim / goal.dkappa_max
            value = np.concatenate([klim - k, klim + k, dlim - dk_max, dlim + dk_max])
            jac = np.vstack([-dk / goal.kappa_max, dk / goal.kappa_max,
                             -ddk / goal.dkappa_max, ddk / goal.dkappa_max]) * to_p
            return value, jac

        constraints.append({"type": "ineq", "fun": lambda z: curvature_bounds(z)[0],
                            "jac": lambda z: curvature_bounds(z)[1]})
    from scipy.optimize import minimize  # only the SLSQP path needs it: a plan by Gauss-Newton does not load it

    bounds = [(None, None)] * order + [(0.3, 20.0)]  # S between 0.3 and 20 chords
    with np.errstate(all="ignore"):
        sol = minimize(objective, z0, jac=True, method="SLSQP", bounds=bounds, constraints=constraints,
                       options={"maxiter": max_iter, "ftol": 1e-9})
    coeffs, S = unpack(sol.x)
    coeffs, S, end_ok = _polish_one(start, target, coeffs, S)
    path = CurvaturePath(tuple(start[:3]), coeffs, S)
    success = bool(sol.success) and end_ok and np.all(np.isfinite(coeffs))
    message = "converged" if success else (sol.message if not sol.success else "end point not met after polish")
    final_cost = path_cost(start[:3], coeffs, S, cost, n_intervals)[0]
    return OptimizeOutcome(success, str(message), path, int(sol.nit), float(final_cost))


def retarget(path: CurvaturePath, goal: Goal) -> CurvaturePath | None:
    """The same-order path nearest to `path` (minimum-norm Newton steps) that meets `goal`'s end
    postures, or None if that fails: a warm start from a neighbouring fan candidate."""
    start, target = np.asarray(goal.start, float), np.asarray(goal.goal, float)
    coeffs, S, ok = _polish_one(start, target, np.asarray(path.coeffs, float), path.length)
    return CurvaturePath(tuple(start[:3]), coeffs, S) if ok else None


def _polish_one(start, target, coeffs, S):
    """polish_batch for one path: (coeffs, S, met)."""
    c, S_, ok = polish_batch(start[None], target[None], np.asarray(coeffs, float)[None], np.array([float(S)]))
    return c[0], float(S_[0]), bool(ok[0])


def polish_batch(starts, goals, coeffs, S, steps: int = 8):
    """Minimum-norm Newton steps on the end-point equalities alone, for every row at once
    (starts (B, 4), goals (B, 4), coeffs (B, n+1), S (B,) [mm]; S^-k column scaling as in the
    cubic solver). Returns coeffs, S and which rows meet ACCEPT_* with S > 0. SLSQP meets the
    equalities only to ~1e-8, and a re-aimed neighbour not at all: this brings both to 1e-9."""
    coeffs, S = coeffs.copy(), S.copy()
    n1 = coeffs.shape[1]
    for _ in range(steps):
        end, J = end_state_and_jacobian(starts[:, :3], coeffs, S)
        r = end - goals
        r[:, 2] = wrap_angle(r[:, 2])
        met = (np.abs(r[:, :2]).max(axis=1) <= TOL_MM) & (np.abs(r[:, 2]) <= TOL_RAD) & (np.abs(r[:, 3]) <= TOL_KAPPA)
        if met.all():
            break
        col = np.column_stack([S[:, None] ** -np.arange(1.0, n1), np.ones_like(S)])  # S^-k, as in the cubic solver
        Jc = J * col[:, None, :]
        with np.errstate(all="ignore"):
            try:
                y = np.linalg.solve(Jc @ np.swapaxes(Jc, 1, 2), -r[..., None])
            except np.linalg.LinAlgError:
                y = np.linalg.pinv(Jc @ np.swapaxes(Jc, 1, 2)) @ -r[..., None]
            dq = (np.swapaxes(Jc, 1, 2) @ y)[..., 0] * col
        dq[met] = 0.0
        coeffs[:, 1:] += dq[:, :-1]
        S += dq[:, -1]
    end, _ = end_state_and_jacobian(starts[:, :3], coeffs, S)
    r = end - goals
    ok = ((np.abs(r[:, :2]).max(axis=1) <= ACCEPT_MM) & (np.abs(wrap_angle(r[:, 2])) <= ACCEPT_RAD)
          & (np.abs(r[:, 3]) <= ACCEPT_KAPPA) & (S > 0))
    return coeffs, S, ok

"""The penetration-cost optimisation of many fan candidates at once (the `batched` optimizer).

Each candidate b has a curvature polynomial of order n with p = [c_1 .. c_n, S] (c_0 = kappa0
fixed), in the same scaled variables as planner.optimize, z = [c_k L^(k+1), S / L]. Everything
to be driven to zero is a residual of one least-squares problem,

    r = [ sqrt(S w_j) short_j ,  sqrt(rho) max(0, |kappa(s_i)| / kappa_lim - 1),
          sqrt(rho) max(0, |kappa'(s_i)| / dkappa_lim - 1) ]

short_j = max(0, D_c + margin - sd(x_j, y_j)) the penetration at the trapezoid points s_j = S j/M
(the penetration cost is int short^2 ds), and the bounds as squared hinges at 41 points, at
99.5 % of the limits as in planner.optimize. The four end-point equalities h(z) = 0 are kept
in every step: Levenberg-Marquardt steps of the equality-constrained linear least-squares
problem (a Gauss-Newton SQP step)

    min |J dz + r|^2 + lambda |D dz|^2   subject to   A dz = -h,

solved for the whole batch with one stacked KKT solve per iteration. A candidate is done when
every residual is zero (no penetration with the margin, no bound exceeded) and h is small; it
then gets the same minimum-norm Newton polish as planner.optimize, and the caller re-checks the
exact bounds and the clearance sampled every 0.25 mm.
"""

from dataclasses import dataclass

import numpy as np

from planner.cspace import ClearanceField
from planner.curvature_path import end_state_and_jacobian, theta_coeffs
from planner.optimize import BOUND_MARGIN, polish_batch
from planner.spiral import wrap_angle

HINGE_WEIGHT = 1e3  # rho: a bound exceeded by 3 % weighs as much as the whole starting penetration
# A row is offered to the caller's exact check once the interpolated field clears D_c by this at
# its trapezoid points: the certified clearance (planner.clearance) reads up to sum h^2 / (8 D_c)
# (0.06 mm at 1 mm cells) under the interpolation, and offers inside that band were mostly
# refused, each an exact evaluation (default3d: 22 evaluations a plan at 0 mm, 9 at 0.05 mm).
NEAR_SLACK_MM = 0.05
EQUALITY_WEIGHT = 1e4  # sigma of the merit |r|^2 + sigma |h|^2 that accepts or rejects a step
MAX_ITER = 24
ORDER4_MAX_ITER = 8  # order 4 has one degree of freedom beyond the end point: a short warm-up for max_order
# Done: no penetration of D_c + margin / 2 at the trapezoid points (at most ~1 mm apart, so the
# 0.25 mm re-check of D_c holds between them), no bound exceeded beyond 0.4 % of its 99.5 %
# target (0.995 x 1.004 < 1), and the end point met to 1e-7 (scaled) before polishing.
DONE_SHORT_FRACTION = 0.5
DONE_HINGE_EXCESS = 0.004
CHECK_POINTS = np.linspace(0.0, 1.0, 41)
S_BOUNDS = (0.3, 20.0)  # S between 0.3 and 20 chords
PROJECTION_STEPS = 1
STALL_WINDOW, STALL_GAIN = 6, 0.05  # a row whose merit fell less than 5 % in 6 iterations stops


@dataclass(frozen=True)
class BatchProblem:
    """B end-point problems of one polynomial order, world frame (mm, rad, 1/mm)."""

    starts: np.ndarray  # (B, 4) x0, y0, theta0, kappa0
    goals: np.ndarray  # (B, 4) x, y, theta, kappa at s = S
    kappa_max: float
    dkappa_max: float
    field: ClearanceField
    margin_mm: float = 0.5


@dataclass(frozen=True)
class BatchOutcome:
    """What a batched deformation returns per row (2-D: coeffs (B, n+1) of kappa [1/mm^(i+1)];
    3-D, planner.batch_optimize3d: coeffs (B, 2, n+1) of kappa1 and kappa2)."""

    success: np.ndarray  # (B,) bool: the end point polished (the caller checks the rest exactly)
    done: np.ndarray  # (B,) bool: the residuals met their tolerances before polishing
    coeffs: np.ndarray  # (B, n+1)
    length: np.ndarray  # (B,) S [mm]
    nit: np.ndarray  # (B,) iterations
    merit: np.ndarray  # (B,) final merit, relative to the starting penetration cost (1 at the start)


def optimize_batch(problem: BatchProblem, init_coeffs: np.ndarray, init_length: np.ndarray, order: int,
                   accept=None, spacing_mm: float = 1.0, max_iter: int | None = None,
                   rank: np.ndarray | None = None) -> BatchOutcome:
    """Deform B initial paths (any lower order, padded with zero coefficients) into order-`order`
    paths that meet the goals, leave the clearance with a margin and keep the bounds.

    `accept(rows, coeffs, S) -> bool mask`, if given, is the caller's exact feasibility check:
    a row still iterating whose residuals say it is near feasible (clearance D_c at the
    trapezoid points, no bound exceeded) is polished and offered to it, and stops there if
    accepted (the residuals' own tolerances are stricter than the check). `rank` (B,) int, if
    given with `accept`, makes the search stop at its first answer of the best rank: once a row
    is accepted, every row of the same or a worse (higher) rank stops where it is, and the
    caller takes the accepted rows of the lowest rank (rows of better ranks go on)."""
    B = len(problem.starts)
    coeffs0 = np.zeros((B, order + 1))
    coeffs0[:, : init_coeffs.shape[1]] = init_coeffs
    coeffs0[:, 0] = problem.starts[:, 3]
    chord = np.maximum(np.hypot(*(problem.goals[:, :2] - problem.starts[:, :2]).T), 1.0)
    scale = _Scaling(chord, order)
    n_intervals = max(16, int(np.ceil(init_length.max() / spacing_mm)))
    model = _Residuals(problem, scale, n_intervals)
    z = scale.to_z(coeffs0, init_length)
    model.cost0 = np.maximum(model.penetration_cost(z), 1e-12)

    def offer(rows, z_rows):  # the caller's check sees coefficients and lengths
        return accept(rows, *scale.from_z(z_rows, problem.starts[rows, 3], rows))

    z, state, nit = iterate(model, z, max_iter or (ORDER4_MAX_ITER if order == 4 else MAX_ITER),
                            project=order > 4, accept=offer if accept is not None else None, rank=rank)
    coeffs, S = scale.from_z(z, problem.starts[:, 3])
    coeffs, S, polished = polish_batch(problem.starts, problem.goals, coeffs, S)
    success = polished & np.isfinite(coeffs).all(axis=1)
    return BatchOutcome(success, state.done.copy(), coeffs, S, nit, state.merit.copy())


def iterate(model, z, max_iter: int, project: bool, accept=None, rank=None):
    """The Levenberg-Marquardt SQP loop over a batch, whatever the path model (2-D or 3-D).

    `model` gives evaluate(z, rows) -> _State, project(z, rows) -> z (back onto the end-point
    equalities: the step's second-order correction), polish(z, rows) -> (z, ok) and S_COLUMN
    (the index of S / L in z, clipped to S_BOUNDS). A row stops when done, when its damping
    exceeds 1e8, when its merit fell less than STALL_GAIN over STALL_WINDOW iterations, or when
    `accept(rows, z) -> bool mask` accepts its polished z (offered once its residuals say it
    is near feasible), or once a row of the same or a better (lower) `rank` (B,) was accepted.
    Returns z, the state at z, and iterations per row."""
    B = len(z)
    z = z.copy()
    state = model.evaluate(z, np.arange(B))
    lam = np.full(B, 1e-3)
    nit = np.zeros(B, int)
    best = state.merit.copy()  # merit at the last check of progress
    active = ~state.done
    for it in range(max_iter):
        rows = np.flatnonzero(active)
        if not len(rows):
            break
        current = state if len(rows) == B else state.rows(rows)  # read before state.put below
        trial_z = z[rows] + _kkt_step(current.J, current.r, current.A, current.h, lam[rows])
        if project:
            trial_z = model.project(trial_z, rows)
        trial_z[:, model.S_COLUMN] = np.clip(trial_z[:, model.S_COLUMN], *S_BOUNDS)
        trial = model.evaluate(trial_z, rows)
        better = trial.merit < current.merit
        z[rows[better]] = trial_z[better]
        state.put(rows[better], trial.rows(np.flatnonzero(better)))
        lam[rows] = np.where(better, np.maximum(lam[rows] / 3, 1e-9), lam[rows] * 4)
        nit[rows] += 1
        active &= ~state.done & (lam < 1e8)
        if accept is not None and (active & state.near).any():
            rows = np.flatnonzero(active & state.near)
            polished, ok = model.polish(z[rows], rows)
            good = ok & accept(rows, polished)
            z[rows[good]] = polished[good]
            active[rows[good]] = False
            if rank is not None and good.any():
                active &= rank < rank[rows[good]].min()
        if (it + 1) % STALL_WINDOW == 0:  # drop rows that gained less than STALL_GAIN over the window
            active &= state.merit < (1 - STALL_GAIN) * best
            best = state.merit.copy()
    return z, state, nit


class _Scaling:
    """z = [c_k L^(k+1), S / L] <-> p = [c_1 .. c_n, S], L the chord per candidate."""

    def __init__(self, chord, order):
        self.L = chord
        kpow = np.arange(2, order + 2)
        self.to_p = np.column_stack([1.0 / chord[:, None] ** kpow, chord])  # dp/dz, (B, n+1)

    def to_z(self, coeffs, S, rows=slice(None)):
        return np.column_stack([coeffs[:, 1:], S]) / self.to_p[rows]

    def from_z(self, z, kappa0, rows=slice(None)):
        p = z * self.to_p[rows]
        return np.column_stack([kappa0, p[:, :-1]]), p[:, -1]


@dataclass
class _State:
    """Residuals r (B, R), their Jacobian J (B, R, n+1), the end-point residual h (B, 4) with its
    Jacobian A (B, 4, n+1), all in z; the merit; whether done, and whether near enough to
    feasible to be worth the caller's exact check."""

    r: np.ndarray
    J: np.ndarray
    h: np.ndarray
    A: np.ndarray
    merit: np.ndarray
    done: np.ndarray
    near: np.ndarray

    def rows(self, index) -> "_State":
        return _State(*(getattr(self, name)[index] for name in _State.__dataclass_fields__))

    def put(self, index, other: "_State") -> None:
        for name in _State.__dataclass_fields__:
            getattr(self, name)[index] = getattr(other, name)


def make_state(r, J, h, A, worst_short, worst_hinge, margin_mm: float) -> _State:
    """The state of a batch from its residuals (see _State), the deepest shortfall of the
    clearance with margin [mm] and the largest bound excess (relative) per row."""
    merit = (r * r).sum(axis=1) + EQUALITY_WEIGHT * (h * h).sum(axis=1)
    small_h = np.abs(h).max(axis=1) <= 1e-7
    done = (worst_short <= DONE_SHORT_FRACTION * margin_mm) & (worst_hinge <= DONE_HINGE_EXCESS) & small_h
    near = (worst_short <= margin_mm - NEAR_SLACK_MM) & (worst_hinge <= 1 / BOUND_MARGIN - 1)
    return _State(r, J, h, A, merit, done, near)


def hinge_residuals(ratio):
    """sqrt(rho) max(0, |v| - 1) of bound ratios v = value / limit (B, m) (a squared hinge on
    each bound in the least-squares merit) and its derivative d residual / d v."""
    size = np.abs(ratio)
    over = size > 1
    rho = np.sqrt(HINGE_WEIGHT)
    return rho * np.where(over, size - 1, 0.0), rho * np.where(over, np.sign(ratio), 0.0)


class _Residuals:
    """The batch's residuals and Jacobians at z (see the module docstring)."""

    S_COLUMN = -1

    def __init__(self, problem: BatchProblem, scale: _Scaling, n_intervals: int):
        self.p, self.scale = problem, scale
        self.u = np.linspace(0.0, 1.0, n_intervals + 1)
        self.h_u = 1.0 / n_intervals
        self.omega = np.full(n_intervals + 1, self.h_u)
        self.omega[[0, -1]] /= 2
        self.cost0 = np.ones(len(problem.starts))
        # positions by the midpoint rule per interval: within ~1e-4 mm over 100 mm at 1 mm
        # intervals and kappa 0.0065 /mm (the exact 0.25 mm re-check decides feasibility)
        self.mid_u = self.u[:-1] + self.h_u / 2
        n = scale.to_p.shape[1] - 1
        k1 = np.arange(2, n + 2)  # k + 1 for k = 1 .. n
        self.mid_pow = self.mid_u[:, None] ** k1 / k1  # d theta / d c_k at the midpoints, / S^(k+1)
        # theta(S u) = sum_k (th_k S^k) u^k at the midpoints and then the trapezoid points: one product
        self.u_pow = np.concatenate([self.mid_u, self.u])[None, :] ** np.arange(n + 2)[:, None]
        self.vander = CHECK_POINTS[:, None] ** np.arange(n + 1)
        self.row_scale = np.column_stack([1 / scale.L, 1 / scale.L, np.ones_like(scale.L), scale.L])

    def penetration_cost(self, z) -> np.ndarray:
        """int short^2 ds (trapezoid) of every row at z: the normalisation of its residuals."""
        rows = np.arange(len(z))
        coeffs, S = self.scale.from_z(z, self.p.starts[:, 3])
        r_pen, _ = self._penetration(rows, coeffs, S, np.empty((len(z), len(self.u), coeffs.shape[1])))
        return np.einsum("br,br->b", r_pen, r_pen)

    def project(self, z, rows, steps: int = PROJECTION_STEPS):
        """z moved back onto the end-point equalities by minimum-norm Newton steps: the step's
        second-order correction, so that the merit compares points that meet the end point
        (the equalities are curved, and a linearised step leaves them by its square)."""
        for _ in range(steps):
            coeffs, S = self.scale.from_z(z, self.p.starts[rows, 3], rows)
            h, A = self._end(rows, coeffs, S)
            z = z + min_norm_step(A, h)
        return z

    def polish(self, z, rows):
        """z of `rows` with the end point met to 1e-9 (planner.optimize.polish_batch), and which rows met it."""
        starts = self.p.starts[rows]
        coeffs, S, ok = polish_batch(starts, self.p.goals[rows], *self.scale.from_z(z, starts[:, 3], rows))
        return self.scale.to_z(coeffs, S, rows), ok

    def _end(self, rows, coeffs, S):
        """The scaled end-point residual h (B, 4) and its Jacobian in z (B, 4, n+1)."""
        end, J_end = end_state_and_jacobian(self.p.starts[rows, :3], coeffs, S)
        h = end - self.p.goals[rows]
        h[:, 2] = wrap_angle(h[:, 2])
        h *= self.row_scale[rows]
        return h, J_end * self.row_scale[rows][:, :, None] * self.scale.to_p[rows][:, None, :]

    def evaluate(self, z, rows) -> _State:
        """The state of problems `rows` at their variables z (len(rows), n+1)."""
        to_p = self.scale.to_p[rows]
        coeffs, S = self.scale.from_z(z, self.p.starts[rows, 3], rows)
        n_pen = len(self.u)
        J = np.empty((len(rows), n_pen + 2 * len(CHECK_POINTS), coeffs.shape[1]))
        r_pen, short = self._penetration(rows, coeffs, S, J[:, :n_pen])
        r_hinge = self._hinges(coeffs, S, J[:, n_pen:])
        norm = np.sqrt(self.cost0[rows])
        r = np.concatenate([r_pen / norm[:, None], r_hinge], axis=1)
        J[:, :n_pen] /= norm[:, None, None]
        J *= to_p[:, None, :]
        h, A = self._end(rows, coeffs, S)
        return make_state(r, J, h, A, short.max(axis=1), r_hinge.max(axis=1, initial=0.0) / np.sqrt(HINGE_WEIGHT),
                          self.p.margin_mm)

    def _penetration(self, rows, coeffs, S, J):
        """r_j = sqrt(S w_j) short_j at the trapezoid points and short; dr/dp written into J (B, M+1, n+1).
        Positions as complex numbers x + i y = int exp(i theta) ds, one cumulative sum for both."""
        B, n1 = coeffs.shape
        M = len(self.mid_u)
        th_poly = theta_coeffs(self.p.starts[rows, 2], coeffs)
        theta = (th_poly * S[:, None] ** np.arange(n1 + 1)) @ self.u_pow  # midpoints, then points
        trig = unit_phasors(theta)
        e = trig[:, :M] * (S * self.h_u)[:, None]  # exp(i theta) ds per interval
        xy = np.empty((B, M + 1), complex)
        xy[:, 0] = 0.0
        np.cumsum(e, axis=1, out=xy[:, 1:])
        xy += (self.p.starts[rows, 0] + 1j * self.p.starts[rows, 1])[:, None]
        sd, gx, gy = self.p.field.signed_with_gradient(xy.real, xy.imag)
        short = np.maximum(0.0, self.p.field.clearance_mm + self.p.margin_mm - sd)
        root = np.sqrt(S[:, None] * self.omega)  # sqrt(S w_j)
        J[...] = 0.0
        b, j = np.nonzero(short > 0)  # only points short of the clearance have a gradient
        if len(b):
            hit, slot = _groups(b)
            # d theta / d c_k = S^(k+1) u^(k+1) / (k+1) at the midpoints, and point j integrates
            # the intervals before it: one cumulative sum of the per-interval derivatives, over
            # the rows with a hit and up to the last point hit
            last = j.max()
            dxy_dc = np.empty((len(hit), last + 1, n1 - 1), complex)
            dxy_dc[:, 0] = 0.0
            np.cumsum(e[hit, :last, None] * self.mid_pow[:last], axis=1, out=dxy_dc[:, 1:])
            dxy_dc_bj = dxy_dc[slot, j] * (1j * S[b, None] ** np.arange(2, n1 + 1))
            g = (gx[b, j] - 1j * gy[b, j]) * root[b, j]  # conj(grad) so that Re(g dxy) = grad . dxy
            J[b, j, :-1] = -(g[:, None] * dxy_dc_bj).real
            # d s_j / d S = u_j: along the path; and d sqrt(S w_j) / d S
            J[b, j, -1] = -(g * self.u[j] * trig[b, M + j]).real + short[b, j] * np.sqrt(self.omega[j] / S[b]) / 2
        return root * short, short

    def _hinges(self, coeffs, S, J):
        """sqrt(rho) max(0, |kappa| / lim - 1) and the same for kappa' at the check points; their
        Jacobian written into J (B, 2 x 41, n+1). kappa(S u) = sum_k c_k S^k u^k is one product
        with u's Vandermonde; d kappa / d c_k = (S u)^k, d kappa / d S = u kappa'; d kappa' / d c_k
        = k (S u)^(k-1), d kappa' / d S = u kappa''."""
        B, n1 = coeffs.shape
        m = len(CHECK_POINTS)
        V = self.vander[:, :n1]  # u^k, (41, n+1)
        S_pow = S[:, None] ** np.arange(n1)
        a = coeffs * S_pow  # kappa(S u) = V a
        k = np.arange(n1)
        kap = a @ V.T
        dkap = (a[:, 1:] * k[1:] / S[:, None]) @ V[:, : n1 - 1].T  # kappa'(S u)
        ddkap = (a[:, 2:] * (k[2:] * k[1:-1]) / S[:, None] ** 2) @ V[:, : n1 - 2].T if n1 > 2 else 0 * kap
        lim_kappa, lim_dkappa = BOUND_MARGIN * self.p.kappa_max, BOUND_MARGIN * self.p.dkappa_max
        r, w = hinge_residuals(np.concatenate([kap / lim_kappa, dkap / lim_dkappa], axis=1))
        w_kappa, w_dkappa = w[:, :m] / lim_kappa, w[:, m:] / lim_dkappa
        J[:, :m, :-1] = w_kappa[..., None] * S_pow[:, None, 1:] * V[None, :, 1:]
        J[:, :m, -1] = w_kappa * CHECK_POINTS * dkap
        J[:, m:, :-1] = w_dkappa[..., None] * k[1:] * S_pow[:, None, :-1] * V[None, :, :-1]
        J[:, m:, -1] = w_dkappa * CHECK_POINTS * ddkap
        return r


def _groups(b):
    """(the distinct values of the sorted index array b, each element's position among them):
    np.unique(b, return_inverse=True) without its sort."""
    first = np.empty(len(b), bool)
    first[0] = True
    np.not_equal(b[1:], b[:-1], out=first[1:])
    return b[first], np.cumsum(first) - 1


def unit_phasors(theta):
    """exp(i theta) elementwise, by cos and sin written into the real and imaginary parts: the
    same values as np.exp(1j * theta) in about two thirds of the time."""
    out = np.empty(np.shape(theta), complex)
    np.cos(theta, out=out.real)
    np.sin(theta, out=out.imag)
    return out


def min_norm_step(A, h):
    """dz of least norm with A dz = -h for each row (A (B, m, P), h (B, m)); zero where that is
    not finite, the pseudo-inverse where A A' is singular (an end point that no longer moves)."""
    with np.errstate(all="ignore"):
        try:
            step = (np.swapaxes(A, 1, 2) @ np.linalg.solve(A @ np.swapaxes(A, 1, 2), -h[..., None]))[..., 0]
        except np.linalg.LinAlgError:
            step = (np.linalg.pinv(A) @ -h[..., None])[..., 0]
    return np.where(np.isfinite(step), step, 0.0)


def _kkt_step(J, r, A, h, lam):
    """dz of min |J dz + r|^2 + lam |D dz|^2 s.t. A dz = -h for each row (D^2 = diag(J'J) + eps)."""
    Jt = np.swapaxes(J, 1, 2)
    H = Jt @ J
    g = (Jt @ r[..., None])[..., 0]
    n, m = H.shape[-1], A.shape[1]  # unknowns, equalities
    diag = np.einsum("bii->bi", H)
    damping = lam[:, None] * (diag + 1e-9 * (diag.max(axis=1, keepdims=True) + 1e-12))
    K = np.zeros((len(J), n + m, n + m))
    K[:, :n, :n] = H + damping[:, :, None] * np.eye(n)
    K[:, :n, n:] = np.swapaxes(A, 1, 2)
    K[:, n:, :n] = A
    rhs = np.concatenate([-g, -h], axis=1)
    try:
        sol = np.linalg.solve(K, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        sol = (np.linalg.pinv(K) @ rhs[..., None])[..., 0]
    return sol[:, :n]

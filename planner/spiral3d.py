"""The cubic 3-D spiral: issue 11's square Newton system, the 3-D twin of planner.spiral.

Finds z = [c1_1, c1_2, c1_3, c2_1, c2_2, c2_3, S] so that the path of planner.path3d with
kappa1 = k1_0 + c1_1 s + c1_2 s² + c1_3 s³ and kappa2 likewise (k1_0, k2_0 the start curvature,
held fixed) from the start pose (p0, R0) meets the 7 end constraints of
planner.path3d.residual_and_jacobian_3d: position (3), arrival tangent (2), arrival curvature
(kappa1, kappa2)(S) in the transported frame (2). World frame of planner.frame3d, mm, 1/mm.

Damped Newton as in planner.spiral: the analytic Jacobian, solved in chord-normalised variables
(c_k L^(k+1), S / L with L the chord; residual rows position / L, tangent, curvature L), so the
7x7 system is dimensionless; steps chosen by backtracking (Armijo) on the squared normalised
residual, S kept positive. The initial guess is the 2-D spiral (planner.spiral) in the plane
through p0 containing T0 and the chord, so a planar problem starts at its answer.

A solution needs T(S) . goal_T > 0: the tangent residual is also zero for the reversed tangent,
which is reported as REVERSED.
"""

from dataclasses import dataclass, field, fields

import numpy as np

from planner import spiral
from planner.errors import InputError
from planner.path3d import (CurvaturePath3D, check_curvature, check_direction, check_frame, check_points,
                            curvature_bounds_3d_batch, residual_and_jacobian_3d)
from planner.spiral import (COINCIDENT, CONVERGED, DIVERGED, MAX_ITER, MAX_ITERATIONS, MAX_LENGTH_FACTOR, STALLED,
                            TOL_KAPPA, TOL_MM, TOL_RAD)

REVERSED = 6
MESSAGES = {**spiral.MESSAGES, REVERSED: "converged to the reversed arrival tangent (T(S) . goal_T < 0)"}
CHUNK_ROWS = 128  # a chunk's Jacobian integrals take ~8 MB at 150 mm
LINE_SEARCH_HALVINGS = 10  # a row needing a step below 2^-10 has stalled: more halvings only crawl, at full cost
ARMIJO = 2e-4
_TOL = np.array([TOL_MM] * 3 + [TOL_RAD] * 2 + [TOL_KAPPA] * 2)
_ROW_POWERS = np.array([-1.0] * 3 + [0.0] * 2 + [1.0] * 2)  # residual rows times L^power
_COL_POWERS = np.array([-2.0, -3.0, -4.0] * 2 + [1.0])  # z = q L^power, q the normalised unknowns


@dataclass(frozen=True)
class Spiral3DResult:
    """Outcome of one 3-D solve. residual (7,) = achieved minus goal, as in
    planner.path3d.residual_and_jacobian_3d (mm, -, -, 1/mm)."""

    success: bool
    status: int
    message: str
    nit: int
    residual: np.ndarray
    path: CurvaturePath3D = field(repr=False)

    @property
    def coeffs1(self) -> np.ndarray:
        return self.path.coeffs1

    @property
    def coeffs2(self) -> np.ndarray:
        return self.path.coeffs2

    @property
    def length(self) -> float:
        return self.path.length

    def sample(self, ds: float):
        return self.path.sample(ds)

    def curvature_bounds(self) -> tuple[float, float]:
        return self.path.curvature_bounds()


@dataclass(frozen=True)
class Spiral3DBatch:
    """Outcome of B 3-D solves as arrays, row i for problem i (world frame, mm, 1/mm)."""

    status: np.ndarray  # (B,) int: planner.spiral's statuses or REVERSED
    nit: np.ndarray  # (B,) Newton iterations
    residual: np.ndarray  # (B, 7) achieved minus goal; inf where never solved
    start_p: np.ndarray  # (B, 3)
    start_R: np.ndarray  # (B, 3, 3)
    coeffs1: np.ndarray  # (B, 4) power basis of kappa1 [1/mm^(i+1)]
    coeffs2: np.ndarray  # (B, 4) power basis of kappa2
    length: np.ndarray  # (B,) S [mm]

    def __len__(self) -> int:
        return len(self.status)

    @property
    def success(self) -> np.ndarray:
        return self.status == CONVERGED

    def curvature_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(max |kappa| (B,), max |dkappa/ds| (B,)) on [0, S], exact up to root-finding round-off."""
        return curvature_bounds_3d_batch(self.coeffs1, self.coeffs2, self.length)

    def results(self) -> list[Spiral3DResult]:
        """One Spiral3DResult per row. A row never solved (COINCIDENT) gets a 1 mm stand-in path."""
        return [Spiral3DResult(st == CONVERGED, st, MESSAGES[st], it, self.residual[i],
                               CurvaturePath3D(self.start_p[i], self.start_R[i], self.coeffs1[i], self.coeffs2[i],
                                               S if S > 0 else 1.0))
                for i, (st, it, S) in enumerate(zip(self.status.tolist(), self.nit.tolist(), self.length.tolist()))]


# ---------------------------------------------------------------------------------------------
# Input and initial guess


def check_queries(start_p, start_R, start_kappa, goal_p, goal_T, goal_kappa):
    """The six arrays of a batch of B queries, checked (InputError with one line otherwise):
    points (B, 3) [mm], start frames (B, 3, 3) orthonormal, curvatures (B, 2) [1/mm], goal
    tangents (B, 3) non-zero (returned unit)."""
    start_p = check_points(np.atleast_2d(start_p), "start point")
    B = len(start_p)
    arrays = (start_p,
              check_frame(start_R).reshape(-1, 3, 3),
              check_curvature(np.atleast_2d(start_kappa), "start curvature"),
              check_points(np.atleast_2d(goal_p), "goal point"),
              check_direction(np.atleast_2d(goal_T), "goal tangent"),
              check_curvature(np.atleast_2d(goal_kappa), "goal curvature"))
    if any(len(a) != B for a in arrays):
        raise InputError(f"a batch of 3-D queries needs the same number of rows in every array, got "
                         f"{[len(a) for a in arrays]}")
    return arrays


def _plane_of(start_R, chord, goal_T):
    """Unit normals (B, 3) of the plane through T0 and the chord (T0 x goal_T, then N2, where those
    are parallel)."""
    T0 = start_R[:, :, 0]
    n = np.cross(T0, chord)
    weak = np.linalg.norm(n, axis=1) <= 1e-9 * np.linalg.norm(chord, axis=1)
    n[weak] = np.cross(T0[weak], goal_T[weak])
    weak = np.linalg.norm(n, axis=1) <= 1e-9
    n[weak] = start_R[weak, :, 2]
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def initial_guess_3d(start_p, start_R, start_kappa, goal_p, goal_T, goal_kappa):
    """(coeffs1 (B, 4), coeffs2 (B, 4), S (B,)) from the 2-D cubic spiral in the plane through p0
    spanned by T0 and the chord: the goal tangent and both curvatures are projected on that plane,
    the 2-D problem solved by planner.spiral (its own initial guess where it fails), and the 2-D
    curvature kappa(s) about the plane's normal n becomes kappa1 = kappa cos psi, kappa2 = kappa sin psi
    with n x T0 = cos psi N1 + sin psi N2. The start curvature stays the given one."""
    chord = goal_p - start_p
    T0 = start_R[:, :, 0]
    n = _plane_of(start_R, chord, goal_T)
    e_y = np.cross(n, T0)
    cos_psi = np.einsum("bi,bi->b", e_y, start_R[:, :, 1])
    sin_psi = np.einsum("bi,bi->b", e_y, start_R[:, :, 2])
    in_plane = lambda k: k[:, 0] * cos_psi + k[:, 1] * sin_psi
    B = len(start_p)
    starts = np.zeros((B, 4))
    starts[:, 3] = in_plane(start_kappa)
    goals = np.column_stack([np.einsum("bi,bi->b", chord, T0), np.einsum("bi,bi->b", chord, e_y),
                             np.arctan2(np.einsum("bi,bi->b", goal_T, e_y), np.einsum("bi,bi->b", goal_T, T0)),
                             in_plane(goal_kappa)])
    solved = spiral.solve_cubic_arrays(starts, goals)
    coeffs, S = solved.coeffs.copy(), solved.length.copy()
    failed = ~solved.success
    if failed.any():
        coeffs[failed], S[failed] = spiral.initial_guess(starts[failed], goals[failed])
    coeffs1, coeffs2 = coeffs * cos_psi[:, None], coeffs * sin_psi[:, None]
    coeffs1[:, 0], coeffs2[:, 0] = start_kappa[:, 0], start_kappa[:, 1]
    return coeffs1, coeffs2, S


# ---------------------------------------------------------------------------------------------
# Newton


def solve_cubic3d_arrays(start_p, start_R, start_kappa, goal_p, goal_T, goal_kappa,
                         max_iter: int = MAX_ITER, guess=None) -> Spiral3DBatch:
    """Solve B cubic 3-D spirals at once, CHUNK_ROWS at a time (each row's result does not depend
    on the others beyond integration round-off).

    start_p (B, 3) [mm], start_R (B, 3, 3) = [T0 N1 N2], start_kappa (B, 2) [1/mm], goal_p (B, 3)
    [mm], goal_T (B, 3) (normalised here), goal_kappa (B, 2) [1/mm], world frame. Raises
    InputError for non-finite values, a non-orthonormal frame or a zero goal tangent; never for
    a goal it cannot reach (that row's status says why). `guess` = (coeffs1 (B, 4), coeffs2
    (B, 4), length (B,)) replaces initial_guess_3d (a warm start; columns 0, the start curvature,
    are ignored).
    """
    arrays = check_queries(start_p, start_R, start_kappa, goal_p, goal_T, goal_kappa)
    if guess is not None:
        arrays += tuple(np.array(g, float, ndmin=n) for g, n in zip(guess, (2, 2, 1)))
    parts = [_solve_chunk(*(a[i : i + CHUNK_ROWS] for a in arrays[:6]), max_iter,
                          None if guess is None else tuple(a[i : i + CHUNK_ROWS] for a in arrays[6:]))
             for i in range(0, len(arrays[0]), CHUNK_ROWS)]
    if len(parts) == 1:
        return parts[0]
    return Spiral3DBatch(*(np.concatenate([getattr(b, f.name) for b in parts]) for f in fields(Spiral3DBatch)))


def solve_cubic3d(start_p, start_R, start_kappa, goal_p, goal_T, goal_kappa, max_iter: int = MAX_ITER) -> Spiral3DResult:
    """One cubic 3-D spiral (the batch of one of solve_cubic3d_arrays): start_p (3,) [mm], start_R
    (3, 3), start_kappa (2,) [1/mm], goal_p (3,), goal_T (3,), goal_kappa (2,), world frame."""
    batch = solve_cubic3d_arrays(*(np.asarray(a, float)[None] for a in (start_p, start_R, start_kappa, goal_p,
                                                                        goal_T, goal_kappa)), max_iter)
    return batch.results()[0]


class _Problems:
    """The chunk's fixed data and its evaluation of residuals on a subset of rows."""

    def __init__(self, start_p, start_R, start_kappa, goal_p, goal_T, goal_kappa, chord):
        self.start_p, self.start_R, self.start_kappa = start_p, start_R, start_kappa
        self.goal_p, self.goal_T, self.goal_kappa = goal_p, goal_T, goal_kappa
        self.row_scale = chord[:, None] ** _ROW_POWERS
        self.col_scale = chord[:, None] ** _COL_POWERS

    def coeffs(self, rows, z):
        c1 = np.concatenate([self.start_kappa[rows, :1], z[:, 0:3]], axis=1)
        c2 = np.concatenate([self.start_kappa[rows, 1:], z[:, 3:6]], axis=1)
        return c1, c2

    def evaluate(self, rows, z):
        """(r (R, 7), J (R, 7, 7), alignment (R,), merit (R,)) at z (R, 7) for row indices rows."""
        c1, c2 = self.coeffs(rows, z)
        r, J, align = residual_and_jacobian_3d(self.start_p[rows], self.start_R[rows], c1, c2, z[:, 6],
                                               self.goal_p[rows], self.goal_T[rows], self.goal_kappa[rows])
        rs = r * self.row_scale[rows]
        return r, J, align, np.einsum("bi,bi->b", rs, rs)

    def newton_step(self, rows, r, J):
        """dz solving J dz = -r, in the chord-normalised variables."""
        rw, cz = self.row_scale[rows], self.col_scale[rows]
        J_scaled = rw[:, :, None] * J * cz[:, None, :]
        rhs = -(rw * r)[..., None]
        try:
            dq = np.linalg.solve(J_scaled, rhs)
        except np.linalg.LinAlgError:
            dq = np.linalg.pinv(J_scaled) @ rhs
        return dq[..., 0] * cz


def _converged(r):
    return np.all(np.abs(r) <= _TOL, axis=1)


def _solve_chunk(start_p, start_R, start_kappa, goal_p, goal_T, goal_kappa, max_iter, guess) -> Spiral3DBatch:
    B = len(start_p)
    chord = np.linalg.norm(goal_p - start_p, axis=1)
    status = np.full(B, -1)
    coincident = chord <= 1e-9 * np.maximum(1.0, np.abs(start_p).max(axis=1))
    if coincident.any():  # a harmless stand-in problem keeps the chunk finite
        status[coincident] = COINCIDENT
        goal_p = goal_p.copy()
        goal_p[coincident] = start_p[coincident] + start_R[coincident, :, 0]
        chord[coincident] = 1.0
    prob = _Problems(start_p, start_R, start_kappa, goal_p, goal_T, goal_kappa, chord)
    c1, c2, S = guess or initial_guess_3d(start_p, start_R, start_kappa, goal_p, goal_T, goal_kappa)
    z = np.column_stack([c1[:, 1:], c2[:, 1:], S])
    everyone = np.arange(B)
    r, J, align, phi = prob.evaluate(everyone, z)
    nit = np.zeros(B, int)
    active = status == -1
    for _ in range(max_iter):
        done = active & _converged(r)
        status[done] = CONVERGED
        active &= ~done
        rows = np.flatnonzero(active)
        if not len(rows):
            break
        dz = prob.newton_step(rows, r[rows], J[rows])
        stalled = _line_search(prob, rows, dz, z, r, J, align, phi)
        nit[rows] += 1
        status[stalled] = STALLED
        active[stalled] = False
        diverged = active & (z[:, 6] > MAX_LENGTH_FACTOR * chord)
        status[diverged] = DIVERGED
        active &= ~diverged
    else:
        status[active & _converged(r)] = CONVERGED
        status[status == -1] = MAX_ITERATIONS
    status[(status == STALLED) & _converged(r)] = CONVERGED  # stalled at the tolerance: converged
    status[(status == CONVERGED) & ~(align > 0)] = REVERSED
    residual = r.copy()
    residual[coincident] = np.inf
    c1, c2 = prob.coeffs(everyone, z)
    return Spiral3DBatch(status, nit, residual, start_p, start_R, c1, c2, z[:, 6].copy())


def _line_search(prob, rows, dz, z, r, J, align, phi):
    """Move rows by mu dz, backtracking from mu = 1 with Armijo's test on the merit; S stays above
    a quarter of its value. Updates z, r, J, align, phi in place; returns the rows no step improved."""
    pending = rows
    step = dz
    min_S = 0.25 * z[rows, 6]
    mu = 1.0
    for _ in range(LINE_SEARCH_HALVINGS):
        z_try = z[pending] + step
        positive = z_try[:, 6] > min_S
        z_try[:, 6] = np.maximum(z_try[:, 6], min_S)
        r_t, J_t, a_t, phi_t = prob.evaluate(pending, z_try)
        accept = positive & np.isfinite(phi_t) & (phi_t <= phi[pending] * (1.0 - ARMIJO * mu))
        took = pending[accept]
        z[took], r[took], J[took], align[took], phi[took] = z_try[accept], r_t[accept], J_t[accept], a_t[accept], phi_t[accept]
        pending, step, min_S = pending[~accept], 0.5 * step[~accept], min_S[~accept]
        mu *= 0.5
        if not len(pending):
            break
    return pending

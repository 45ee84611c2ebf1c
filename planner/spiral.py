"""The cubic curvature spiral (paper section III-B1, eq. 1-4, Algorithm 1).

Finds p = [a, b, c, S] so that the path with kappa(s) = kappa0 + a s + b s² + c s³ from the
start posture ends at the goal posture (x, y, theta, kappa), world frame, mm and rad. Headings
are matched modulo 2 pi: the path turns by the goal-minus-start heading wrapped to (-pi, pi].

Newton's method on the four end-point equations with the analytic Jacobian (eq. 2-3). The
update p <- p + mu dp (eq. 4) uses the paper's constant gain when `gain` is given; by default
mu is chosen by backtracking (Armijo) on the squared end-point residual, with S kept positive. The
Jacobian's columns are scaled by S^-k before solving, which leaves the Newton step unchanged but
keeps the 4x4 solve well conditioned for long paths.
"""

import math
from dataclasses import dataclass, fields, field

import numpy as np

from planner.curvature_path import CurvaturePath, curvature_bounds_batch, end_state_and_jacobian

# End-point tolerances, for every solver of the planner: Newton iterates until TOL_*; a polished
# optimised path is accepted within ACCEPT_* (a little looser, for its longer polynomials).
TOL_MM = 1e-10  # position tolerance [mm]
TOL_RAD = 1e-11  # heading tolerance [rad]
TOL_KAPPA = 1e-13  # curvature tolerance [1/mm]
ACCEPT_MM, ACCEPT_RAD, ACCEPT_KAPPA = 1e-9, 1e-9, 1e-12
MAX_ITER = 60
MAX_LENGTH_FACTOR = 20.0  # a path longer than this many chord lengths has diverged

CONVERGED, MAX_ITERATIONS, COINCIDENT, NOT_FINITE, STALLED, DIVERGED = range(6)
MESSAGES = {
    CONVERGED: "converged",
    MAX_ITERATIONS: "iteration limit reached before the end-point tolerance",
    COINCIDENT: "start and goal positions coincide",
    NOT_FINITE: "start or goal has NaN or infinite values",
    STALLED: "line search failed: no step reduces the end-point error (goal likely unreachable)",
    DIVERGED: f"path length left (0, {MAX_LENGTH_FACTOR:g} x chord]: goal unreachable for a cubic",
}


@dataclass(frozen=True)
class SpiralResult:
    """Outcome of one solve, in the spirit of scipy's OptimizeResult.

    residual = achieved end state minus goal: (dx mm, dy mm, dtheta rad, dkappa 1/mm).
    """

    success: bool
    status: int
    message: str
    nit: int
    residual: np.ndarray
    path: CurvaturePath = field(repr=False)

    @property
    def coeffs(self) -> np.ndarray:
        """[kappa0, a, b, c] in the power basis (1/mm, 1/mm², 1/mm³, 1/mm⁴)."""
        return self.path.coeffs

    @property
    def length(self) -> float:
        """S [mm]."""
        return self.path.length

    def sample(self, ds: float):
        return self.path.sample(ds)

    def curvature_bounds(self) -> tuple[float, float]:
        return self.path.curvature_bounds()


@dataclass(frozen=True)
class SpiralBatch:
    """Outcome of B solves as arrays, row i for problem i: the batched form of SpiralResult, for
    callers that go on with the whole batch (curvature bounds, records) without a Python loop."""

    status: np.ndarray  # (B,) int, one of the statuses above
    nit: np.ndarray  # (B,) Newton iterations
    residual: np.ndarray  # (B, 4) achieved end state minus goal; inf where never solved
    starts: np.ndarray  # (B, 3) start poses (x0, y0, theta0)
    coeffs: np.ndarray  # (B, 4) [kappa0, a, b, c]
    length: np.ndarray  # (B,) S [mm]

    def __len__(self) -> int:
        return len(self.status)

    @property
    def success(self) -> np.ndarray:
        return self.status == CONVERGED

    def curvature_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact (max |kappa|, max |dkappa/ds|) on [0, S] of every row's path, each (B,)."""
        return curvature_bounds_batch(self.coeffs, self.length)

    def results(self) -> list["SpiralResult"]:
        """One SpiralResult per row (its arrays are views of the batch's rows)."""
        return [SpiralResult(st == CONVERGED, st, MESSAGES[st], it, r, CurvaturePath(tuple(start), c, S))
                for st, it, r, start, c, S in zip(self.status.tolist(), self.nit.tolist(), self.residual,
                                                  self.starts.tolist(), self.coeffs, self.length.tolist())]


def _constant(value: float) -> np.ndarray:
    """A read-only 0-d array: numpy combines an array with one in about half the time it takes
    with a Python float (which it must first convert), which counts in the inner loops."""
    c = np.array(value)
    c.flags.writeable = False
    return c


_PI, _TWO_PI, _QUARTER, _HALF, _ARMIJO = map(_constant, (np.pi, 2 * np.pi, 0.25, 0.5, 2e-4))
_ONE, _TWO, _FIVE, _NANO = map(_constant, (1.0, 2.0, 5.0, 1e-9))


def wrap_angle(a):
    """Angle(s) wrapped to (-pi, pi]. A Python float comes back as one, by the math of floats
    (Python's % on floats is numpy's mod, so the value is the same): the controllers wrap one
    angle a period."""
    if isinstance(a, float):
        return math.pi - (math.pi - a) % (2 * math.pi)
    return _PI - np.mod(_PI - np.asarray(a, float), _TWO_PI)


# The initial guess's three linear conditions, each divided by S, S², S³ to balance them:
# kappa(S) - k0; theta(S) - theta0 - k0 S; int (theta - phi) - psi0 S - k0 S²/2, in the scaled
# unknowns (a S, b S², c S³). The matrix does not depend on the problem, so it is inverted once.
_GUESS_INVERSE = np.linalg.inv(np.array([[1, 1, 1], [1 / 2, 1 / 3, 1 / 4], [1 / 6, 1 / 12, 1 / 20]]))


def initial_guess(start: np.ndarray, goal: np.ndarray):
    """Nagy-Kelly length S0 = d (dtheta²/5 + 1) + 2|dtheta|/5, then (a, b, c) from three linear
    conditions at S0: the heading and curvature conditions exactly, and zero lateral offset from
    the chord in the small-angle approximation, int_0^S0 (theta(s) - phi) ds = 0 with phi the
    chord direction. Returns (coeffs (B, 4), S (B,))."""
    delta = goal - start
    dx, dy = delta[:, 0], delta[:, 1]
    d = np.hypot(dx, dy)
    dtheta = wrap_angle(delta[:, 2])
    S = d * (dtheta**2 / _FIVE + _ONE) + _TWO * np.abs(dtheta) / _FIVE
    k0 = start[:, 3]
    psi0 = wrap_angle(start[:, 2] - np.arctan2(dy, dx))  # start heading relative to the chord
    rhs = np.empty((len(S), 3))
    rhs[:, 0] = delta[:, 3]  # kT - k0
    rhs[:, 1] = dtheta / S - k0
    rhs[:, 2] = -psi0 / S - k0 / _TWO
    coeffs = np.empty((len(S), 4))
    coeffs[:, 0] = k0
    coeffs[:, 1:] = np.dot(rhs, _GUESS_INVERSE.T) / S[:, None] ** _GUESS_POWERS
    return coeffs, S


_GUESS_POWERS = np.arange(1.0, 4.0)  # (a S, b S², c S³) -> (a, b, c)


def _residual(start, goal, coeffs, S):
    end, J = end_state_and_jacobian(start, coeffs, S)
    r = end - goal
    dtheta = r[:, 2]  # wrapped to (-pi, pi] in place, as wrap_angle does
    np.subtract(_PI, dtheta, out=dtheta)
    np.mod(dtheta, _TWO_PI, out=dtheta)
    np.subtract(_PI, dtheta, out=dtheta)
    return r, J


def _merit(r):
    """The squared end-point residual as it is (mm, rad, 1/mm): the position error dominates it.
    Weighting heading and curvature by the chord L and L² made Armijo's test refuse full Newton
    steps that cut the position error 40-fold (such a step leaves heading and curvature errors of
    about its square), so a typical solve took one more evaluation and wide turns stalled."""
    return np.add.reduce(r * r, axis=1)


_TOL = np.array([[TOL_MM, TOL_MM, TOL_RAD, TOL_KAPPA]])


def _converged(r):
    return np.logical_and.reduce(np.abs(r) <= _TOL, axis=1)


_COL_POWERS = np.array([-1.0, -2.0, -3.0, 0.0])


def _newton_step(J, r, S):
    """dp solving J dp = -r, with columns scaled by S^-k (S^-1, S^-2, S^-3, 1) for conditioning."""
    col = S[:, None] ** _COL_POWERS
    J_scaled = J * col[:, None, :]
    try:
        dq = np.linalg.solve(J_scaled, r[..., None])
    except np.linalg.LinAlgError:
        dq = np.linalg.pinv(J_scaled) @ r[..., None]
    return -(dq[..., 0] * col)


def solve_cubic_batch(starts, goals, gain: float | None = None, max_iter: int = MAX_ITER) -> list[SpiralResult]:
    """Solve B cubic spirals at once. starts, goals: (B, 4) postures (x, y, theta, kappa).

    Never raises for a goal it cannot reach: each result says success=False and why. With `gain`
    (the paper's mu), steps are p <- p + gain dp without line search.
    """
    return solve_cubic_arrays(starts, goals, gain, max_iter).results()


CHUNK_ROWS = 256  # a batch's arrays stay in cache below ~256 rows: 3721 rows solve 9x faster in chunks


def solve_cubic_arrays(starts, goals, gain: float | None = None, max_iter: int = MAX_ITER) -> SpiralBatch:
    """The solve of `solve_cubic_batch`, its outcome as one SpiralBatch of arrays (solved
    CHUNK_ROWS problems at a time; each row's result does not depend on the others)."""
    starts = np.array(starts, float, ndmin=2)  # copies: _screen edits them
    goals = np.array(goals, float, ndmin=2)
    if len(starts) > CHUNK_ROWS:
        parts = [_solve_chunk(starts[i : i + CHUNK_ROWS], goals[i : i + CHUNK_ROWS], gain, max_iter)
                 for i in range(0, len(starts), CHUNK_ROWS)]
        return SpiralBatch(*(np.concatenate([getattr(b, f.name) for b in parts])
                             for f in fields(SpiralBatch)))
    return _solve_chunk(starts, goals, gain, max_iter)


def _solve_chunk(starts, goals, gain, max_iter) -> SpiralBatch:
    status, chord = _screen(starts, goals)
    state = _NewtonState(*initial_guess(starts, goals), starts, goals)
    max_S = MAX_LENGTH_FACTOR * chord
    nit = np.zeros(len(starts), int)
    active = status == -1  # still iterating
    screened = ~active
    any_stalled = False
    dp = np.zeros(state.p.shape)  # [0, da, db, dc, dS]: kappa0 stays
    for _ in range(max_iter):
        done = active & _converged(state.r)
        if np.count_nonzero(done):  # count_nonzero: cheaper than .any() on a few elements
            status[done] = CONVERGED
            active &= ~done
        n_active = np.count_nonzero(active)
        if not n_active:
            break
        dp[:, 1:] = _newton_step(state.J, state.r, state.S)
        if n_active < len(active):
            dp *= active[:, None]  # finished problems stay put
        stalled = state.line_search(dp, active, gain)
        nit += active
        if np.count_nonzero(stalled):
            status[stalled] = STALLED
            active &= ~stalled
            any_stalled = True
        diverged = active & (state.S > max_S)
        if np.count_nonzero(diverged):
            status[diverged] = DIVERGED
            active &= ~diverged
    else:
        status[active & _converged(state.r)] = CONVERGED
        status[status == -1] = MAX_ITERATIONS
    if any_stalled:  # a stall at a point that already meets the tolerance is convergence, not failure
        status[(status == STALLED) & _converged(state.r)] = CONVERGED
    residual = state.r  # the state's own array, no longer needed by it
    if np.count_nonzero(screened):
        residual[screened] = np.inf
    return SpiralBatch(status, nit, residual, state.starts[:, :3], state.p[:, :4], state.p[:, 4])


class _NewtonState:
    """The batch's current iterate p = [coeffs, S] (B, 5), with its residual r, Jacobian J and
    merit phi."""

    def __init__(self, coeffs, S, starts, goals):
        self.starts, self.goals = starts, goals
        self.p = np.empty((len(S), 5))
        self.p[:, :4] = coeffs
        self.p[:, 4] = S
        self.r, self.J = _residual(starts, goals, coeffs, S)
        self.phi = _merit(self.r)

    @property
    def S(self):
        return self.p[:, 4]

    def line_search(self, dp, active, gain):
        """Move active problems by mu dp: backtracking from mu = 1 with Armijo's test on the
        merit, or the fixed paper gain. Returns the mask of active problems no step improved.
        dp (zero for inactive problems) is scaled in place to the step being tried, mu dp."""
        pending = active.copy()
        if gain is not None:
            dp *= gain
        min_S = _QUARTER * self.S
        armijo = _ARMIJO * self.phi  # accept phi_try <= phi - 2e-4 mu phi
        threshold = self.phi - armijo  # mu = 1; the rows still pending share mu as it halves
        mu = 1.0
        for _ in range(1 if gain is not None else 30):
            p_try = self.p + dp
            S_try = p_try[:, 4]
            positive = S_try > min_S
            np.maximum(S_try, min_S, out=S_try)  # a row that was not positive is not taken anyway
            r_try, J_try = _residual(self.starts, self.goals, p_try[:, :4], S_try)
            phi_try = _merit(r_try)
            accept = pending & positive
            if gain is None:  # the test also refuses a NaN or infinite phi_try
                accept &= phi_try <= threshold
            else:
                accept &= np.isfinite(phi_try)
            self._take(accept, p_try, r_try, J_try, phi_try)
            pending &= ~accept
            if not np.count_nonzero(pending):
                break
            mu *= 0.5
            threshold = self.phi - armijo * mu
            dp *= (_HALF * pending)[:, None]  # = mu dp_newton: halved where pending, else 0
        return pending

    def _take(self, rows, p, r, J, phi):
        n = np.count_nonzero(rows)
        if n == len(rows):
            self.p, self.r, self.J, self.phi = p, r, J, phi
        elif n:
            np.copyto(self.p, p, where=rows[:, None])
            np.copyto(self.r, r, where=rows[:, None])
            np.copyto(self.J, J, where=rows[:, None, None])
            np.copyto(self.phi, phi, where=rows)


def _screen(starts, goals):
    """Status -1 (to solve), NOT_FINITE or COINCIDENT per problem, and the chord lengths [mm].
    Screened-out problems are replaced in place by a harmless one so the batch stays finite."""
    status = np.empty(len(starts), int)
    status.fill(-1)
    finite = np.logical_and.reduce(np.isfinite(starts) & np.isfinite(goals), axis=1)
    chord = np.hypot(goals[:, 0] - starts[:, 0], goals[:, 1] - starts[:, 1])
    scale = np.maximum.reduce(np.abs(starts[:, :2]), axis=1)  # NaN where not finite
    coincident = chord <= _NANO * np.maximum(_ONE, scale)
    coincident &= finite
    if np.count_nonzero(coincident) or np.count_nonzero(finite) < len(finite):
        status[~finite] = NOT_FINITE
        status[coincident] = COINCIDENT
        bad = status != -1
        starts[bad] = [0.0, 0.0, 0.0, 0.0]
        goals[bad] = [1.0, 0.0, 0.0, 0.0]
        chord[bad] = 1.0
    return status, chord


def solve_cubic(start, goal, gain: float | None = None, max_iter: int = MAX_ITER) -> SpiralResult:
    """Solve one cubic spiral from `start` to `goal`, each (x, y, theta, kappa) in mm, rad, 1/mm."""
    return solve_cubic_arrays(start, goal, gain, max_iter).results()[0]  # it takes (4,) as (1, 4)

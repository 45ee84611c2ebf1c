"""3-D paths whose two curvatures are polynomials in arc length (issue 11's path model).

The centreline p(s) carries a rotation-minimising frame R(s) = [T N1 N2] (columns):

    dp/ds = T,   dT/ds = kappa1 N1 + kappa2 N2,   dN1/ds = -kappa1 T,   dN2/ds = -kappa2 T,

that is R' = R hat(w) with the body angular rate w = (0, -kappa2, kappa1): the probe does not
twist axially, so R is its body frame. kappa1(s), kappa2(s) are polynomials in s (power basis,
coefficients in ascending powers, coeffs[i] in 1/mm^(i+1)); |kappa| = sqrt(kappa1² + kappa2²),
|dkappa/ds| = |(kappa1', kappa2')|. At s = 0, p = p0 and R = R0. With kappa2 = 0 the path stays
in the plane through p0 spanned by (T0, N1) and is the 2-D path of `planner.curvature_path`
with kappa = kappa1.

Frames and units: p, T, N1, N2 in the world frame of `planner.frame3d` (mm, RAS); s and S in mm.

Integration: the pose g = (R, p) in SE(3) obeys g' = g xi(s) with the twist xi = (v = e1, w(s));
each step of h <= STEP_MM is a 6th-order Magnus step with 3 Gauss-Legendre nodes,
g <- g exp(Omega) (exact for constant curvature; ~1e-13 mm at the end of a 150 mm path with
|kappa| <= 0.02 /mm), the steps composed by a parallel prefix product. Frames are products of
exact rotations, orthonormal to round-off.

Perturbations (used for every Jacobian here), for a change delta w(s) of the rate:

    delta R(s) = hat(phi(s)) R(s),      phi(s) = int_0^s R(sigma) delta w(sigma) dsigma
    delta p(s) = int_0^s (R(sigma) delta w(sigma)) x (p(s) - p(sigma)) dsigma

with R delta w = N2 sigma^i for c1_i and -N1 sigma^i for c2_i, integrated by the end-corrected
(Hermite) trapezoid rule on the integration grid, its derivative terms from the frame equations
(Jacobians match central differences to ~1e-9 relative). The length S adds d p(S)/dS = T(S) and
d phi(S)/dS = R(S) w(S).

The parameter vector of every Jacobian is z = [c1_1 .. c1_n, c2_1 .. c2_n, S] (c1_0, c2_0, the
start curvature, are held fixed).

Batched functions take B paths with coefficients padded to one order (pad_coeffs) and a leading
batch axis B.
"""

from dataclasses import dataclass

import numpy as np

from planner.curvature_path import max_abs_on_batch, polyval_rows
from planner.errors import InputError

STEP_MM = 1.0  # integration step bound [mm]: a 150 mm path with |kappa| <= 0.02 /mm ends within 1e-13 mm of DOP853's
ORTHONORMAL_TOL = 1e-9  # |R0^T R0 - I| and |det R0 - 1| a start frame may have
_MAGNUS_NODES = 0.5 + np.array([-1.0, 0.0, 1.0]) * np.sqrt(15.0) / 10  # Gauss-Legendre on [0, 1]


# ---------------------------------------------------------------------------------------------
# Frames and input checks


def hat(v) -> np.ndarray:
    """The skew matrix hat(v) (..., 3, 3) with hat(v) x = v x x."""
    v = np.asarray(v, float)
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def frame_from_tangent(T) -> np.ndarray:
    """Frames R = [T N1 N2] (..., 3, 3) for unit tangents T (..., 3), world frame: N1 is the world
    axis least aligned with T made orthogonal to T (the first such axis on a tie), N2 = T x N1.
    Callers check T first (check_direction)."""
    T = np.asarray(T, float)
    axis = np.argmin(np.abs(T), axis=-1)
    e = np.zeros(T.shape)
    np.put_along_axis(e, axis[..., None], 1.0, axis=-1)
    N1 = e - np.sum(e * T, axis=-1, keepdims=True) * T
    N1 /= np.linalg.norm(N1, axis=-1, keepdims=True)
    return np.stack([T, N1, cross(T, N1)], axis=-1)


def check_points(p, what: str) -> np.ndarray:
    """p as a float array (..., 3) [mm]; InputError for another shape or a non-finite value."""
    p = np.asarray(p, float)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise InputError(f"{what} must be 3-D point(s) (x, y, z) in mm, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{what} has a NaN or infinite coordinate")
    return p


def check_direction(t, what: str) -> np.ndarray:
    """Unit vector(s) (..., 3) along t; InputError for a non-finite or zero-length vector."""
    t = check_points(t, what)
    scale = np.abs(t).max(axis=-1, keepdims=True)
    if not np.all(scale > 0):
        raise InputError(f"{what} is a zero-length vector: it has no direction")
    t = t / scale  # so that |t| neither overflows (1e308) nor underflows (1e-300)
    return t / np.linalg.norm(t, axis=-1, keepdims=True)


def check_frame(R, what: str = "start frame R0") -> np.ndarray:
    """R as a float array (..., 3, 3); InputError unless finite, orthonormal and right-handed to
    ORTHONORMAL_TOL (columns T, N1, N2 in the world frame)."""
    R = np.asarray(R, float)
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise InputError(f"{what} must be a 3x3 rotation matrix [T N1 N2], got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise InputError(f"{what} has a NaN or infinite entry")
    if np.abs(R).max() > 1 + ORTHONORMAL_TOL:  # no rotation has one (and 1e300 would overflow R^T R)
        raise InputError(f"{what} must be orthonormal and right-handed; it has an entry {np.abs(R).max():g} beyond +-1")
    gram_error = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
    if not np.all(gram_error <= ORTHONORMAL_TOL) or not np.all(np.abs(np.linalg.det(R) - 1) <= ORTHONORMAL_TOL):
        raise InputError(f"{what} must be orthonormal and right-handed (R^T R = I, det R = 1 to "
                         f"{ORTHONORMAL_TOL:g}); worst |R^T R - I| is {np.max(gram_error):.2g}")
    return R


def check_curvature(kappa, what: str) -> np.ndarray:
    """(kappa1, kappa2) pairs (..., 2) [1/mm]; InputError for another shape or non-finite values."""
    kappa = np.asarray(kappa, float)
    if kappa.ndim < 1 or kappa.shape[-1] != 2:
        raise InputError(f"{what} must be (kappa1, kappa2) in 1/mm, got shape {kappa.shape}")
    if not np.all(np.isfinite(kappa)):
        raise InputError(f"{what} has a NaN or infinite value")
    return kappa


def pad_coeffs(coeffs1, coeffs2):
    """Both coefficient arrays (B, m1), (B, m2), or lists of B rows of any lengths, as float
    (B, n+1) of the largest width, zero-padded (higher powers with coefficient 0)."""
    c1, c2 = _rows(coeffs1), _rows(coeffs2)
    n1 = max(c1.shape[1], c2.shape[1])
    pad = lambda c: np.pad(c, ((0, 0), (0, n1 - c.shape[1])))
    return pad(c1), pad(c2)


def _rows(coeffs) -> np.ndarray:
    if isinstance(coeffs, np.ndarray) or not len(coeffs) or np.ndim(coeffs[0]) == 0:
        return np.atleast_2d(np.asarray(coeffs, float))
    width = max(len(c) for c in coeffs)
    return np.array([np.pad(np.asarray(c, float), (0, width - len(c))) for c in coeffs])


# ---------------------------------------------------------------------------------------------
# Integration


def _rates(coeffs1, coeffs2, s):
    """Body rates w = (0, -kappa2, kappa1) (..., 3) at s (B, ...) [mm]."""
    w = np.zeros(np.shape(s) + (3,))
    w[..., 1] = -polyval_rows(coeffs2, s)
    w[..., 2] = polyval_rows(coeffs1, s)
    return w


def cross(a, b) -> np.ndarray:
    """a x b over the last axis (broadcast); numpy.cross's axis handling costs more than the
    products for the small arrays here."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _cross3(a, b):
    """a x b for vectors given as component tuples (ax, ay, az) of equal-shape arrays."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _exp_coefficients(th2):
    """sin(th)/th, (1 - cos th)/th², (th - sin th)/th³ of th²: their series to th^8 below
    th = 0.1 (truncation < 3e-18, so a step's rotation is orthonormal to round-off), else exact."""
    series = (1 - th2 / 6 * (1 - th2 / 20 * (1 - th2 / 42 * (1 - th2 / 72))),
              0.5 - th2 / 24 * (1 - th2 / 30 * (1 - th2 / 56 * (1 - th2 / 90))),
              1 / 6 - th2 / 120 * (1 - th2 / 42 * (1 - th2 / 72 * (1 - th2 / 110))))
    small = th2 < 1e-2
    if small.all():
        return series
    th = np.sqrt(np.where(small, 1.0, th2))
    sin, cos = np.sin(th), np.cos(th)
    exact = (sin / th, (1 - cos) / th**2, (th - sin) / th**3)
    return tuple(np.where(small, s, e) for s, e in zip(series, exact))


def _se3_exp(rho, u):
    """exp of the twists (u, rho) (component tuples of (B, K) arrays) as 4x4 homogeneous
    transforms (B, K, 4, 4): R = I + a W + b W², t = (I + b W + c W²) u with W = hat(rho),
    W² = rho rho^T - th² I. Built entry by entry in a (4, 4, B, K) array and transposed once:
    writing strided entries costs several times more."""
    th2 = rho[0] * rho[0] + rho[1] * rho[1] + rho[2] * rho[2]
    a, b, c = _exp_coefficients(th2)
    out = np.empty((4, 4) + th2.shape)
    diag = 1 - b * th2
    for i in range(3):
        np.multiply(b * rho[i], rho[i], out=out[i, i])
        out[i, i] += diag
    for i, j, k in ((0, 1, 2), (0, 2, 1), (1, 2, 0)):
        sign = 1.0 if (j - i) % 3 == 1 else -1.0  # hat(rho)[i, j] = -sign rho_k
        b_rr = b * rho[i] * rho[j]
        a_r = a * rho[k]
        out[i, j] = b_rr - sign * a_r
        out[j, i] = b_rr + sign * a_r
    rho_u = _cross3(rho, u)
    c_dot = c * (rho[0] * u[0] + rho[1] * u[1] + rho[2] * u[2])
    damp = 1 - c * th2
    for i in range(3):
        out[i, 3] = damp * u[i] + b * rho_u[i] + c_dot * rho[i]
    out[3, :3] = 0.0
    out[3, 3] = 1.0
    return np.ascontiguousarray(out.transpose(2, 3, 0, 1))


def _magnus_steps(coeffs1, coeffs2, s_start, h):
    """Transforms (B, K, 4, 4) of the steps [s_start, s_start + h] ((B, K) arrays, mm), each the
    6th-order Magnus step with 3 Gauss-Legendre nodes (Blanes, Casas, Oteo, Ros 2009, eq. 253):
    exact when kappa1, kappa2 are constant over it.

    That formula is for Y' = A Y; g' = g X is its inverse, (g^-1)' = -X g^-1, so the step is
    exp(-Omega[A = -X]) with the twists X_i = (e1, w_i), w_i = (0, -kappa2, kappa1) at node i.
    Written out in components, since v = -e1 and the w_i have no x part:
        a1 = (V, W) = h A_2,  a2 = (0, b),  a3 = (0, c)   (b, c in the y-z plane)
        C1 = [a1, a2],  C2 = -[a1, 2 a3 + C1] / 60,
        Omega = a1 + a3 / 12 + [-20 a1 - a3 + C1, a2 + C2] / 240."""
    s = s_start[:, None] + h[:, None] * _MAGNUS_NODES[:, None]  # (B, 3, K)
    k1, k2 = polyval_rows(coeffs1, s), polyval_rows(coeffs2, s)
    rh, qh = (np.sqrt(15.0) / 3) * h, (10.0 / 3) * h
    Wy, Wz = h * k2[:, 1], -h * k1[:, 1]  # A_i's rotation part is -w_i = (0, kappa2, -kappa1)
    by, bz = rh * (k2[:, 2] - k2[:, 0]), -rh * (k1[:, 2] - k1[:, 0])
    cy, cz = qh * (k2[:, 2] - 2 * k2[:, 1] + k2[:, 0]), -qh * (k1[:, 2] - 2 * k1[:, 1] + k1[:, 0])
    m = Wy * bz - Wz * by  # W x b = (m, 0, 0)
    # C2 = -[a1, D] / 60 with D = ((0, h bz, -h by), (m, 2 cy, 2 cz))
    C2v = (h * (Wy * by + Wz * bz) / 60, -h * cz / 30, h * cy / 30)
    C2w = ((Wz * cy - Wy * cz) / 30, -Wz * m / 60, Wy * m / 60)
    Xv = (20 * h, h * bz, -h * by)
    Xw = (m, -20 * Wy - cy, -20 * Wz - cz)
    Yw = (C2w[0], by + C2w[1], bz + C2w[2])
    XY_w = _cross3(Xw, Yw)
    XY_v = [p - q for p, q in zip(_cross3(Xw, C2v), _cross3(Yw, Xv))]
    # the step exp(-Omega): rotation vector -Omega_w, translation -Omega_v
    rho = (-XY_w[0] / 240, -(Wy + cy / 12 + XY_w[1] / 240), -(Wz + cz / 12 + XY_w[2] / 240))
    u = (h - XY_v[0] / 240, -XY_v[1] / 240, -XY_v[2] / 240)
    return _se3_exp(rho, u)


def _prefix_products(E):
    """Inclusive prefix products E_1, E_1 E_2, ... along axis 1 of (B, K, 4, 4). Few paths: the
    Hillis-Steele scan (log2 K batched products); many: blocks of ~sqrt K scanned in turn, about
    2 products per step (the scan's K log2 K products would dominate the solve)."""
    B, K = E.shape[:2]
    if B * K <= 2048:
        P = E.copy()
        d = 1
        while d < K:
            P[:, d:] = P[:, :-d] @ P[:, d:]  # the right side is read before the write
            d *= 2
        return P
    size = int(np.ceil(np.sqrt(K)))
    blocks = -(-K // size)
    P = np.empty((B, blocks * size, 4, 4))
    P[:, :K] = E
    P[:, K:] = np.eye(4)
    P = P.reshape(B, blocks, size, 4, 4)
    for t in range(1, size):
        P[:, :, t] = P[:, :, t - 1] @ P[:, :, t]
    for k in range(1, blocks):  # carry each block's start
        P[:, k] = P[:, k - 1, -1:] @ P[:, k]
    return P.reshape(B, blocks * size, 4, 4)[:, :K]


def _start_transform(p0, R0):
    G0 = np.zeros((len(p0), 4, 4))
    G0[:, :3, :3] = R0
    G0[:, :3, 3] = p0
    G0[:, 3, 3] = 1.0
    return G0


def _poses_on_grid(p0, R0, coeffs1, coeffs2, grid):
    """World poses (B, K+1, 4, 4) at grid (B, K+1) [mm], grid[:, 0] = 0, steps <= STEP_MM."""
    E = _magnus_steps(coeffs1, coeffs2, grid[:, :-1], np.diff(grid, axis=1))
    G = np.empty((len(grid), grid.shape[1], 4, 4))
    G[:, 0] = _start_transform(p0, R0)
    G[:, 1:] = G[:, :1] @ _prefix_products(E)
    return G


def _refined_grid(s):
    """The grid [0, s_1 .. s_K] (B, K) refined into m equal sub-steps per interval so that every
    step is at most STEP_MM (m the same for the batch). Returns (grid (B, mK+1), m)."""
    knots = np.concatenate([np.zeros((len(s), 1)), s], axis=1)
    gaps = np.diff(knots, axis=1)
    m = max(1, int(np.ceil(gaps.max(initial=0.0) / STEP_MM)))
    frac = np.arange(m) / m
    grid = np.empty((len(s), gaps.shape[1] * m + 1))
    grid[:, :-1] = (knots[:, :-1, None] + gaps[..., None] * frac).reshape(len(s), -1)
    grid[:, -1] = knots[:, -1]
    return grid, m


def sample_poses_batch(p0, R0, coeffs1, coeffs2, s):
    """Poses of B paths at arc lengths s (B, K) [mm], each row non-decreasing from >= 0.

    p0 (B, 3) [mm], R0 (B, 3, 3) start frames, coeffs1, coeffs2 (B, n+1) padded. Returns
    p (B, K, 3) [mm] and R (B, K, 3, 3) = [T N1 N2], world frame.
    """
    s = np.asarray(s, float)
    grid, m = _refined_grid(s)
    G = _poses_on_grid(p0, R0, coeffs1, coeffs2, grid)[:, m::m]
    return G[..., :3, 3], G[..., :3, :3]


def sample_batch_3d(p0, R0, coeffs1, coeffs2, length, ds: float):
    """Samples of B paths at spacing at most `ds` [mm] each, the 3-D sample_batch of
    planner.curvature_path: path b has n_b = ceil(S_b / ds) equal intervals, rows padded to the
    longest by repeating the end point. Returns s (B, N+1) [mm], p (B, N+1, 3) [mm] and
    R (B, N+1, 3, 3), world frame."""
    length = np.asarray(length, float)
    n = np.maximum(1, np.ceil(length / ds)).astype(int)
    j = np.arange(n.max() + 1)
    s = length[:, None] * np.minimum(j[None, :] / n[:, None], 1.0)
    p, R = sample_poses_batch(p0, R0, coeffs1, coeffs2, s)
    return s, p, R


def sample_paths_3d(paths, ds: float):
    """sample_batch_3d of CurvaturePath3D objects of any orders (padded to one): (s, p, R) as there."""
    c1, c2 = pad_coeffs([p.coeffs1 for p in paths], [p.coeffs2 for p in paths])
    return sample_batch_3d(np.array([p.p0 for p in paths]), np.array([p.R0 for p in paths]), c1, c2,
                           np.array([p.length for p in paths]), ds)


def _uniform_grid(length, steps):
    return length[:, None] * (np.arange(steps + 1) / steps)


def _steps_for(length, multiple: int = 1) -> int:
    """A step count, a multiple of `multiple`, giving steps <= STEP_MM on the longest path."""
    per = max(1, int(np.ceil(np.max(length) / (multiple * STEP_MM))))
    return per * multiple


# ---------------------------------------------------------------------------------------------
# Jacobians


def _integrands(p0, coeffs1, coeffs2, s, G):
    """The perturbation integrands at arc lengths s (B, P) with poses G (B, P, 4, 4), for the 2n
    coefficients c1_1..c1_n, c2_1..c2_n: f = R delta w (sigma^i N2, then -sigma^i N1) and
    g = f x (p - p0), each (B, P, 2n, 3), and their derivatives in s from the frame equations:
    (sigma^i N2)' = i sigma^(i-1) N2 - sigma^i kappa2 T, (sigma^i N1)' = i sigma^(i-1) N1 - sigma^i kappa1 T,
    g' = f' x (p - p0) + f x T."""
    n = coeffs1.shape[1] - 1
    T, N1, N2 = G[..., None, :3, 0], G[..., None, :3, 1], G[..., None, :3, 2]  # (B, P, 1, 3)
    d = G[..., None, :3, 3] - p0[:, None, None, :]
    i = np.arange(1, n + 1)
    pw = (s[..., None] ** i)[..., None]  # (B, P, n, 1)
    dpw = (i * s[..., None] ** (i - 1))[..., None]
    k1 = polyval_rows(coeffs1, s)[..., None, None]
    k2 = polyval_rows(coeffs2, s)[..., None, None]
    f = np.concatenate([pw * N2, -pw * N1], axis=2)
    df = np.concatenate([dpw * N2 - (pw * k2) * T, (pw * k1) * T - dpw * N1], axis=2)
    return f, df, cross(f, d), cross(df, d) + cross(f, T)


def _perturbation_integrals(p0, coeffs1, coeffs2, grid, G, every: int | None = None):
    """A = int_0^s R delta w dsigma and C = int_0^s (R delta w) x (p - p0) dsigma for the 2n
    coefficients, each (B, P, 2n, 3): at s = S only (every=None, P = 1), or at every `every`-th
    point of the uniform grid (B, K+1) from s = 0. The end-corrected trapezoid rule
    h/2 (f_a + f_b) + h²/12 (f'_a - f'_b) per step (exact for cubics, error h^5 f^(4) / 720):
    on a uniform grid the derivative terms telescope to h²/12 (f'(0) - f'(s))."""
    h = (grid[:, 1] - grid[:, 0])[:, None, None, None]
    N1, N2 = G[..., :3, 1], G[..., :3, 2]
    d = G[..., :3, 3] - p0[:, None, :]
    n = coeffs1.shape[1] - 1
    pw = grid[..., None] ** np.arange(1, n + 1)  # (B, K+1, n)
    basis = np.stack([N2, -N1, cross(N2, d), -cross(N1, d)], axis=2)  # (B, K+1, 4, 3)
    if every is None:
        trap = np.full(grid.shape, 1.0)
        trap[:, [0, -1]] = 0.5
        B = len(grid)
        sums = np.matmul((trap[..., None] * pw).transpose(0, 2, 1), basis.reshape(B, -1, 12))  # (B, n, 12)
        sums = sums.reshape(B, n, 4, 3).transpose(0, 2, 1, 3)[:, None]  # (B, 1, 4, n, 3)
        at = [-1]
    else:
        terms = pw[..., None, :, None] * basis[..., None, :]  # (B, K+1, 4, n, 3)
        steps = 0.5 * (terms[:, :-1] + terms[:, 1:])
        sums = np.concatenate([np.zeros_like(terms[:, :1]), np.cumsum(steps, axis=1)], axis=1)[:, ::every]
        at = slice(None, None, every)
    sums = sums * h[..., None]
    A = np.concatenate([sums[:, :, 0], sums[:, :, 1]], axis=2)  # (B, P, 2n, 3)
    C = np.concatenate([sums[:, :, 2], sums[:, :, 3]], axis=2)
    points = np.r_[0, np.arange(grid.shape[1])[at]]  # s = 0, then where the integrals are wanted
    _, df, _, dg = _integrands(p0, coeffs1, coeffs2, grid[:, points], G[:, points])
    hh = h * h / 12
    return A + hh * (df[:, :1] - df[:, 1:]), C + hh * (dg[:, :1] - dg[:, 1:])


@dataclass(frozen=True)
class EndState3D:
    """End poses of B paths and their derivatives with respect to z = [c1_1..c1_n, c2_1..c2_n, S].

    p (B, 3) [mm] and R (B, 3, 3) = [T N1 N2] at s = S, world frame; dp_dz (B, 3, 2n+1); dphi_dz
    (B, 3, 2n+1), the world rotation vector of the end frame: delta R(S) = hat(dphi_dz dz) R(S);
    kappa (B, 2) = (kappa1, kappa2)(S) [1/mm] and dkappa_dz (B, 2, 2n+1).
    """

    p: np.ndarray
    R: np.ndarray
    dp_dz: np.ndarray
    dphi_dz: np.ndarray
    kappa: np.ndarray
    dkappa_dz: np.ndarray


def end_state_and_jacobian_3d(p0, R0, coeffs1, coeffs2, length) -> EndState3D:
    """End state of B paths and its Jacobian w.r.t. z (see EndState3D).

    p0 (B, 3) [mm], R0 (B, 3, 3) start frames (world), coeffs1, coeffs2 (B, n+1) padded power
    bases of kappa1, kappa2 [1/mm^(i+1)], length (B,) S [mm]. All rows share the step count
    N = ceil(max S / STEP_MM), so a row's value differs from its solo value by no more than the
    integration error (~1e-12 mm).
    """
    length = np.asarray(length, float)
    grid = _uniform_grid(length, _steps_for(length))
    G = _poses_on_grid(p0, R0, coeffs1, coeffs2, grid)
    A, C = _perturbation_integrals(p0, coeffs1, coeffs2, grid, G)
    return _end_state(p0, coeffs1, coeffs2, length, G[:, -1], A[:, 0], C[:, 0])


def _end_state(p0, coeffs1, coeffs2, length, G_end, A, C) -> EndState3D:
    """The EndState3D of end poses G_end (B, 4, 4) and the perturbation integrals to S, A and C (B, 2n, 3)."""
    n = coeffs1.shape[1] - 1
    p, R = G_end[:, :3, 3], G_end[:, :3, :3]
    B = len(length)
    dphi = np.empty((B, 3, 2 * n + 1))
    dp = np.empty((B, 3, 2 * n + 1))
    dphi[:, :, :-1] = A.transpose(0, 2, 1)
    dp[:, :, :-1] = (cross(A, (p - p0)[:, None, :]) - C).transpose(0, 2, 1)
    w_end = _rates(coeffs1, coeffs2, length[:, None])[:, 0]
    dphi[:, :, -1] = np.einsum("bij,bj->bi", R, w_end)
    dp[:, :, -1] = R[:, :, 0]
    kappa, dkappa = _end_curvature_and_jacobian(coeffs1, coeffs2, length)
    return EndState3D(p, R, dp, dphi, kappa, dkappa)


def _end_curvature_and_jacobian(coeffs1, coeffs2, length):
    n = coeffs1.shape[1] - 1
    S = length[:, None]
    kappa = np.stack([polyval_rows(coeffs1, S)[:, 0], polyval_rows(coeffs2, S)[:, 0]], axis=1)
    S_pow = S ** np.arange(1, n + 1)
    J = np.zeros((len(length), 2, 2 * n + 1))
    J[:, 0, :n] = S_pow
    J[:, 1, n : 2 * n] = S_pow
    k = np.arange(1, n + 1)
    J[:, 0, -1] = polyval_rows(coeffs1[:, 1:] * k, S)[:, 0]
    J[:, 1, -1] = polyval_rows(coeffs2[:, 1:] * k, S)[:, 0]
    return kappa, J


def positions_and_jacobian(p0, R0, coeffs1, coeffs2, length, M: int, with_end: bool = False):
    """Positions at s_j = S j / M (j = 0 .. M) and their Jacobian, for the penetration optimiser.

    p0 (B, 3) [mm], R0 (B, 3, 3), coeffs1, coeffs2 (B, n+1) padded, length (B,) S [mm]. Returns
    p (B, M+1, 3) [mm, world] and dp_dz (B, M+1, 3, 2n+1) with z = [c1_1..c1_n, c2_1..c2_n, S]
    (the S column includes the move of s_j = S j / M). Each interval is integrated in
    ceil(max S / (M STEP_MM)) equal steps. With `with_end`, the EndState3D from the same
    integration is returned third (what end_state_and_jacobian_3d gives, to integration error).
    """
    length = np.asarray(length, float)
    n = coeffs1.shape[1] - 1
    N = _steps_for(length, M)
    q = N // M
    grid = _uniform_grid(length, N)
    G = _poses_on_grid(p0, R0, coeffs1, coeffs2, grid)
    A, C = _perturbation_integrals(p0, coeffs1, coeffs2, grid, G, every=q)  # (B, M+1, 2n, 3)
    B = len(length)
    Gj = G[:, ::q]
    p = Gj[..., :3, 3]
    J = np.empty((B, M + 1, 3, 2 * n + 1))
    J[..., :-1] = (cross(A, (p - p0[:, None])[:, :, None, :]) - C).transpose(0, 1, 3, 2)
    J[..., -1] = Gj[..., :3, 0] * (np.arange(M + 1) / M)[None, :, None]
    if with_end:
        return p, J, _end_state(p0, coeffs1, coeffs2, length, G[:, -1], A[:, -1], C[:, -1])
    return p, J


# ---------------------------------------------------------------------------------------------
# End-point residuals


def goal_basis(goal_T) -> tuple[np.ndarray, np.ndarray]:
    """(g1, g2) (..., 3): unit vectors orthogonal to the unit goal tangents (..., 3) and to each
    other, g1 the world axis least aligned with the goal tangent made orthogonal to it and
    g2 = goal_T x g1 (the N1, N2 of frame_from_tangent(goal_T))."""
    F = frame_from_tangent(goal_T)
    return F[..., 1], F[..., 2]


def residual_and_jacobian_3d(p0, R0, coeffs1, coeffs2, length, goal_p, goal_T, goal_kappa):
    """The 7 end-point residuals of B paths and their Jacobian w.r.t. z.

        r = [p(S) - goal_p (3, mm),  T(S) . g1, T(S) . g2 (2),  kappa1(S), kappa2(S) - goal_kappa (2, 1/mm)]

    with (g1, g2) = goal_basis(goal_T). r = 0 means T(S) = +-goal_T; a solution is one only with
    T(S) . goal_T > 0 (returned as `alignment`, (B,)). Inputs as end_state_and_jacobian_3d plus
    goal_p (B, 3) [mm], goal_T (B, 3) unit, goal_kappa (B, 2) [1/mm], world frame.
    Returns (r (B, 7), J (B, 7, 2n+1), alignment (B,)).
    """
    return end_residuals(end_state_and_jacobian_3d(p0, R0, coeffs1, coeffs2, length), goal_p, goal_T, goal_kappa)


def end_residuals(end: EndState3D, goal_p, goal_T, goal_kappa):
    """residual_and_jacobian_3d's (r, J, alignment) from an EndState3D already computed."""
    g1, g2 = goal_basis(goal_T)
    T = end.R[:, :, 0]
    r = np.empty((len(T), 7))
    r[:, :3] = end.p - goal_p
    r[:, 3] = np.einsum("bi,bi->b", T, g1)
    r[:, 4] = np.einsum("bi,bi->b", T, g2)
    r[:, 5:] = end.kappa - goal_kappa
    J = np.empty((len(T), 7) + end.dp_dz.shape[2:])
    J[:, :3] = end.dp_dz
    dT = cross(end.dphi_dz.transpose(0, 2, 1), T[:, None, :])  # (B, 2n+1, 3): delta T = delta phi x T
    J[:, 3] = np.einsum("bzi,bi->bz", dT, g1)
    J[:, 4] = np.einsum("bzi,bi->bz", dT, g2)
    J[:, 5:] = end.dkappa_dz
    return r, J, np.einsum("bi,bi->b", T, goal_T)


# ---------------------------------------------------------------------------------------------
# Curvature bounds


def _poly_mul_rows(a, b):
    """Row-wise product of power-basis polynomials a (B, m), b (B, k) -> (B, m+k-1)."""
    out = np.zeros((len(a), a.shape[1] + b.shape[1] - 1))
    for i in range(a.shape[1]):
        out[:, i : i + b.shape[1]] += a[:, i : i + 1] * b
    return out


def _polyder_rows(c):
    if c.shape[1] == 1:
        return np.zeros_like(c)
    return c[:, 1:] * np.arange(1, c.shape[1])


def curvature_bounds_3d_batch(coeffs1, coeffs2, length):
    """(max |kappa| (B,), max |dkappa/ds| (B,)) on [0, S] for B paths, exact up to root-finding
    round-off: the maxima of the polynomials kappa1² + kappa2² and kappa1'² + kappa2'² are taken
    over s = 0, s = S and the real roots of their derivatives in [0, S] (by
    planner.curvature_path.max_abs_on_batch: closed form or companion eigenvalues), then square
    rooted. coeffs1, coeffs2 (B, n+1) padded [1/mm^(i+1)], length (B,) S [mm]."""
    c1, c2 = pad_coeffs(coeffs1, coeffs2)
    length = np.asarray(length, float)
    d1, d2 = _polyder_rows(c1), _polyder_rows(c2)
    k_sq = _poly_mul_rows(c1, c1) + _poly_mul_rows(c2, c2)
    dk_sq = _poly_mul_rows(d1, d1) + _poly_mul_rows(d2, d2)
    return np.sqrt(max_abs_on_batch(k_sq, length)), np.sqrt(max_abs_on_batch(dk_sq, length))


# ---------------------------------------------------------------------------------------------
# One path


@dataclass(frozen=True)
class PathSamples3D:
    """Samples along a 3-D path: s (N,) [mm], p (N, 3) [mm], R (N, 3, 3) = [T N1 N2] (world
    frame), kappa1, kappa2 (N,) [1/mm]."""

    s: np.ndarray
    p: np.ndarray
    R: np.ndarray
    kappa1: np.ndarray
    kappa2: np.ndarray

    @property
    def T(self) -> np.ndarray:
        """Unit tangents (N, 3)."""
        return self.R[:, :, 0]


@dataclass(frozen=True, eq=False)
class CurvaturePath3D:
    """One 3-D path from p0 (3,) [mm] with start frame R0 = [T0 N1 N2] (3, 3), world frame;
    curvatures kappa1, kappa2 with power-basis coefficients coeffs1, coeffs2 [1/mm^(i+1)]
    (padded to one order), length S [mm]. Raises InputError for a bad p0, R0 or length."""

    p0: np.ndarray
    R0: np.ndarray
    coeffs1: np.ndarray
    coeffs2: np.ndarray
    length: float

    def __post_init__(self):
        c1, c2 = pad_coeffs(self.coeffs1, self.coeffs2)
        if c1.shape[0] != 1 or not np.all(np.isfinite(c1)) or not np.all(np.isfinite(c2)):
            raise InputError("a 3-D path's coefficients must be two finite 1-D sequences")
        if not (np.isfinite(self.length) and self.length > 0):
            raise InputError(f"a 3-D path's length must be positive and finite, got {self.length}")
        object.__setattr__(self, "p0", check_points(self.p0, "start point p0").reshape(3))
        object.__setattr__(self, "R0", check_frame(self.R0).reshape(3, 3))
        object.__setattr__(self, "coeffs1", c1[0])
        object.__setattr__(self, "coeffs2", c2[0])
        object.__setattr__(self, "length", float(self.length))

    @property
    def order(self) -> int:
        return len(self.coeffs1) - 1

    def _rows(self):
        return self.p0[None], self.R0[None], self.coeffs1[None], self.coeffs2[None], np.array([self.length])

    def kappa(self, s) -> np.ndarray:
        """(kappa1, kappa2) (N, 2) [1/mm] at arc lengths s (N,) [mm]."""
        s = np.atleast_1d(np.asarray(s, float))[None]
        return np.stack([polyval_rows(self.coeffs1[None], s)[0], polyval_rows(self.coeffs2[None], s)[0]], axis=1)

    def end_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(p(S) (3,) [mm], R(S) (3, 3)), world frame."""
        p0, R0, c1, c2, S = self._rows()
        p, R = sample_poses_batch(p0, R0, c1, c2, S[:, None])
        return p[0, 0], R[0, 0]

    def sample(self, ds: float) -> PathSamples3D:
        """Samples at ceil(S / ds) equal intervals (spacing <= ds [mm]), s = 0 and s = S exactly."""
        n = max(1, int(np.ceil(self.length / ds)))
        s = self.length * np.minimum(np.arange(n + 1) / n, 1.0)
        p0, R0, c1, c2, _ = self._rows()
        p, R = sample_poses_batch(p0, R0, c1, c2, s[None])
        k = self.kappa(s)
        return PathSamples3D(s, p[0], R[0], k[:, 0], k[:, 1])

    def curvature_bounds(self) -> tuple[float, float]:
        """(max |kappa|, max |dkappa/ds|) on [0, S], exact up to root-finding round-off
        (curvature_bounds_3d_batch)."""
        max_k, max_dk = curvature_bounds_3d_batch(self.coeffs1[None], self.coeffs2[None], [self.length])
        return float(max_k[0]), float(max_dk[0])

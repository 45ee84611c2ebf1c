"""Paths whose curvature is a polynomial in arc length (paper eq. 1 and 5).

    kappa(s) = sum_i coeffs[i] s^i        (power basis, s in mm, coeffs[i] in 1/mm^(i+1))
    theta(s) = theta0 + sum_i coeffs[i] s^(i+1) / (i+1)       (exact)
    x(s) = x0 + int_0^s cos theta,  y(s) = y0 + int_0^s sin theta   (Gauss-Legendre)

Poses are in the world frame of `planner.frame`: (x, y) mm, theta rad. Batched functions take
arrays with a leading batch axis B.
"""

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

_NODES = 24  # Gauss-Legendre nodes on [0, S]: ~1e-13 mm on the paper's fan, checked against DOP853 in tests
_t, _w = np.polynomial.legendre.leggauss(_NODES)
GL_U = (_t + 1) / 2  # nodes on [0, 1]
GL_W = _w / 2  # weights on [0, 1]


def polyval(coeffs, s):
    """sum_i coeffs[i] s^i by Horner's rule (numpy.polynomial's version is slower for the tiny
    polynomials here)."""
    if isinstance(s, float):  # the controllers evaluate one point at a time
        out = float(coeffs[-1])
        for c in coeffs[-2::-1]:
            out = out * s + c
        return out
    s = np.asarray(s, float)
    out = np.full(s.shape, float(coeffs[-1]))
    for c in coeffs[-2::-1]:
        out = out * s + c
    return out


def polyder(coeffs) -> np.ndarray:
    """Power-basis coefficients of the derivative (one shorter; [0.] for a constant)."""
    coeffs = np.asarray(coeffs, float)
    return coeffs[1:] * np.arange(1, len(coeffs)) if len(coeffs) > 1 else np.zeros(1)


def theta_coeffs(theta0, coeffs):
    """Power-basis coefficients of theta(s): [theta0, c0, c1/2, c2/3, ...] (batched)."""
    coeffs = np.asarray(coeffs, float)
    k = np.arange(1, coeffs.shape[-1] + 1)
    return np.concatenate([np.asarray(theta0, float)[..., None], coeffs / k], axis=-1)


@lru_cache(maxsize=16)
def _tables(n1: int):
    """Constants for n + 1 coefficients, u in [0, 1] at the N nodes and at u = 1:
    u_i^(k+1) / (k+1), the integral of u^k (k = 0 .. n), as (n+1, N+1), so theta at the nodes
    and at the end is one matrix product; w_i u_i^j / max(j, 1) (j = 0 .. n+1) as (N+1, n+2)
    with a zero row for u = 1, so the moments of cos and sin theta are one product (divided by
    j = k+1, as d(x, y)/d c_k need them); powers 0 .. n+2; 1/(k+1) for k = 1 .. n; and columns
    (1, k), so that (c_k S^k) @ them = (kappa(S), S kappa'(S))."""
    u = np.append(GL_U, 1.0)
    u_pow = u[None, :] ** np.arange(n1 + 1)[:, None]
    w_u_pow = (u_pow * np.append(GL_W, 0.0)).T / np.maximum(np.arange(n1 + 1.0), 1.0)
    int_u_pow = u_pow[1:] / np.arange(1.0, n1 + 1)[:, None]
    return (int_u_pow, w_u_pow, np.arange(n1 + 2.0), 1.0 / np.arange(2.0, n1 + 1),
            np.column_stack([np.ones(n1), np.arange(n1)]))


def end_state_and_jacobian(start, coeffs, length):
    """End state (x, y, theta, kappa)(S) and its Jacobian w.r.t. p = [coeffs[1:], S].

    start: (B, 3) poses (x0, y0, theta0); coeffs: (B, n+1), coeffs[:, 0] = kappa0 is held fixed;
    length: (B,) S [mm]. Returns end (B, 4) and J (B, 4, n+1) (views of arrays stored component
    first). Integrals use the substitution s = S u, so int_0^S g(s) s^m ds = S^(m+1) sum_i w_i
    u_i^m g(S u_i). Written for a few problems as much as for many: every line is one or two
    numpy calls on the whole batch.
    """
    S = length
    B, n1 = coeffs.shape  # n + 1 coefficients
    int_u_pow, w_u_pow, powers, inv_kk1, kappa_cols = _tables(n1)
    S_pow = S[:, None] ** powers  # S^0 .. S^(n+2)
    theta = np.dot(coeffs * S_pow[:, 1 : n1 + 1], int_u_pow)  # theta(S u) - theta0 = sum_k c_k S^(k+1) u^(k+1) / (k+1)
    theta += start[:, 2:3]  # at the nodes, then at u = 1
    trig = np.empty((2, B, theta.shape[1]))
    np.cos(theta, out=trig[0])
    np.sin(theta, out=trig[1])
    mom = np.dot(trig.reshape(2 * B, -1), w_u_pow).reshape(2, B, -1)  # sum_i w_i u_i^j (cos, sin) theta_i / j
    kappa = np.dot(coeffs * S_pow[:, :n1], kappa_cols)  # kappa(S), S kappa'(S)
    end = np.empty((4, B))
    end[:2] = start[:, :2].T + S * mom[:, :, 0]
    end[2] = theta[:, -1]
    end[3] = kappa[:, 0]

    J = np.empty((4, B, n1))
    # d theta(s)/d c_k = s^(k+1)/(k+1), so d x(S)/d c_k = -int sin(theta) s^(k+1)/(k+1) ds and
    # d y(S)/d c_k = +int cos(theta) s^(k+1)/(k+1) ds
    J[:2, :, :-1] = S_pow[:, 3 : n1 + 2] * mom[::-1, :, 2:]
    np.negative(J[0, :, :-1], out=J[0, :, :-1])
    J[2, :, :-1] = S_pow[:, 2 : n1 + 1] * inv_kk1  # S^(k+1) / (k+1)
    J[3, :, :-1] = S_pow[:, 1:n1]
    J[:2, :, -1] = trig[:, :, -1]  # (cos, sin) theta(S)
    J[2, :, -1] = kappa[:, 0]
    J[3, :, -1] = kappa[:, 1] / S
    return end.T, J.transpose(1, 0, 2)


# per Gauss-Legendre rule (2 or 8 nodes an interval): the nodes as fractions of the interval and
# the weights halved
_GL_HALF = {n: ((t + 1) / 2, w / 2) for n, (t, w) in ((n, np.polynomial.legendre.leggauss(n)) for n in (2, 8))}


def polyval_rows(coeffs, s):
    """Row-wise Horner: sum_i coeffs[b, i] s[b, ...]^i for coeffs (B, m) and s (B, ...)."""
    coeffs = np.asarray(coeffs, float)
    expand = (slice(None),) + (None,) * (np.ndim(s) - 1)
    out = np.broadcast_to(coeffs[:, -1][expand], np.shape(s)).copy()
    for i in range(coeffs.shape[1] - 2, -1, -1):
        out *= s
        out += coeffs[:, i][expand]
    return out


def sample_batch(start, coeffs, length, ds: float, nodes: int = 8):
    """Samples of B paths at spacing at most `ds` [mm] each: path b has n_b = ceil(S_b / ds)
    equal intervals; rows are padded to the longest by repeating the end point (zero-length
    intervals), so a row's values do not depend on the rest of the batch.

    start (B, 3) poses, coeffs (B, n+1), length (B,). Returns s, x, y, each (B, N+1), with x, y
    integrated per interval by `nodes`-point Gauss-Legendre: 8 makes them as exact as the end
    state; 2 errs by ~h^5 kappa^4 / 4320 per interval of h mm (1e-15 mm at 0.25 mm), which is
    plenty for sampling a clearance field."""
    n = np.maximum(1, np.ceil(length / ds)).astype(int)
    j = np.arange(n.max() + 1)
    s = length[:, None] * np.minimum(j[None, :] / n[:, None], 1.0)
    h = np.diff(s, axis=1)
    at_fraction, half_weights = _GL_HALF[nodes]
    at = h[..., None] * at_fraction
    at += s[:, :-1, None]
    th = polyval_rows(theta_coeffs(start[:, 2], coeffs), at)
    x, y = np.empty(s.shape), np.empty(s.shape)
    x[:, 0] = y[:, 0] = 0.0
    np.cumsum((np.cos(th) @ half_weights) * h, axis=1, out=x[:, 1:])
    np.cumsum((np.sin(th, out=th) @ half_weights) * h, axis=1, out=y[:, 1:])
    x += start[:, :1]
    y += start[:, 1:2]
    return s, x, y


@dataclass(frozen=True)
class PathSamples:
    """Samples along a path: s [mm], x, y [mm, world], theta [rad], kappa [1/mm], dkappa_ds [1/mm²]."""

    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    kappa: np.ndarray
    dkappa_ds: np.ndarray


@dataclass(frozen=True)
class CurvaturePath:
    """One polynomial-curvature path from `start` = (x0, y0, theta0) [mm, mm, rad], world frame."""

    start: tuple[float, float, float]
    coeffs: np.ndarray  # power basis of kappa(s)
    length: float  # S [mm]

    @property
    def order(self) -> int:
        return len(self.coeffs) - 1

    def kappa(self, s) -> np.ndarray:
        return polyval(self.coeffs, s)

    def theta(self, s) -> np.ndarray:
        return polyval(theta_coeffs(self.start[2], self.coeffs), s)

    def end_state(self) -> np.ndarray:
        """(x, y, theta, kappa) at s = S."""
        end, _ = end_state_and_jacobian(np.array([self.start], float), np.asarray(self.coeffs, float)[None],
                                        np.array([self.length], float))
        return end[0]

    def sample(self, ds: float) -> PathSamples:
        """Samples at spacing at most `ds` [mm], both ends included; x, y integrated per interval
        by 8-point Gauss-Legendre, so they are as exact as the end state."""
        s, x, y = sample_batch(np.array([self.start], float), np.asarray(self.coeffs, float)[None],
                               np.array([self.length], float), ds)
        s, x, y = s[0], x[0], y[0]
        return PathSamples(s, x, y, self.theta(s), self.kappa(s), polyval(polyder(self.coeffs), s))

    def curvature_bounds(self) -> tuple[float, float]:
        """Exact (max |kappa|, max |dkappa/ds|) on [0, S], from the polynomials' critical points."""
        max_k, max_dk = curvature_bounds_batch(np.asarray(self.coeffs, float)[None], np.array([self.length], float))
        return float(max_k[0]), float(max_dk[0])


def curvature_bounds_batch(coeffs, lengths):
    """Exact (max |kappa| (B,), max |dkappa/ds| (B,)) on [0, S] for B paths at once.

    coeffs: (B, n+1) power basis of kappa(s) [1/mm^(i+1)]; lengths: (B,) S [mm]. Each maximum is
    taken over the ends and the critical points inside, in closed form up to a quadratic
    derivative (the cubic's kappa' and kappa''), else batched companion-matrix eigenvalues.
    """
    coeffs = np.asarray(coeffs, float)
    lengths = np.asarray(lengths, float)
    dkappa = coeffs[:, 1:] * np.arange(1, coeffs.shape[1]) if coeffs.shape[1] > 1 else np.zeros_like(coeffs)
    return max_abs_on_batch(coeffs, lengths), max_abs_on_batch(dkappa, lengths)


def max_abs_on_batch(poly, lengths):
    """max |p(s)| for s in [0, S], row by row: poly (B, m+1) power basis, lengths (B,) S.

    p is evaluated at s = 0, s = S and s = S clip(Re u_j, 0, 1) for every root u_j of
    d/du p(S u). Every candidate lies in [0, S], so the result never exceeds the true maximum
    (beyond the rounding of evaluating p); every real critical point is among them, so it is
    the maximum, with no tolerance on which roots count as real. Roots are found for p(S u),
    u in [0, 1], whose coefficients p_k S^k share one scale however long the path.
    """
    B, m1 = poly.shape
    k = np.arange(1, m1)
    dp_du = poly[:, 1:] * lengths[:, None] ** k * k  # d/du p(S u), power basis in u
    scale = np.abs(dp_du).max(axis=1, initial=0.0)[:, None]
    u = _root_real_parts(dp_du / np.where(scale > 0, scale, 1.0))
    s = np.empty((B, u.shape[1] + 2))
    s[:, 0] = 0.0
    s[:, 1] = lengths
    s[:, 2:] = np.fmin(np.fmax(u, 0.0), 1.0) * lengths[:, None]  # fmax also sends NaN to 0
    out = np.full(s.shape, poly[:, -1:])  # Horner in s, as polyval does: the ends match it exactly
    for j in range(m1 - 2, -1, -1):
        out *= s
        out += poly[:, j : j + 1]
    return np.abs(out).max(axis=1)


def _root_real_parts(P):
    """Real parts of the roots of sum_k P[:, k] u^k (rows scaled to max |P| <= 1), (B, m):
    closed form for m <= 2, batched companion-matrix eigenvalues above. A leading coefficient
    below eps lowers the degree (on u in [0, 1] that term is below the rounding of the sum). A
    root that does not exist comes out infinite or NaN; the caller clips it to an end of [0, 1],
    a candidate anyway."""
    B, m1 = P.shape
    m = m1 - 1
    if m <= 0:
        return np.zeros((B, 0))
    with np.errstate(divide="ignore", invalid="ignore"):
        if m == 1:
            return -P[:, :1] / P[:, 1:]
        if m == 2:  # c + b u + a u^2: the stable quadratic formula, right also for a = 0
            c, b, a = P[:, 0], P[:, 1], P[:, 2]
            q = -0.5 * (b + np.copysign(np.sqrt(np.maximum(b * b - 4 * a * c, 0.0)), b))
            u = np.empty((B, 2))
            u[:, 0] = q / a  # for b^2 < 4ac this is -b / 2a, the real part of both roots
            u[:, 1] = c / q
            return u
    u = np.zeros((B, m))
    full = np.abs(P[:, -1]) > np.finfo(float).eps
    if full.any():
        comp = np.zeros((int(full.sum()), m, m))
        comp[:, np.arange(1, m), np.arange(m - 1)] = 1.0
        comp[:, :, -1] = -P[full, :-1] / P[full, -1:]
        u[full] = np.linalg.eigvals(comp).real
    if not full.all():
        u[~full, :-1] = _root_real_parts(P[~full, :-1])
    return u


def shifted_coeffs(coeffs, s0: float) -> np.ndarray:
    """Power-basis coefficients of sigma -> kappa(s0 + sigma): the same curvature polynomial seen
    from progress s0 [mm] (Horner's rule on polynomials; exact up to rounding)."""
    coeffs = np.asarray(coeffs, float)
    out = np.array([coeffs[-1]])
    for c in coeffs[-2::-1]:
        out = np.append(out, 0.0) * s0 + np.concatenate([[0.0], out])  # out * (s0 + sigma)
        out[0] += c
    return out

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
    """Constants for n + 1 coefficients: u_i^j at the nodes (j = 1 .. n+1) as (n+1, N); w_i u_i^j
    (j = 0 .. n+1) as (N, n+2), so a moment sum_i w_i u_i^j g_i is one matrix product; powers
    0 .. n+2; 1/(k+1) for k = 0 .. n; and the free-coefficient indices k = 1 .. n."""
    u_pow = GL_U[None, :] ** np.arange(n1 + 1)[:, None]
    kk = np.arange(1, n1)
    return u_pow[1:], (u_pow * GL_W).T, np.arange(n1 + 2), 1.0 / np.arange(1, n1 + 1), kk, 1.0 / (kk + 1)


def end_state_and_jacobian(start, coeffs, length):
    """End state (x, y, theta, kappa)(S) and its Jacobian w.r.t. p = [coeffs[1:], S].

    start: (B, 3) poses (x0, y0, theta0); coeffs: (B, n+1), coeffs[:, 0] = kappa0 is held fixed;
    length: (B,) S [mm]. Returns end (B, 4) and J (B, 4, n+1). Integrals use the substitution
    s = S u, so int_0^S g(s) s^m ds = S^(m+1) sum_i w_i u_i^m g(S u_i).
    """
    S = length
    B, n1 = coeffs.shape  # n + 1 coefficients
    u_pow, w_u_pow, powers, inv_k1, kk, inv_kk1 = _tables(n1)
    S_pow = S[:, None] ** powers  # S^0 .. S^(n+2)
    m = coeffs * S_pow[:, 1 : n1 + 1] * inv_k1  # theta(S u) - theta0 = sum_k m_k u^(k+1)
    theta_nodes = start[:, 2:3] + m @ u_pow
    mom_c = np.cos(theta_nodes) @ w_u_pow  # sum_i w_i u_i^j cos theta_i, j = 0 .. n+1
    mom_s = np.sin(theta_nodes) @ w_u_pow
    end = np.empty((B, 4))
    end[:, 0] = start[:, 0] + S * mom_c[:, 0]
    end[:, 1] = start[:, 1] + S * mom_s[:, 0]
    end[:, 2] = start[:, 2] + m.sum(axis=1)
    end[:, 3] = np.einsum("ij,ij->i", coeffs, S_pow[:, :n1])

    J = np.empty((B, 4, n1))
    # d theta(s)/d c_k = s^(k+1)/(k+1), so d x(S)/d c_k = -int sin(theta) s^(k+1)/(k+1) ds
    scale = S_pow[:, 3 : n1 + 2] * inv_kk1
    J[:, 0, :-1] = -scale * mom_s[:, 2:]
    J[:, 1, :-1] = scale * mom_c[:, 2:]
    J[:, 2, :-1] = S_pow[:, 2 : n1 + 1] * inv_kk1
    J[:, 3, :-1] = S_pow[:, 1:n1]
    J[:, 0, -1] = np.cos(end[:, 2])
    J[:, 1, -1] = np.sin(end[:, 2])
    J[:, 2, -1] = end[:, 3]
    J[:, 3, -1] = np.einsum("ij,ij->i", coeffs[:, 1:] * kk, S_pow[:, : n1 - 1])
    return end, J


_GL_NODES = {n: np.polynomial.legendre.leggauss(n) for n in (2, 8)}


def polyval_rows(coeffs, s):
    """Row-wise Horner: sum_i coeffs[b, i] s[b, ...]^i for coeffs (B, m) and s (B, ...)."""
    coeffs = np.asarray(coeffs, float)
    expand = (slice(None),) + (None,) * (np.ndim(s) - 1)
    out = np.broadcast_to(coeffs[:, -1][expand], np.shape(s)).copy()
    for i in range(coeffs.shape[1] - 2, -1, -1):
        out = out * s + coeffs[:, i][expand]
    return out


def sample_batch(start, coeffs, length, ds: float, nodes: int = 8):
    """Samples of B paths at spacing at most `ds` [mm] each: path b has n_b = ceil(S_b / ds)
    equal intervals; rows are padded to the longest by repeating the end point (zero-length
    intervals), so a row's values do not depend on the rest of the batch.

    start (B, 3) poses, coeffs (B, n+1), length (B,). Returns s, x, y, theta, each (B, N+1),
    with x, y integrated per interval by `nodes`-point Gauss-Legendre: 8 makes them as exact as
    the end state; 2 errs by ~h^5 kappa^4 / 4320 per interval of h mm (1e-15 mm at 0.25 mm), which
    is plenty for sampling a clearance field."""
    n = np.maximum(1, np.ceil(length / ds)).astype(int)
    j = np.arange(n.max() + 1)
    s = length[:, None] * np.minimum(j[None, :] / n[:, None], 1.0)
    h = np.diff(s, axis=1)
    t, w = _GL_NODES[nodes]
    at = s[:, :-1, None] + h[..., None] * (t + 1) / 2
    th_poly = theta_coeffs(start[:, 2], coeffs)
    th = polyval_rows(th_poly, at)
    dx = (np.cos(th) @ w) * h / 2
    dy = (np.sin(th) @ w) * h / 2
    zero = np.zeros((len(length), 1))
    x = start[:, :1] + np.concatenate([zero, np.cumsum(dx, axis=1)], axis=1)
    y = start[:, 1:2] + np.concatenate([zero, np.cumsum(dy, axis=1)], axis=1)
    return s, x, y, polyval_rows(th_poly, s)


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
        s, x, y, theta = sample_batch(np.array([self.start], float), np.asarray(self.coeffs, float)[None],
                                      np.array([self.length], float), ds)
        s, x, y, theta = s[0], x[0], y[0], theta[0]
        return PathSamples(s, x, y, theta, self.kappa(s), polyval(polyder(self.coeffs), s))

    def curvature_bounds(self) -> tuple[float, float]:
        """Exact (max |kappa|, max |dkappa/ds|) on [0, S], from the polynomials' critical points."""
        return (_max_abs_on(self.coeffs, self.length), _max_abs_on(polyder(self.coeffs), self.length))


def _max_abs_on(poly: np.ndarray, length: float) -> float:
    """max |p(s)| for s in [0, length]: at an end or at a real root of p' inside."""
    candidates = [0.0, length]
    deriv = polyder(poly)
    if np.any(deriv != 0):
        roots = np.polynomial.polynomial.polyroots(np.trim_zeros(deriv, "b"))
        real = roots.real[np.abs(roots.imag) <= 1e-9 * max(1.0, length)]
        candidates.extend(real[(real > 0) & (real < length)])
    return float(np.max(np.abs(polyval(poly, np.array(candidates)))))

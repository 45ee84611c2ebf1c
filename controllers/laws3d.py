"""Path-tracking laws for the 3-D STING tip (plain code, no Drake): RMF errors
(controllers.reference3d) -> a body-frame curvature-vector command (kappa1, kappa2) [1/mm].

The 3-D chained form. With the tip at x = p(s) + e1 N1 + e2 N2, its tangent
t = c T + a1 N1 + a2 N2 in the path frame, rho = 1 - kappa_ref . e, and the tip's body
curvature kappa (its own frame [t n1 n2] has no axial twist either), differentiating along the
tip's arc length sigma gives exactly

    ds/dsigma = c / rho,   de/dsigma = a,   da/dsigma = M kappa - kappa_ref c^2 / rho,
    dc/dsigma = m . kappa + (kappa_ref . a) c / rho,

where M = Q[1:, 1:] and m = Q[0, 1:] are blocks of Q = R_ref^T R_tip. In the path's arc length
the chained states z2 = e, z3 = de/ds = rho a / c obey dz2/ds = z3, dz3/ds = A kappa + b with

    A = (rho / c)^2 (M - a m^T / c),   b = (rho / c) (drho a / c - kappa_ref c - a (kappa_ref . a) / c),
    drho = -(dkappa_ref . e) c / rho - kappa_ref . a,

so kappa = A^-1 (w - b) makes every component a double integrator, dz3_i/ds = w_i, exactly, at
any curvature: the two planes (T, N1) and (T, N2) decouple by construction, not only at small
errors, and each gets the 2-D law's triple pole at -omega (w = -k2 z2 - k3 z3 - k_i int z2 ds,
gains from controllers.laws.ChainedForm). In a plane (a2 = e2 = 0, no roll) this is the 2-D
ChainedForm term for term. It needs c > 0 (tip heading forward along the path), rho > 0 and
A invertible; beyond (errors of tens of degrees or comparable to the radius of curvature) the
command falls back to the PI law.

The 3-D PI law is the linearisation, kappa_path = kappa_ref - k_theta e_theta - k_y e - k_i int e ds
per plane (controllers.laws.FrenetPI's gains), expressed in the tip's body frame through the 2 x 2
roll block M (kappa = M^-1 kappa_path), which is not small when the registration rolls the probe.

Curvature safety: the command's norm is clipped at kappa_command_max (offset_rates_command) and
controllers.governor.governed_rates bounds the offset vector's norm, in-flight commands included.
"""

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import ClassVar

import numpy as np

from controllers.laws import HEADING_CAP_RAD, INTEGRAL_BAND_MM, ActuatorModel, ChainedForm, FrenetPI, clamp
from controllers.reference3d import RMFError

MIN_COS = 0.2  # chained form only while the tip heads forward within ~78 deg of the path
MIN_RHO = 0.2
MIN_DET = 1e-3


@dataclass
class LawState3D:
    """Memory of a 3-D law between samples: path progress hint [mm] and the integral of the
    lateral error vector [mm²]."""

    s: float = 0.0
    integral: np.ndarray = field(default_factory=lambda: np.zeros(2))


def clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """v scaled down to norm <= limit (unchanged within)."""
    n = float(np.hypot(v[0], v[1]))
    return v if n <= limit else v * (limit / n)


def _integrate(state: LawState3D, e: np.ndarray, ds: float, saturated: bool, limit: float, band: float) -> None:
    """Anti-windup by conditional integration: the integral stops while the command is clipped,
    and it integrates the lateral error vector held to norm <= band [mm] (as in 2-D:
    controllers.laws.INTEGRAL_BAND_MM)."""
    if not saturated:
        state.integral = clip_norm(state.integral + clip_norm(e, band) * ds, limit)


def _roll_block_inverse(Q: np.ndarray) -> np.ndarray:
    M = Q[1:, 1:]
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    if abs(det) < MIN_DET:
        return np.eye(2)
    return np.array([[M[1, 1], -M[0, 1]], [-M[1, 0], M[0, 0]]]) / det


@dataclass(frozen=True)
class Feedforward3D:
    """The planned curvature vector at the projected progress: the open-loop reference."""

    name: str = "feedforward"

    def curvature(self, err: RMFError, state: LawState3D, ds: float, act: ActuatorModel) -> np.ndarray:
        """The commanded body-frame curvature vector (kappa1, kappa2) [1/mm] for the RMF errors `err`
        after ds [mm] of progress."""
        return err.kappa_ref.copy()

    def feedforward_rate(self, err: RMFError) -> np.ndarray:
        """The path's curvature rate, as a body-frame (dkappa1, dkappa2)/ds [1/mm^2] feedforward."""
        return err.dkappa_ref

    def gains(self) -> dict:
        return {}


class _PlaneGains:
    """What the two feedback laws share: the 2-D law `planar` whose gains (pole placement at
    -omega) apply per plane, and the feedforward rate in the body frame."""

    planar: ClassVar[type]

    def gains(self) -> dict:
        return self.planar(self.omega, self.integral_band_mm, self.heading_cap_rad).gains()

    @cached_property
    def _gains(self) -> dict:
        return self.gains()

    def feedforward_rate(self, err: RMFError) -> np.ndarray:
        """The path's curvature rate, as a body-frame (dkappa1, dkappa2)/ds [1/mm^2] feedforward."""
        return _roll_block_inverse(err.Q) @ err.dkappa_ref

    def _integrated(self, kappa: np.ndarray, state: LawState3D, err: RMFError, ds: float,
                    act: ActuatorModel) -> np.ndarray:
        """`kappa`, after integrating the lateral error over ds [mm] unless |kappa| is at the
        command limit (anti-windup, as in 2-D)."""
        saturated = float(np.hypot(*kappa)) >= act.kappa_command_max
        _integrate(state, err.e, ds, saturated, act.kappa_command_max / self._gains["k_i"], self.integral_band_mm)
        return kappa


@dataclass(frozen=True)
class FrenetPI3D(_PlaneGains):
    """FrenetPI per plane in the path frame, rotated into the tip's body frame by the roll block;
    the heading error vector it steers to held to norm <= heading_cap_rad, as in 2-D."""

    omega: float = 0.05
    integral_band_mm: float = INTEGRAL_BAND_MM
    heading_cap_rad: float = HEADING_CAP_RAD
    name: str = "pi"
    planar: ClassVar[type] = FrenetPI

    def curvature(self, err: RMFError, state: LawState3D, ds: float, act: ActuatorModel) -> np.ndarray:
        """The commanded body-frame curvature vector (kappa1, kappa2) [1/mm] for the RMF errors `err`
        after ds [mm] of progress."""
        g = self._gains
        wanted = clip_norm(-(g["k_y"] * err.e + g["k_i"] * state.integral) / g["k_theta"], self.heading_cap_rad)
        kappa_path = err.kappa_ref - g["k_theta"] * (err.angular - wanted)
        return self._integrated(_roll_block_inverse(err.Q) @ kappa_path, state, err, ds, act)


@dataclass(frozen=True)
class ChainedForm3D(_PlaneGains):
    """The exact 3-D chained form of the module docstring, ChainedForm's gains per plane; the z3
    vector it steers to held to norm <= tan(heading_cap_rad), as in 2-D."""

    omega: float = 0.05
    integral_band_mm: float = INTEGRAL_BAND_MM
    heading_cap_rad: float = HEADING_CAP_RAD
    name: str = "chained"
    planar: ClassVar[type] = ChainedForm

    def curvature(self, err: RMFError, state: LawState3D, ds: float, act: ActuatorModel) -> np.ndarray:
        """The commanded body-frame curvature vector (kappa1, kappa2) [1/mm] for the RMF errors `err`
        after ds [mm] of progress."""
        g = self._gains
        kappa = self.exact(err, state.integral, g, math.tan(self.heading_cap_rad))
        if kappa is None:  # outside the chained form's domain: its linearisation
            kappa = FrenetPI3D(self.omega, heading_cap_rad=self.heading_cap_rad).curvature(
                err, LawState3D(state.s, state.integral.copy()), 0.0, act)
        return self._integrated(kappa, state, err, ds, act)

    @staticmethod
    def exact(err: RMFError, integral: np.ndarray, g: dict, z3_cap: float = math.inf) -> np.ndarray | None:
        """kappa = A^-1 (w - b), or None where the map is not defined (see the module docstring);
        w = -k3 (z3 - z3_wanted), z3_wanted = -(k2 z2 + k_i int) / k3 held to norm <= z3_cap.
        Written out in scalars: numpy is slow on 2 x 2 arrays, and this runs every sample."""
        (c, m1, m2), (a1, q11, q12), (a2, q21, q22) = err.Q.tolist()
        e1, e2 = err.e.tolist()
        kr1, kr2 = err.kappa_ref.tolist()
        dk1, dk2 = err.dkappa_ref.tolist()
        i1, i2 = integral.tolist()
        rho = 1.0 - kr1 * e1 - kr2 * e2
        if c < MIN_COS or rho < MIN_RHO:
            return None
        r = rho / c
        k2, k3, ki = g["k2"], g["k3"], g["k_i"]
        z1, z2 = -(k2 * e1 + ki * i1) / k3, -(k2 * e2 + ki * i2) / k3  # the z3 wanted
        n = math.hypot(z1, z2)
        if n > z3_cap:
            z1, z2 = z1 * (z3_cap / n), z2 * (z3_cap / n)
        w1 = -k3 * (r * a1 - z1)
        w2 = -k3 * (r * a2 - z2)
        drho = -(dk1 * e1 + dk2 * e2) / r - (kr1 * a1 + kr2 * a2)
        ka = (kr1 * a1 + kr2 * a2) / c
        b1 = r * (drho * a1 / c - kr1 * c - a1 * ka)
        b2 = r * (drho * a2 / c - kr2 * c - a2 * ka)
        f = r * r
        A11, A12 = f * (q11 - a1 * m1 / c), f * (q12 - a1 * m2 / c)
        A21, A22 = f * (q21 - a2 * m1 / c), f * (q22 - a2 * m2 / c)
        det = A11 * A22 - A12 * A21
        if abs(det) < MIN_DET:
            return None
        r1, r2 = w1 - b1, w2 - b2
        return np.array([(A22 * r1 - A12 * r2) / det, (A11 * r2 - A21 * r1) / det])


def offset_rates_command(kappa_cmd: np.ndarray, dkappa_ff: np.ndarray, offsets, act: ActuatorModel) -> list[float]:
    """Offset rates [mm/s] that servo the offsets to kappa_cmd / k_offset, the command's norm
    first clipped at kappa_command_max: the feedforward rates v dkappa/ds / k_offset plus the
    offset errors over the servo time constant, each held to the rate limit (the vector twin of
    controllers.laws.offset_rate_command)."""
    k1, k2 = kappa_cmd
    norm = math.hypot(k1, k2)
    scale = 1.0 if norm <= act.kappa_command_max else act.kappa_command_max / norm
    target = (k1 * scale / act.k_offset, k2 * scale / act.k_offset)
    return [clamp(act.speed * dkappa_ff[i] / act.k_offset + (target[i] - offsets[i]) / act.time_constant_s,
                  act.offset_rate_max) for i in range(2)]


LAWS3D = {"feedforward": Feedforward3D, "pi": FrenetPI3D, "chained": ChainedForm3D}


def make_law3d(name: str, omega: float | None = None):
    """A 3-D law by name (feedforward, pi, chained; the 2-D names); `omega` [rad/mm] sets the
    feedback bandwidth."""
    cls = LAWS3D[name]
    return cls() if omega is None or cls is Feedforward3D else cls(omega=omega)

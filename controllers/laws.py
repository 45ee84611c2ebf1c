"""Path-tracking control laws for the STING tip, as plain code (no Drake).

Each law maps the Frenet errors to a curvature command [1/mm]; `offset_rate_command` turns that
into the segment-offset rate the probe takes, within its limits. Gains are stated in the arc-length
domain: a closed-loop spatial bandwidth omega [rad/mm] means errors decay over about 1/omega mm of
insertion, whatever the insertion speed.

Curvature safety: the tissue's true offset-to-curvature gain is k_offset (1 + eps) with |eps| <=
gain_uncertainty, so the curvature command is clipped at kappa_max / (1 + gain_uncertainty) in the
nominal model. The servo's rate alone does not keep the offset there (its feedforward term and the
commands in the delay line carry it past); controllers.governor bounds the rate so that it does,
and the true curvature then never exceeds kappa_max. The price is that in the softest tissue
only kappa_max (1 - u)/(1 + u) is reachable; plans must leave that margin (see the README).
"""

import math
from dataclasses import dataclass

import numpy as np

from controllers.reference import FrenetError


@dataclass(frozen=True)
class ActuatorModel:
    """What the controller knows of the probe: nominal gain k_offset [1/mm per mm of offset],
    offset limit [mm], offset-rate limit [mm/s], insertion speed [mm/s], the curvature bound
    kappa_max [1/mm] and the gain uncertainty the clip must cover."""

    k_offset: float
    offset_max: float
    offset_rate_max: float
    speed: float
    kappa_max: float
    gain_uncertainty: float
    time_constant_s: float = 0.5  # offset servo: errors in offset decay with this time constant

    @property
    def kappa_command_max(self) -> float:
        """Largest nominal curvature command: kappa_max / (1 + gain_uncertainty), and no more than
        the offset range allows."""
        return min(self.kappa_max / (1 + self.gain_uncertainty), self.k_offset * self.offset_max)


def offset_rate_command(kappa_cmd: float, dkappa_ff: float, offset: float, act: ActuatorModel) -> float:
    """Offset rate [mm/s] that servoes the offset to kappa_cmd / k_offset: the feedforward rate
    v dkappa/ds / k_offset plus the offset error over the servo time constant, saturated."""
    target = clamp(kappa_cmd, act.kappa_command_max) / act.k_offset
    rate = act.speed * dkappa_ff / act.k_offset + (target - offset) / act.time_constant_s
    return clamp(rate, act.offset_rate_max)


def clamp(value: float, limit: float) -> float:
    """value held to [-limit, limit] (np.clip is slow on Python scalars)."""
    return min(max(float(value), -limit), limit)


@dataclass
class LawState:
    """Memory of a law between samples: path progress hint [mm] and the error integral [mm²]."""

    s: float = 0.0
    integral: float = 0.0


# The integral is there to learn what the tissue leaves (its gain error eps kappa_ref and an
# additive curvature), whose steady lateral error under the proportional terms is a fraction of
# this; a registration error of a millimetre integrated at full weight winds it up instead (25 mm²
# by 25 mm of insertion, 3e-3 /mm of command at omega = 0.05) and the law overshoots into a heading
# error that, on a plan's hardest bend in soft tissue, only the clip's last margin can take out.
INTEGRAL_BAND_MM = 0.05
# Largest heading error [rad] the feedback steers to (1.5 deg): what it builds towards the path it
# must take out again at the far side, and where that falls on a bend already near the clip (soft
# tissue) only the clip's margin over the plan's curvature is left for it, 40 mm of insertion for
# 4 deg at 1e-3 /mm. A 1 mm error still closes within 40 mm.
HEADING_CAP_RAD = math.radians(1.5)


def _integrate(state: LawState, e_y: float, ds: float, saturated: bool, limit: float, band: float) -> None:
    """Anti-windup by conditional integration: the integral stops while the command is clipped,
    and it integrates e_y held to +-band [mm] (a large error is the proportional terms' work)."""
    if not saturated:
        state.integral = clamp(state.integral + clamp(e_y, band) * ds, limit)


@dataclass(frozen=True)
class Feedforward:
    """The planned kappa(s) at the projected progress, nothing else: the open-loop reference."""

    name: str = "feedforward"

    def curvature(self, err: FrenetError, state: LawState, ds: float, act: ActuatorModel) -> float:
        return err.kappa_ref

    def gains(self) -> dict:
        return {}


@dataclass(frozen=True)
class FrenetPI:
    """kappa = kappa_ref - k_theta e_theta - k_y e_y - k_i int e_y ds: the linearised kinematics
    de_y/ds = e_theta, de_theta/ds = kappa - kappa_ref get a triple pole at -omega [rad/mm]
    (k_theta = 3 omega, k_y = 3 omega², k_i = omega³); the integral removes the offset a tissue
    gain error leaves, with anti-windup, integrating e_y held to +-integral_band_mm [mm]
    (INTEGRAL_BAND_MM). Written as kappa = kappa_ref - k_theta (e_theta - theta_wanted), the
    heading error theta_wanted = -(k_y e_y + k_i int) / k_theta it steers to is held to
    +-heading_cap_rad (HEADING_CAP_RAD)."""

    omega: float = 0.05
    integral_band_mm: float = INTEGRAL_BAND_MM
    heading_cap_rad: float = HEADING_CAP_RAD
    name: str = "pi"

    def curvature(self, err: FrenetError, state: LawState, ds: float, act: ActuatorModel) -> float:
        w = self.omega
        wanted = clamp(-(w * err.e_y + w * w * state.integral / 3), self.heading_cap_rad)
        kappa = err.kappa_ref - 3 * w * (err.e_theta - wanted)
        saturated = abs(kappa) >= act.kappa_command_max
        _integrate(state, err.e_y, ds, saturated, act.kappa_command_max / w**3, self.integral_band_mm)
        return kappa

    def gains(self) -> dict:
        w = self.omega
        return {"omega_rad_per_mm": w, "k_theta": 3 * w, "k_y": 3 * w * w, "k_i": w**3,
                "integral_band_mm": self.integral_band_mm, "heading_cap_rad": self.heading_cap_rad}


@dataclass(frozen=True)
class ChainedForm:
    """Samson's path-following law in chained form (the family used on STING by Ko, Frasson and
    Rodriguez y Baena, T-RO 2011): z2 = e_y, z3 = (1 - kappa_ref e_y) tan e_theta, with
    dz2/ds = z3 and dz3/ds = w2; w2 = -k2 z2 - k3 z3 - k_i int z2 ds, mapped back exactly to the
    curvature. Gains from a triple pole at -omega [rad/mm]; the integral takes e_y held to
    +-integral_band_mm [mm] (INTEGRAL_BAND_MM), so that a registration error does not wind it up.
    Written as w2 = -k3 (z3 - z3_wanted), the z3 it steers to, -(k2 z2 + k_i int) / k3, is held
    to +-tan(heading_cap_rad) (HEADING_CAP_RAD), so that a correction builds no heading error
    that a later bend near the clip cannot remove."""

    omega: float = 0.05
    integral_band_mm: float = INTEGRAL_BAND_MM
    heading_cap_rad: float = HEADING_CAP_RAD
    name: str = "chained"

    def curvature(self, err: FrenetError, state: LawState, ds: float, act: ActuatorModel) -> float:
        w = self.omega
        kr, dkr, ey, et = err.kappa_ref, err.dkappa_ref, err.e_y, err.e_theta
        one = 1.0 - kr * ey
        tan, cos = float(np.tan(et)), math.cos(et)  # on floats (math.cos is numpy's cos; math.tan is not)
        z3 = one * tan
        z3_wanted = clamp(-(w * ey + w * w * state.integral / 3), math.tan(self.heading_cap_rad))
        w2 = -3 * w * (z3 - z3_wanted)  # per unit of s-progress
        # dz3/ds_path = -(dkr ey + kr tan(et) one) tan(et) + one sec²(et) (kappa one / cos(et) - kr)
        cos2 = cos**2
        kappa = ((w2 + (dkr * ey + kr * tan * one) * tan) * cos2 / one + kr) * cos / one
        saturated = abs(kappa) >= act.kappa_command_max
        _integrate(state, ey, ds, saturated, act.kappa_command_max / w**3, self.integral_band_mm)
        return float(kappa)

    def gains(self) -> dict:
        w = self.omega
        return {"omega_rad_per_mm": w, "k2": 3 * w * w, "k3": 3 * w, "k_i": w**3,
                "integral_band_mm": self.integral_band_mm, "heading_cap_rad": self.heading_cap_rad}


LAWS = {"feedforward": Feedforward, "pi": FrenetPI, "chained": ChainedForm}
DEFAULT_LAW = "chained"
DEFAULT_PERIOD_S = 0.05  # 20 Hz controller and logging: 0.05 mm of insertion per sample at 1 mm/s


def make_law(name: str, omega: float | None = None):
    """A law by name (feedforward, pi, chained); `omega` [rad/mm] sets the feedback bandwidth."""
    cls = LAWS[name]
    return cls() if omega is None or cls is Feedforward else cls(omega=omega)



"""On-line estimate of the tissue's offset-to-curvature map from the tracker (plain code, no Drake).

The probe bends as kappa = k_offset (1 + eps) offset + kappa_d (sting_sim.plant): an unknown
relative gain error eps and an additive curvature kappa_d [1/mm], both properties of the tissue,
fixed over a run. The heading obeys dtheta/ds = kappa along the insertion, so

    theta(s) = theta_0 + g Phi(s) + kappa_d s,    Phi(s) = int_0^s k_offset offset ds',  g = 1 + eps,

is linear in (theta_0, g, kappa_d): `TissueFit` solves that least-squares problem over every
tracker sample so far (measured heading [rad], encoder offset [mm], arc length [mm]), keeping
only the running sums of its normal equations (O(1) per sample, immutable). A gain alone
(without kappa_d) would be biased by the disturbance wherever the offset is small.

Its use (`reachable_kappa`): the largest |kappa| [1/mm] the probe can still produce in either
direction with the controller's clip |offset| <= kappa_command_max / k_offset, less a number of
standard deviations of the estimate: a replanned path bounded by it can be followed, where the
pre-operative plan had to assume the softest tissue of the design range.
"""

import math
from dataclasses import dataclass

import numpy as np

MIN_FIT_MM = 20.0  # no estimate before this much insertion (the offset has barely moved)


@dataclass(frozen=True)
class TissueEstimate:
    """The fitted map: gain g = 1 + eps, additive curvature kappa_d [1/mm], the covariance of
    (g, kappa_d) from the fit's residuals, and the inserted length [mm] it spans."""

    gain: float
    kappa_d: float
    cov: tuple[tuple[float, float], tuple[float, float]]
    length_mm: float

    def reach(self, kappa_command_max: float, sign: float) -> tuple[float, float]:
        """(mean, std) [1/mm] of the curvature magnitude at the clip offset sign x
        kappa_command_max / k_offset (sign +1 or -1): g kappa_command_max + sign kappa_d, times sign."""
        mean = self.gain * kappa_command_max + sign * self.kappa_d
        (vg, c), (_, vd) = self.cov
        var = kappa_command_max**2 * vg + vd + 2 * sign * kappa_command_max * c
        return mean, math.sqrt(max(var, 0.0))


@dataclass(frozen=True)
class TissueFit:
    """Running least squares of the measured heading on (1, Phi, s); see the module docstring.
    Add samples with `add`, read the fit with `estimate`. Angles are taken relative to the first
    sample's heading, so the sums stay well conditioned."""

    sums: tuple = (0.0,) * 10  # n, P, S, PP, PS, SS, T, PT, ST, TT
    phi: float = 0.0  # Phi [rad] at the last sample
    s: float = 0.0  # arc length [mm] at the last sample
    offset: float | None = None  # the last sample's offset [mm] (None before the first)
    theta0: float | None = None  # the first sample's heading [rad]
    t: float = 0.0  # the last sample's heading less theta0, unwrapped [rad]

    def add(self, theta: float, offset: float, ds_mm: float, k_offset: float) -> "TissueFit":
        """The fit with one more sample: measured heading theta [rad] and encoder offset [mm]
        after ds_mm [mm] more insertion; Phi integrates k_offset x offset by the trapezoid rule
        (the offset moves linearly within a controller period)."""
        if self.offset is None:
            phi, s, theta0, t = 0.0, 0.0, theta, 0.0
        else:
            phi = self.phi + k_offset * 0.5 * (self.offset + offset) * ds_mm
            s, theta0 = self.s + ds_mm, self.theta0
            t = theta - theta0
            while t - self.t > math.pi:  # unwrapped across +-pi (the tracker reports wrapped headings)
                t -= 2 * math.pi
            while t - self.t < -math.pi:
                t += 2 * math.pi
        n, P, S, PP, PS, SS, T, PT, ST, TT = self.sums
        sums = (n + 1, P + phi, S + s, PP + phi * phi, PS + phi * s, SS + s * s, T + t, PT + phi * t, ST + s * t,
                TT + t * t)
        return TissueFit(sums, phi, s, offset, theta0, t)

    VECTOR_SIZE = 15

    def vector(self) -> list[float]:
        """The fit as VECTOR_SIZE floats (for a Drake discrete state; `from_vector` reads it back)."""
        started = self.offset is not None
        return [*self.sums, self.phi, self.s, self.offset if started else 0.0, self.theta0 if started else 0.0, self.t]

    @staticmethod
    def from_vector(v) -> "TissueFit":
        """The fit that `vector` wrote (v: VECTOR_SIZE floats)."""
        v = list(v)
        if v[0] == 0.0:  # no sample yet
            return TissueFit()
        return TissueFit(tuple(v[:10]), v[10], v[11], v[12], v[13], v[14])

    def estimate(self, min_length_mm: float = MIN_FIT_MM) -> TissueEstimate | None:
        """The fitted (g, kappa_d) with their covariance, or None before `min_length_mm` of
        insertion or while the offset has not moved enough to tell the gain from kappa_d."""
        n, P, S, PP, PS, SS, T, PT, ST, TT = self.sums
        if self.s < min_length_mm or n < 10:
            return None
        A = np.array([[n, P, S], [P, PP, PS], [S, PS, SS]])
        b = np.array([T, PT, ST])
        try:
            inv = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            return None
        x = inv @ b
        rss = max(TT - float(x @ b), 0.0)
        s2 = rss / (n - 3)
        cov = s2 * inv[1:, 1:]
        if not np.all(np.isfinite(cov)) or cov[0, 0] < 0:
            return None
        return TissueEstimate(float(x[1]), float(x[2]), ((float(cov[0, 0]), float(cov[0, 1])),
                                                          (float(cov[1, 0]), float(cov[1, 1]))), self.s)


REACH_MARGIN = 0.03  # of the reach left to the feedback (the pre-operative plan keeps 2.5 % in the softest tissue)
REACH_SIGMAS = 2.0  # standard deviations of the estimate taken off the reach
REACH_MAX_STD = 3e-4  # [1/mm]: a reach less certain than this may not lower a replan's bound below the plan's
RAISE_MAX_STD = 6e-4  # [1/mm]: nor one less certain than this raise it


def reachable_kappa(estimate: TissueEstimate | None, kappa_command_max: float, kappa_max: float, sign: float,
                    planned: float = 0.0, margin: float = REACH_MARGIN, sigmas: float = REACH_SIGMAS,
                    max_std: float = REACH_MAX_STD, raise_max_std: float = RAISE_MAX_STD) -> float | None:
    """The curvature bound [1/mm] for a replanned path that bends towards `sign` (+1 or -1): the
    probe's reach there at the controller's clip |offset| <= kappa_command_max / k_offset
    (TissueEstimate.reach) less `sigmas` standard deviations, never more than kappa_max, times
    (1 - margin) for the feedback. None (no estimate to go by: the plan's bound `planned`)
    without an estimate, while the reach is uncertain by more than `raise_max_std` [1/mm], or
    by more than `max_std` when the bound would be below `planned` (a noisy early fit must not
    take away the curvature the plan was made with)."""
    if estimate is None:
        return None
    mean, std = estimate.reach(kappa_command_max, sign)
    bound = max(min(mean - sigmas * std, kappa_max) * (1.0 - margin), 0.0)
    if std > raise_max_std or (bound < planned and std > max_std):
        return None
    return bound


COVER_MAX_STD = 1.5e-3  # [1/mm]: the std of g kappa_max beyond which the fit is not used to tighten the clip


def covering_gain_uncertainty(estimate: TissueEstimate | None, kappa_max: float, design_uncertainty: float,
                              sigmas: float = REACH_SIGMAS, max_std: float = COVER_MAX_STD) -> float | None:
    """The gain uncertainty u' [-] whose clip kappa_max / ((1 + u') k_offset) keeps the fitted
    tissue within |kappa| <= kappa_max, where the fit says the design's clip (u =
    `design_uncertainty`) does not: g kappa_max / (1 + u) + |kappa_d| > kappa_max. Then
    |g k offset + kappa_d| <= g_hi kappa_max / (1 + u') + |kappa_d|_hi = kappa_max, with g_hi and
    |kappa_d|_hi the estimates plus `sigmas` standard deviations (a clip tightened a little too
    far costs reach, one too loose a violation). None (the design's clip) without an estimate,
    while it is uncertain (the std of g kappa_max beyond `max_std` [1/mm]), when the design's
    clip suffices, or when no clip would do."""
    if estimate is None:
        return None
    (vg, _), (_, vd) = estimate.cov
    if kappa_max * math.sqrt(vg) > max_std:
        return None
    if estimate.gain * kappa_max / (1 + design_uncertainty) + abs(estimate.kappa_d) <= kappa_max:
        return None
    g_hi = estimate.gain + sigmas * math.sqrt(vg)
    room = kappa_max - abs(estimate.kappa_d) - sigmas * math.sqrt(vd)
    if room <= 0:
        return None
    return max(g_hi * kappa_max / room - 1.0, design_uncertainty)

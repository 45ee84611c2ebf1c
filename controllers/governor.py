"""One-step-ahead reference governor on the offset rates: the execution curvature bound by
construction (plain code, no Drake), for one offset (the 2-D probe) or a vector of them (the 3-D
probe's two offsets, whose curvature vector is k_offset (1 + eps) (delta1, delta2)).

The controller samples every period h [s] and holds its command; the plant applies the command
issued at t_k over [t_{k+L}, t_{k+L+1}), L = `latency_periods` (see there). Within the clip the
applied rate is the command (each component stays within the rate limit, and the end stops lie
beyond the clip), so the offset vector [mm] moves on a straight line within each period and

    offset(t_{k+L}) = offset(t_k) + h * sum(in-flight commands)

exactly. The governor bounds each new command so that the offset at the end of the period it
acts over, offset(t_{k+L}) + h u_k, stays within the ball |offset| <= offset_clip (the interval
+-offset_clip for one offset). By induction the offset stays in the ball at every period end,
hence throughout (a ball is convex and the offset moves on a segment in between), and with it
|kappa| = k_offset (1 + eps) |offset| <= kappa_max for every |eps| <= gain_uncertainty, when there
is no additive curvature disturbance. An offset that starts beyond the clip is driven inward at
the full rate until it is back.
"""

import math
from collections.abc import Sequence
from dataclasses import replace

from controllers.laws import ActuatorModel, clamp

# The clip is shrunk by this relative amount so that rounding in the prediction, the integrator
# and kappa = k (1 + eps) offset cannot put a logged sample one ulp beyond kappa_max.
CLIP_SLACK = 1e-12


def latency_periods(delay_steps: int) -> int:
    """Periods between issuing a command and the plant applying it (found in
    tests/test_curvature_guarantee.py): 0 without a delay line; delay_steps + 1 with Drake's
    DiscreteTimeDelay(h, delay_steps, 1), because the delay samples the controller's output with
    the pre-update values of the simultaneous periodic update, i.e. the previous period's command."""
    return 0 if delay_steps == 0 else delay_steps + 1


def offset_clip(act: ActuatorModel) -> float:
    """Largest |offset| [mm] the governor allows: kappa_command_max / k_offset, less CLIP_SLACK."""
    return act.kappa_command_max / act.k_offset * (1.0 - CLIP_SLACK)


def tightened(act: ActuatorModel, gain_uncertainty: float | None) -> ActuatorModel:
    """`act` with its clip covering a gain uncertainty of `gain_uncertainty` where that exceeds the
    design's (tissue estimated stiffer than the design range, controllers.tissue_gain); `act`
    itself otherwise (None, NaN or less): the clip can only tighten, so the guarantee for the
    design range holds whatever the estimate."""
    if gain_uncertainty is None or not gain_uncertainty > act.gain_uncertainty:
        return act
    return replace(act, gain_uncertainty=float(gain_uncertainty))


def predicted_offset(offset: float, in_flight: Sequence[float], period_s: float) -> float:
    """The offset [mm] when the next command takes effect: the measured offset now plus what the
    commands already issued but not yet applied [mm/s] will move it, one period each."""
    for rate in in_flight:
        offset += rate * period_s
    return offset


def predicted_offsets(offsets: Sequence[float], in_flight: Sequence[Sequence[float]],
                      period_s: float) -> list[float]:
    """predicted_offset for each component of an offset vector [mm]; `in_flight` holds the
    issued rate vectors [mm/s] in the order the plant will apply them."""
    return [predicted_offset(o, [rates[i] for rates in in_flight], period_s) for i, o in enumerate(offsets)]


def governed_rate(rate: float, offset: float, in_flight: Sequence[float], period_s: float,
                  act: ActuatorModel) -> float:
    """`rate` [mm/s] held to the rate limit and to what keeps the offset within +-offset_clip at
    the end of the period it will act over; beyond the clip, the full rate inward. The
    one-offset case of governed_rates."""
    return governed_rates((rate,), (offset,), [(r,) for r in in_flight], period_s, act)[0]


def governed_rates(rates: Sequence[float], offsets: Sequence[float], in_flight: Sequence[Sequence[float]],
                   period_s: float, act: ActuatorModel) -> list[float]:
    """The rate vector [mm/s] nearest `rates` (each component held to the rate limit) that keeps
    the offset vector [mm] within the ball |offset| <= offset_clip at the end of the period it
    will act over; when the ball cannot be reached in that period, the rates that come closest
    (the full rate inward). For one offset this is the exact nearest rate; for several, a point
    of the feasible set found by radial projection and, failing that, a line search towards the
    rates that end nearest the centre (always feasible when any rate is)."""
    h, clip, rmax = period_s, offset_clip(act), act.offset_rate_max
    ahead = predicted_offsets(offsets, in_flight, h)
    wanted = [clamp(r, rmax) for r in rates]
    end = [a + h * u for a, u in zip(ahead, wanted)]
    if _norm(end) <= clip:
        return wanted
    radius = _norm(end)
    projected = [(clip * (e / radius) - a) / h for a, e in zip(ahead, end)]  # end pulled onto the sphere
    if all(abs(u) <= rmax for u in projected):
        return projected
    inward = [clamp(-a / h, rmax) for a in ahead]  # ends nearest the centre: feasible if anything is
    return _towards(inward, wanted, ahead, h, clip)


def _towards(inside: list[float], outside: list[float], ahead: list[float], h: float, clip: float) -> list[float]:
    """The point of the segment from `inside` to `outside` (rate vectors, both within the rate
    box) furthest along whose period end |ahead + h u| is still within clip: the larger root of
    a quadratic; `inside` itself when even it ends outside (the ball is out of reach)."""
    a0 = [a + h * u for a, u in zip(ahead, inside)]
    d = [h * (w - u) for w, u in zip(outside, inside)]
    qa, qb, qc = _dot(d, d), 2 * _dot(a0, d), _dot(a0, a0) - clip * clip
    if qc > 0 or qa == 0:
        return inside
    lam = min(max((-qb + math.sqrt(max(qb * qb - 4 * qa * qc, 0.0))) / (2 * qa), 0.0), 1.0)
    lam *= 1.0 - 1e-9  # stay strictly inside: the root is rounded
    return [u + lam * (w - u) for u, w in zip(inside, outside)]


def _dot(a: Sequence[float], b: Sequence[float]) -> float:
    return sum(x * y for x, y in zip(a, b))


def _norm(a: Sequence[float]) -> float:
    return math.sqrt(_dot(a, a)) if len(a) > 1 else abs(a[0])

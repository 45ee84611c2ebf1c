"""One-step-ahead reference governor on the offset rate: the execution curvature bound by
construction (plain code, no Drake).

The controller samples every period h [s] and holds its command; the plant applies the command
issued at t_k over [t_{k+L}, t_{k+L+1}), L = `latency_periods` (see there). Within the clip the
applied rate is the command (commands stay within the rate limit, and the end stops lie beyond
the clip), so the offset [mm] moves linearly within each period and

    offset(t_{k+L}) = offset(t_k) + h * sum(in-flight commands)

exactly. The governor bounds each new command so that the offset at the end of the period it
acts over, offset(t_{k+L}) + h u_k, stays within +-offset_clip. By induction the offset stays in
the clip at every period end, hence throughout (it is linear in between), and with it
|kappa| = k_offset (1 + eps) |offset| <= kappa_max for every |eps| <= gain_uncertainty, when there
is no additive curvature disturbance. An offset that starts beyond the clip is driven inward at
the full rate until it is back.
"""

from collections.abc import Sequence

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


def predicted_offset(offset: float, in_flight: Sequence[float], period_s: float) -> float:
    """The offset [mm] when the next command takes effect: the measured offset now plus what the
    commands already issued but not yet applied [mm/s] will move it, one period each."""
    for rate in in_flight:
        offset += rate * period_s
    return offset


def governed_rate(rate: float, offset: float, in_flight: Sequence[float], period_s: float,
                  act: ActuatorModel) -> float:
    """`rate` [mm/s] held to the rate limit and to what keeps the offset within +-offset_clip at
    the end of the period it will act over; beyond the clip, the full rate inward."""
    ahead = predicted_offset(offset, in_flight, period_s)
    clip, rmax = offset_clip(act), act.offset_rate_max
    hi = clamp((clip - ahead) / period_s, rmax)
    lo = clamp((-clip - ahead) / period_s, rmax)
    return min(max(float(rate), lo), hi)

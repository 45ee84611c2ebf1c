"""The one-line notes on stderr about the probe's two curvature bounds, 2-D and 3-D alike: its
limit (kappa_max_per_mm, which no command exceeds) and its trackable bound
(trackable_kappa_per_mm, what plans use unless asked otherwise; planner.probe)."""

import sys

from planner.probe import ProbeModel


def note_planning_bound(kappa_max: float, probe: ProbeModel) -> None:
    """Say which curvature bound [1/mm] a plan uses, and whether the controller can follow it."""
    trackable, limit = probe.trackable_kappa_per_mm, probe.kappa_max_per_mm
    if probe.kappa_bound_name(kappa_max) == "trackable":
        text = (f"planning at kappa_max {kappa_max:.4g} /mm, the probe's trackable bound "
                f"(its limit is {limit:.4g} /mm; --kappa-max sets another)")
    elif kappa_max > probe.robust_kappa_per_mm:
        text = (f"planning at kappa_max {kappa_max:.4g} /mm, above the probe's trackable bound {trackable:.4g} /mm: "
                f"the controller cannot follow such a plan across a +-{probe.gain_uncertainty:.0%} tissue gain")
    else:
        text = (f"planning at kappa_max {kappa_max:.4g} /mm (the probe's trackable bound is {trackable:.4g} /mm, "
                f"its limit {limit:.4g} /mm)")
    print(f"sting-sim: note: {text}", file=sys.stderr)


def note_if_untrackable(peak_kappa: float, probe: ProbeModel) -> None:
    """Warn when a plan's peak curvature [1/mm] is more than the controller can reach in tissue
    gain_uncertainty softer, once its command is clipped for tissue that much stiffer."""
    robust = probe.robust_kappa_per_mm
    if peak_kappa > robust:
        print(f"sting-sim: note: the plan's peak curvature {peak_kappa:.4f} /mm exceeds {robust:.4f} /mm, "
              f"the most the controller can guarantee across a +-{probe.gain_uncertainty:.0%} tissue gain; "
              f"plan at the trackable bound ({probe.trackable_kappa_per_mm:.4g} /mm, the default) for robust "
              "tracking", file=sys.stderr)

"""The probe's limits during execution, and the one rule for a violation: a sample whose
curvature magnitude |kappa| exceeds kappa_max_per_mm, or whose applied offset rate (any offset)
exceeds offset_rate_max_mm_s. Scoring counts violations by it (bound_counts), the runtime monitor
stops a run at the first one (sting_sim.monitor.LimitMonitor) and the pytest helper names it
(sting_sim.testing.assert_within_limits).

Curvature in 1/mm (2-D: the signed kappa; 3-D: the norm of the body-frame vector (kappa1,
kappa2)), offset rates in mm/s, times in s. No Drake here: a log is checked with numpy alone.
"""

from dataclasses import asdict, dataclass

import numpy as np

from planner.probe import ProbeModel

RATE_TOLERANCE = 1e-9  # [mm/s] the applied rate equals the limit when saturated; allow float rounding


def curvature_magnitude(kappa) -> np.ndarray:
    """|kappa| [1/mm] of curvature samples (..., 1) (2-D) or (..., 2) (3-D, the norm of (kappa1,
    kappa2), by np.hypot as scoring takes it)."""
    kappa = np.asarray(kappa, float)
    return np.abs(kappa[..., 0]) if kappa.shape[-1] == 1 else np.hypot(kappa[..., 0], kappa[..., 1])


def kappa_beyond(abs_kappa, probe: ProbeModel) -> np.ndarray:
    """True where |kappa| [1/mm] exceeds the probe's limit kappa_max_per_mm."""
    return np.asarray(abs_kappa) > probe.kappa_max_per_mm


def rate_beyond(abs_rates, probe: ProbeModel) -> np.ndarray:
    """True where an applied |offset rate| [mm/s] exceeds the probe's limit (to RATE_TOLERANCE)."""
    return np.asarray(abs_rates) > probe.offset_rate_max_mm_s + RATE_TOLERANCE


def bound_counts(abs_kappa: np.ndarray, abs_rates: np.ndarray, probe: ProbeModel) -> tuple[int, int]:
    """(kappa violations, offset-rate violations): samples with |kappa| > kappa_max, and rate
    samples (any offset) beyond the rate limit."""
    return int(np.sum(kappa_beyond(abs_kappa, probe))), int(np.sum(rate_beyond(abs_rates, probe)))


@dataclass(frozen=True)
class Violation:
    """The first sample beyond a limit: its index `sample` and time `t` [s], the quantity
    ("|kappa|", "|offset rate|", "|offset rate 1|", ...), its value and the bound it exceeds
    (`bound_name` of the probe file, in `unit`)."""

    t: float
    sample: int
    quantity: str
    value: float
    bound: float
    bound_name: str
    unit: str

    @property
    def message(self) -> str:
        """'|kappa| 0.0100342 /mm > kappa_max 0.01 /mm at sample 165, t = 8.25 s'."""
        value, bound = _distinct(self.value, self.bound)
        return (f"{self.quantity} {value} {self.unit} > {self.bound_name} {bound} {self.unit} "
                f"at sample {self.sample}, t = {self.t:.6g} s")

    def as_dict(self) -> dict:
        return {**asdict(self), "message": self.message}


def _distinct(value: float, bound: float) -> tuple[str, str]:
    """value and bound to 6 significant digits, or as many more as it takes to tell them apart."""
    for digits in range(6, 18):
        a, b = f"{value:.{digits}g}", f"{bound:.{digits}g}"
        if a != b:
            return a, b
    return repr(value), repr(bound)


def first_violation(t, abs_kappa, rates: dict, probe: ProbeModel, first_sample: int = 0) -> Violation | None:
    """The earliest sample (its curvature before its rates, on a tie) beyond the probe's limits,
    or None. t (n,) [s]; abs_kappa (n,) [1/mm]; rates: {quantity name: |rate| samples (n,) [mm/s]};
    samples are numbered from `first_sample`."""
    found = [(np.flatnonzero(kappa_beyond(abs_kappa, probe)), "|kappa|", abs_kappa, probe.kappa_max_per_mm,
              "kappa_max", "/mm")]
    for name, r in rates.items():
        found.append((np.flatnonzero(rate_beyond(r, probe)), name, r, probe.offset_rate_max_mm_s,
                      "offset_rate_max", "mm/s"))
    hits = [(int(idx[0]), order, rest) for order, (idx, *rest) in enumerate(found) if len(idx)]
    if not hits:
        return None
    i, _, (name, values, bound, bound_name, unit) = min(hits, key=lambda h: h[:2])
    return Violation(float(np.asarray(t)[i]), first_sample + i, name, float(np.asarray(values)[i]), float(bound),
                     bound_name, unit)


def log_samples(log) -> tuple[np.ndarray, np.ndarray, dict]:
    """(t, |kappa|, {quantity: |offset rate|}) of a sting_sim.run.SimLog (one offset) or a
    sting_sim.run3d.SimLog3D (two offsets, |kappa| the norm of the curvature vector)."""
    if hasattr(log, "kappa1"):
        return (log.t, curvature_magnitude(np.column_stack([log.kappa1, log.kappa2])),
                {"|offset rate 1|": np.abs(log.offset_rate1), "|offset rate 2|": np.abs(log.offset_rate2)})
    return log.t, np.abs(log.kappa), {"|offset rate|": np.abs(log.offset_rate)}


def violations_in_log(log, probe: ProbeModel) -> tuple[Violation | None, int]:
    """(the first violation of a run's log, or None; how many samples break a limit in all)."""
    t, abs_kappa, rates = log_samples(log)
    beyond = kappa_beyond(abs_kappa, probe)
    for r in rates.values():
        beyond = beyond | rate_beyond(r, probe)
    return first_violation(t, abs_kappa, rates, probe), int(beyond.sum())

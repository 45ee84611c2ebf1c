"""Probe parameters (models/*.toml): geometry, tracking budget and mechanical limits, and the two
curvature bounds that follow: the probe's limit kappa_max_per_mm, which no command exceeds, and
the trackable bound trackable_kappa_per_mm, which plans use unless asked otherwise.

Every parameter in the file carries its source (a citation or "assumed") in a [sources] table.
"""

import math
from dataclasses import dataclass, fields
from pathlib import Path

from planner.errors import InputError
from planner.io import finite_float, read_toml
from planner.limits import MAX_CONTROL_ERROR_MM, MAX_PROBE_DIAMETER_MM, MAX_PROBE_KAPPA_PER_MM

DEFAULT_FEEDBACK_MARGIN = 0.025  # of a probe file without feedback_margin: the bundled scenarios' margin since 0.1


@dataclass(frozen=True)
class ProbeModel:
    """STING probe parameters. Lengths mm, curvature 1/mm, dκ/ds 1/mm², rates per second."""

    name: str
    outer_diameter_mm: float
    control_error_mm: float
    kappa_max_per_mm: float
    dkappa_max_per_mm2: float
    k_offset_per_mm2: float  # κ = k_offset · δ, δ the segment offset [mm]
    offset_max_mm: float
    offset_rate_max_mm_s: float
    speed_mm_s: float  # nominal insertion speed
    gain_uncertainty: float  # |relative error| of k_offset in tissue that control must cover
    feedback_margin: float = DEFAULT_FEEDBACK_MARGIN  # share of the robust curvature kept for feedback

    @property
    def clearance_mm(self) -> float:
        """Required clearance D_c = probe radius + control error [mm]."""
        return self.outer_diameter_mm / 2 + self.control_error_mm

    @property
    def robust_kappa_per_mm(self) -> float:
        """The largest curvature [1/mm] the controller can still reach in tissue gain_uncertainty
        softer, once its command is clipped at kappa_max / (1 + u) for tissue that much stiffer:
        kappa_max (1 - u) / (1 + u)."""
        u = self.gain_uncertainty
        return self.kappa_max_per_mm * (1 - u) / (1 + u)

    @property
    def trackable_kappa_per_mm(self) -> float:
        """The trackable bound [1/mm], what plans use unless asked otherwise: the robust curvature
        less the feedback margin, so that the controller can follow the plan and still correct in
        any tissue within the gain uncertainty (0.0065 /mm for the bundled probe, against its
        mechanical limit kappa_max_per_mm of 0.01 /mm)."""
        return float(f"{self.robust_kappa_per_mm * (1 - self.feedback_margin):.12g}")  # 0.0065, not 0.006500000000000001

    def kappa_bound_name(self, kappa_max: float) -> str:
        """What a planning bound kappa_max [1/mm] is for this probe: 'trackable' (its trackable
        bound), 'probe limit' (its mechanical limit) or 'custom'."""
        if math.isclose(kappa_max, self.trackable_kappa_per_mm, rel_tol=1e-9):
            return "trackable"
        return "probe limit" if math.isclose(kappa_max, self.kappa_max_per_mm, rel_tol=1e-9) else "custom"


_NUMBERS = [f.name for f in fields(ProbeModel) if f.name not in ("name", "feedback_margin")]
_MAXIMA = {"outer_diameter_mm": (MAX_PROBE_DIAMETER_MM, "mm"), "control_error_mm": (MAX_CONTROL_ERROR_MM, "mm"),
           "kappa_max_per_mm": (MAX_PROBE_KAPPA_PER_MM, "/mm")}


def load_probe(path) -> ProbeModel:
    """Read a probe TOML file; raise InputError naming the first problem found."""
    path = Path(path)
    data = read_toml(path, "probe model")
    sources = data.pop("sources", {})
    if not isinstance(sources, dict):
        raise InputError(f"{path}: [sources] must be a table of citations")
    data.pop("schema", None)
    unknown = set(data) - {"name", "feedback_margin", *_NUMBERS}
    if unknown:
        raise InputError(f"{path}: unknown keys {sorted(unknown)}")
    for key in _NUMBERS:
        value = finite_float(data.get(key), f"{path}: {key}")
        if value <= 0:
            raise InputError(f"{path}: {key} must be positive, got {value!r}")
        if key == "gain_uncertainty" and value >= 1:
            raise InputError(f"{path}: gain_uncertainty must be below 1, got {value!r}")
        limit, unit = _MAXIMA.get(key, (math.inf, ""))
        if value > limit:
            raise InputError(f"{path}: {key} {value!r} {unit} is beyond the limit of {limit!r} {unit}")
        if key not in sources:
            raise InputError(f"{path}: {key} has no entry in [sources] (a citation or \"assumed\")")
        data[key] = value
    margin = DEFAULT_FEEDBACK_MARGIN
    if "feedback_margin" in data:
        margin = finite_float(data["feedback_margin"], f"{path}: feedback_margin")
        if not 0 < margin < 1:
            raise InputError(f"{path}: feedback_margin must be between 0 and 1 (a share), got {margin!r}")
        if "feedback_margin" not in sources:
            raise InputError(f"{path}: feedback_margin has no entry in [sources] (a citation or \"assumed\")")
    return ProbeModel(name=str(data.get("name", path.stem)), **{k: data[k] for k in _NUMBERS}, feedback_margin=margin)


def constraints_record(query, probe: ProbeModel) -> dict:
    """The constraints a plan file records, 2-D and 3-D alike (`query` a PlanQuery or
    PlanQuery3D): the bounds planned at, what kappa_max is for this probe (kappa_bound:
    'trackable', 'probe limit' or 'custom') beside the probe's two curvature bounds [1/mm], and
    the parts of D_c [mm]."""
    return {"kappa_max": query.kappa_max, "kappa_bound": probe.kappa_bound_name(query.kappa_max),
            "kappa_trackable": probe.trackable_kappa_per_mm, "kappa_probe_limit": probe.kappa_max_per_mm,
            "dkappa_max": query.dkappa_max, "clearance_mm": query.clearance_mm,
            "probe_diameter_mm": probe.outer_diameter_mm, "control_error_mm": probe.control_error_mm}

"""Probe parameters (models/*.toml): geometry, tracking budget and mechanical limits.

Every parameter in the file carries its source (a citation or "assumed") in a [sources] table.
"""

import math
from dataclasses import dataclass, fields
from pathlib import Path

from planner.errors import InputError
from planner.io import finite_float, read_toml
from planner.limits import MAX_CONTROL_ERROR_MM, MAX_PROBE_DIAMETER_MM, MAX_PROBE_KAPPA_PER_MM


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

    @property
    def clearance_mm(self) -> float:
        """Required clearance D_c = probe radius + control error [mm]."""
        return self.outer_diameter_mm / 2 + self.control_error_mm


_NUMBERS = [f.name for f in fields(ProbeModel) if f.name != "name"]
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
    unknown = set(data) - {"name", *_NUMBERS}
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
    return ProbeModel(name=str(data.get("name", path.stem)), **{k: data[k] for k in _NUMBERS})

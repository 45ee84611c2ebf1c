"""Probe parameters (models/*.toml): geometry, tracking budget and mechanical limits.

Every parameter in the file carries its source (a citation or "assumed") in a [sources] table.
"""

import math
from dataclasses import dataclass, fields
from pathlib import Path

from planner.errors import InputError
from planner.io import read_toml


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


def load_probe(path) -> ProbeModel:
    """Read a probe TOML file; raise InputError naming the first problem found."""
    path = Path(path)
    data = read_toml(path, "probe model")
    sources = data.pop("sources", {})
    data.pop("schema", None)
    unknown = set(data) - {"name", *_NUMBERS}
    if unknown:
        raise InputError(f"{path}: unknown keys {sorted(unknown)}")
    for key in _NUMBERS:
        value = data.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{path}: {key} must be a number, got {value!r}")
        if not math.isfinite(value) or value <= 0 or (key == "gain_uncertainty" and value >= 1):
            raise InputError(f"{path}: {key} must be positive and finite (gain_uncertainty below 1), got {value!r}")
        if key not in sources:
            raise InputError(f"{path}: {key} has no entry in [sources] (a citation or \"assumed\")")
        data[key] = float(value)
    return ProbeModel(name=str(data.get("name", path.stem)), **{k: data[k] for k in _NUMBERS})

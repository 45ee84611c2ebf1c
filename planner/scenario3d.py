"""3-D scenario files (data/scenarios/*3d.toml), the 3-D twin of planner.scenario: read and
type-checked here with its machinery (one-line InputError naming the problem); the query is
validated against its volume and probe by planner.workspace3d. Paths are relative to the file.

    schema = "sting-scenario3d/1"
    name = "default3d"
    volume = "../volumes/mni152_risk.nii.gz"
    probe = "../../models/sting_4mm.toml"
    start = { p = [13.0, -55.0, 71.0], direction = [0.30, 0.54, -0.79], kappa = [0.0, 0.0] }
    target = { p = [28.0, -8.0, 2.0], kappa = [0.0, 0.0] }     # world (RAS) mm, 1/mm
    [cone]       deg (half-angle around the entry-to-target direction), count
    [weights]    alpha, beta, gamma (>= 0, sum 1)
    [solver]     method ("sting", "cubic"), max_order (4..9), optional kappa_max, dkappa_max (default:
                 the probe's trackable bound and its dkappa/ds limit)
    [montecarlo] spreads for the 3-D closed loop, passed through unread
"""

from dataclasses import dataclass, field
from pathlib import Path

from planner.errors import InputError
from planner.scenario import read_scenario_table, read_section, typed_value

SCHEMA = "sting-scenario3d/1"
_TOP = {"schema": str, "name": str, "description": str, "volume": str, "probe": str,
        "start": dict, "target": dict, "cone": dict, "weights": dict, "solver": dict, "montecarlo": dict}
_REQUIRED = ("volume", "start", "target", "cone")
_SECTIONS = {
    "start": {"p": list, "direction": list, "kappa": list},
    "target": {"p": list, "kappa": list},
    "cone": {"deg": float, "count": int},
    "weights": {"alpha": float, "beta": float, "gamma": float},
    "solver": {"method": str, "max_order": int, "kappa_max": float, "dkappa_max": float},
}
_OPTIONAL = {("start", "kappa"), ("target", "kappa"), ("solver", "method"), ("solver", "max_order"),
             ("solver", "kappa_max"), ("solver", "dkappa_max")}


@dataclass(frozen=True)
class Scenario3D:
    """A 3-D scenario as read: where its volume and probe are, and the query's parts (world mm)."""

    name: str
    path: Path | None
    volume_path: Path
    probe_path: Path | None
    start_p: tuple[float, float, float]
    start_direction: tuple[float, float, float]
    start_kappa: tuple[float, float]
    target_p: tuple[float, float, float]
    target_kappa: tuple[float, float]
    cone_deg: float
    count: int
    weights: tuple[float, float, float]
    method: str
    max_order: int
    kappa_max: float | None
    dkappa_max: float | None
    montecarlo: dict = field(default_factory=dict)


def _vector(table, key, n, where, default=None):
    if key not in table:
        return default
    value = table[key]
    if len(value) != n:
        raise InputError(f"{where}.{key} needs {n} numbers, got {len(value)}")
    return tuple(typed_value(v, float, f"{where}.{key}") for v in value)


def load_scenario_3d(path) -> Scenario3D:
    """Read and type-check a 3-D scenario TOML file."""
    path = Path(path)
    data = read_scenario_table(path, SCHEMA, _TOP, _REQUIRED)
    start, target, cone, weights, solver = (read_section(data, k, path, _SECTIONS, _OPTIONAL)
                                            for k in ("start", "target", "cone", "weights", "solver"))
    return Scenario3D(
        name=data.get("name", path.stem), path=path, volume_path=(path.parent / data["volume"]).resolve(),
        probe_path=(path.parent / data["probe"]).resolve() if "probe" in data else None,
        start_p=_vector(start, "p", 3, f"{path}: start"), start_direction=_vector(start, "direction", 3, f"{path}: start"),
        start_kappa=_vector(start, "kappa", 2, f"{path}: start", (0.0, 0.0)),
        target_p=_vector(target, "p", 3, f"{path}: target"),
        target_kappa=_vector(target, "kappa", 2, f"{path}: target", (0.0, 0.0)),
        cone_deg=cone["deg"], count=cone["count"],
        weights=(weights.get("alpha", 1 / 3), weights.get("beta", 1 / 3), weights.get("gamma", 1 / 3)),
        method=solver.get("method", "sting"), max_order=solver.get("max_order", 7),
        kappa_max=solver.get("kappa_max"), dkappa_max=solver.get("dkappa_max"),
        montecarlo=dict(data.get("montecarlo", {})))

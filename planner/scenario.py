"""Scenario files (data/scenarios/*.toml): read and type-checked here, raising InputError with
one line that names the problem; the query they describe is validated against its map and probe
by planner.workspace. Paths inside a scenario are relative to the scenario file.

    schema = "sting-scenario/1"
    name = "default"
    map = "../maps/mni_coronal_y-8.png"
    probe = "../../models/sting_4mm.toml"
    start = { x = 120.0, y = 160.0, theta = -1.6, kappa = 0.0 }   # mm, mm, rad, 1/mm
    target = { x = 110.0, y = 100.0, kappa = 0.0 }
    [fan]        theta_min, theta_max [rad], count, optional arrival_kappas [1/mm]
    [weights]    alpha, beta, gamma (>= 0, sum 1)
    [solver]     method ("sting", "paper", "thompson", "cubic"), optimizer ("batched", "slsqp"), max_order (4..9),
                 optional kappa_max and dkappa_max overriding the probe's trackable bound and its
                 dkappa/ds limit
    [montecarlo] spreads for `sting-sim montecarlo`, passed through unread (sting_sim checks them)
"""

from dataclasses import dataclass, field
from pathlib import Path

from planner.errors import InputError
from planner.fan import PlanQuery
from planner.io import finite_float, read_toml
from planner.limits import MAX_HEADINGS, check_at_most
from planner.probe import ProbeModel

_TOP = {"schema": str, "name": str, "description": str, "map": str, "probe": str,
        "start": dict, "target": dict, "fan": dict, "weights": dict, "solver": dict, "montecarlo": dict}
_REQUIRED = ("map", "start", "target", "fan")
_SECTIONS = {
    "start": {"x": float, "y": float, "theta": float, "kappa": float},
    "target": {"x": float, "y": float, "kappa": float},
    "fan": {"theta_min": float, "theta_max": float, "count": int, "arrival_kappas": list},
    "weights": {"alpha": float, "beta": float, "gamma": float},
    "solver": {"method": str, "optimizer": str, "max_order": int, "kappa_max": float, "dkappa_max": float},
}
_OPTIONAL = {("fan", "arrival_kappas"), ("solver", "method"), ("solver", "optimizer"), ("solver", "max_order"),
             ("solver", "kappa_max"), ("solver", "dkappa_max")}
SCHEMA = "sting-scenario/1"


@dataclass(frozen=True)
class Scenario:
    """A scenario as read: where its map and probe are, and the query (before overrides)."""

    name: str
    path: Path | None
    map_path: Path
    probe_path: Path | None
    start: tuple[float, float, float, float]
    target: tuple[float, float, float]
    thetas: tuple[float, ...]
    weights: tuple[float, float, float]
    arrival_kappas: tuple[float, ...] | None
    method: str
    optimizer: str
    max_order: int
    kappa_max: float | None
    dkappa_max: float | None
    montecarlo: dict = field(default_factory=dict)


def typed_value(value, kind, where):
    if kind is float:
        return finite_float(value, where)
    if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
        raise InputError(f"{where} must be an integer, got {value!r}")
    if not isinstance(value, kind):
        raise InputError(f"{where} must be a {kind.__name__}, got {value!r}")
    return value


def read_section(data, name, src, sections=None, optional=None):
    """Table `name` of a scenario, type-checked against `sections` (default: the 2-D scenario's),
    every key required unless listed in `optional` (weights are all optional)."""
    sections, optional = sections or _SECTIONS, _OPTIONAL if optional is None else optional
    table = data.get(name, {})
    spec = sections[name]
    unknown = set(table) - set(spec)
    if unknown:
        raise InputError(f"{src}: unknown key(s) {sorted(unknown)} in [{name}]; allowed: {sorted(spec)}")
    out = {}
    for key, kind in spec.items():
        if key not in table:
            if (name, key) not in optional and name != "weights":
                raise InputError(f"{src}: [{name}] is missing '{key}'")
            continue
        out[key] = typed_value(table[key], kind, f"{src}: {name}.{key}")
    return out


def linspace_thetas(theta_min: float, theta_max: float, count: int) -> tuple[float, ...]:
    """count headings from theta_min to theta_max inclusive [rad]; rejects empty or reversed."""
    if count < 1:
        raise InputError(f"the heading count must be at least 1, got {count}")
    check_at_most("the heading count", count, MAX_HEADINGS)
    if theta_max < theta_min or (theta_max == theta_min and count > 1):
        raise InputError(f"heading range {theta_min}:{theta_max} is empty or reversed")
    if count == 1:
        return (float(theta_min),)
    step = (theta_max - theta_min) / (count - 1)
    return tuple(theta_min + i * step for i in range(count))


SCHEMAS = {"sting-scenario/1": "`sting-sim plan`", "sting-scenario3d/1": "`sting-sim plan3d`"}


def read_scenario_table(path: Path, schema: str, top: dict, required) -> dict:
    """A scenario file's TOML table with its schema (else naming the command for the schema it
    has), its top-level keys and their types, and its required keys checked (InputError)."""
    data = read_toml(path, "scenario")
    if data.get("schema", schema) != schema:
        other = SCHEMAS.get(data["schema"]) if isinstance(data["schema"], str) else None
        hint = f"; it is a scenario for {other}" if other else ""
        raise InputError(f"{path}: schema must be {schema!r}, got {data['schema']!r}{hint}")
    unknown = set(data) - set(top)
    if unknown:
        raise InputError(f"{path}: unknown key(s) {sorted(unknown)}; allowed: {sorted(top)}")
    for key, kind in top.items():
        if key in data:
            typed_value(data[key], kind, f"{path}: {key}")
    for key in required:
        if key not in data:
            raise InputError(f"{path}: missing '{key}'")
    return data


def load_scenario(path) -> Scenario:
    """Read and type-check a scenario TOML file (the query's semantic checks happen in planner.workspace)."""
    path = Path(path)
    data = read_scenario_table(path, SCHEMA, _TOP, _REQUIRED)
    start, target, fan = (read_section(data, k, path) for k in ("start", "target", "fan"))
    weights, solver = read_section(data, "weights", path), read_section(data, "solver", path)
    kappas = fan.get("arrival_kappas")
    if kappas is not None:
        kappas = tuple(typed_value(k, float, f"{path}: fan.arrival_kappas") for k in kappas)
        if not kappas:
            raise InputError(f"{path}: fan.arrival_kappas is empty")
    w = (weights.get("alpha", 1 / 3), weights.get("beta", 1 / 3), weights.get("gamma", 1 / 3))
    return Scenario(
        name=data.get("name", path.stem), path=path,
        map_path=(path.parent / data["map"]).resolve(),
        probe_path=(path.parent / data["probe"]).resolve() if "probe" in data else None,
        start=(start["x"], start["y"], start["theta"], start["kappa"]),
        target=(target["x"], target["y"], target["kappa"]),
        thetas=linspace_thetas(fan["theta_min"], fan["theta_max"], fan["count"]),
        weights=w, arrival_kappas=kappas, method=solver.get("method", "sting"),
        optimizer=solver.get("optimizer", "batched"),
        max_order=solver.get("max_order", 7), kappa_max=solver.get("kappa_max"),
        dkappa_max=solver.get("dkappa_max"), montecarlo=dict(data.get("montecarlo", {})))


def build_query(scenario: Scenario, probe: ProbeModel) -> PlanQuery:
    """The plan query of a scenario: the probe's trackable bound and its dkappa/ds limit unless
    the scenario sets kappa_max or dkappa_max."""
    return PlanQuery(
        start=scenario.start, target=scenario.target, thetas=scenario.thetas,
        kappa_max=scenario.kappa_max if scenario.kappa_max is not None else probe.trackable_kappa_per_mm,
        dkappa_max=scenario.dkappa_max if scenario.dkappa_max is not None else probe.dkappa_max_per_mm2,
        clearance_mm=probe.clearance_mm, weights=scenario.weights,
        arrival_kappas=scenario.arrival_kappas, method=scenario.method, optimizer=scenario.optimizer,
        max_order=scenario.max_order)

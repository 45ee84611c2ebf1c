"""The planning library's front door: a Workspace (risk map, probe, clearance field, built once)
and `plan(query, workspace)`, which validates what it is given and raises InputError.

    from planner import Workspace, plan
    ws = Workspace.from_scenario("default")            # or Workspace(riskmap, probe)
    result = plan(ws.query(target=(115.0, 92.0, 0.0)), ws)

Poses are in the world frame of `planner.frame` (mm, rad, 1/mm).
"""

import math
import numbers
from collections.abc import Mapping, Set
from dataclasses import dataclass, fields, replace

from planner.bundled import DEFAULT_PROBE, resolve_scenario
from planner.cspace import ClearanceField, build_clearance_field
from planner.errors import InputError
from planner.io import as_path, check_weights, short_repr
from planner.limits import MAX_ANGLE_RAD, MAX_BATCH_CANDIDATES
from planner.fan import PlanQuery, PlanResult, plan_fan, plan_fans
from planner.names import METHODS, OPTIMIZERS
from planner.probe import ProbeModel, load_probe
from planner.riskmap import RiskMap, load_riskmap
from planner.scenario import Scenario, build_query, linspace_thetas, load_scenario

MAX_CANDIDATES = 10_000  # headings x arrival curvatures in one fan
MAX_ORDERS = (4, 9)  # the curvature polynomial's order range for the obstacle optimisation
DEFAULT_FAN_COUNT = 61
DEFAULT_FAN_HALF_WIDTH = 0.6  # rad either side of the chord direction, without a scenario


@dataclass(frozen=True)
class Workspace:
    """A risk map, the probe and the clearance field D_c = probe.clearance_mm built on the map
    (once), plus the scenario it came from, if any. Every query planned in it uses that D_c."""

    riskmap: RiskMap
    probe: ProbeModel
    field: ClearanceField
    scenario: Scenario | None = None

    def __init__(self, riskmap: RiskMap, probe: ProbeModel, scenario: Scenario | None = None):
        if not isinstance(riskmap, RiskMap) or not isinstance(probe, ProbeModel):
            raise InputError("Workspace needs a RiskMap and a ProbeModel (see load_riskmap, load_probe)")
        check_probe(probe, "Workspace")
        if scenario is not None and not isinstance(scenario, Scenario):
            raise InputError(f"Workspace's scenario must be a Scenario (see load_scenario), got {type(scenario).__name__}")
        object.__setattr__(self, "riskmap", riskmap)
        object.__setattr__(self, "probe", probe)
        object.__setattr__(self, "field", build_clearance_field(riskmap, probe.clearance_mm))
        object.__setattr__(self, "scenario", scenario)

    @classmethod
    def from_scenario(cls, name_or_path, map_path=None, probe_path=None) -> "Workspace":
        """The workspace of a scenario file or of a bundled scenario by name ('default', 'left',
        'paper'), optionally with another map or probe file."""
        scenario = load_scenario(resolve_scenario(name_or_path))
        if map_path is not None:
            scenario = replace(scenario, map_path=as_path(map_path, "map_path"))
        probe = load_probe(as_path(probe_path, "probe_path") if probe_path is not None
                           else scenario.probe_path or DEFAULT_PROBE)
        return cls(load_riskmap(scenario.map_path), probe, scenario)

    @classmethod
    def from_files(cls, map_path, probe_path=None) -> "Workspace":
        """A workspace without a scenario: a risk-map PNG and a probe TOML (default: the bundled one)."""
        probe = DEFAULT_PROBE if probe_path is None else as_path(probe_path, "probe_path")
        return cls(load_riskmap(as_path(map_path, "map_path")), load_probe(probe))

    @property
    def name(self) -> str:
        if self.scenario is not None:
            return self.scenario.name
        return self.riskmap.path.stem if self.riskmap.path else "map"

    def query(self, **changes) -> PlanQuery:
        """A validated query: the scenario's, with any PlanQuery field replaced by `changes`
        (None values are ignored). Without a scenario, `start` and `target` are required and the
        fan defaults to 61 headings within 0.6 rad of the chord direction."""
        unknown = set(changes) - {f.name for f in fields(PlanQuery)} - {"clearance_mm"}
        if unknown:
            raise InputError(f"unknown query field(s) {sorted(unknown)}")
        changes = {k: v for k, v in changes.items() if v is not None}
        if "clearance_mm" in changes:
            raise InputError("the clearance is the workspace's (probe radius + control error); "
                             "make a Workspace with another probe to change it")
        if self.scenario is not None:
            base = build_query(self.scenario, self.probe)
        else:
            if "start" not in changes or "target" not in changes:
                raise InputError("a workspace without a scenario needs start and target")
            changes["start"], changes["target"] = _start(changes["start"]), _target(changes["target"])
            base = PlanQuery(start=changes["start"], target=changes["target"], thetas=(0.0,),
                             kappa_max=self.probe.trackable_kappa_per_mm, dkappa_max=self.probe.dkappa_max_per_mm2,
                             clearance_mm=self.probe.clearance_mm)
            if "thetas" not in changes:
                changes["thetas"] = _chord_fan(changes["start"], changes["target"])
        return self.validate(replace(base, **changes))

    def validate(self, query: PlanQuery) -> PlanQuery:
        """Raise InputError naming the first problem of `query` in this workspace; return it
        with its numbers as floats and tuples."""
        if not isinstance(query, PlanQuery):
            raise InputError(f"plan needs a PlanQuery (from Workspace.query), got {type(query).__name__}")
        query = _normalised(query)
        _check_settings(query)
        check_common(query, self.probe, self.field.clearance_mm)
        for name, (x, y), kappa in (("start", query.start[:2], query.start[3]),
                                    ("target", query.target[:2], query.target[2])):
            self._check_point(name, x, y)
            if abs(kappa) > query.kappa_max:
                raise InputError(f"{name} curvature {kappa:g} /mm exceeds kappa_max {query.kappa_max:g} /mm")
        return query

    def _check_point(self, name: str, x: float, y: float) -> None:
        grid = self.riskmap.grid
        if not grid.contains(x, y):
            raise InputError(f"{name} ({x:g}, {y:g}) mm is outside the map "
                             f"(0..{grid.width_mm:g} x 0..{grid.height_mm:g} mm)")
        clearance = float(self.field.certified_distance_at(x, y))
        if clearance < self.field.clearance_mm:
            row, col = grid.pixel_index(x, y)
            where = "inside an obstacle (Avoid)" if self.riskmap.avoid[row, col] else "too close to Avoid"
            raise InputError(f"{name} ({x:g}, {y:g}) mm is {where}: clearance {clearance:.2f} mm "
                             f"< required {self.field.clearance_mm:g} mm")


def plan(query: PlanQuery, workspace: Workspace, cost=None) -> PlanResult:
    """Plan the fan of `query` in `workspace` (paper section III), after validating both; in 3-D
    for a Workspace3D and its PlanQuery3D (planner.fan3d.plan_fan_3d). Raises InputError for a
    bad query; a query with no feasible candidate is a result with `selected` None, not an error."""
    if not isinstance(workspace, Workspace):
        from planner.workspace3d import Workspace3D  # here, and only off the 2-D path: it builds on this module

        if not isinstance(workspace, Workspace3D):
            raise InputError(f"plan needs a Workspace or a Workspace3D, got {type(workspace).__name__}")
        from planner.fan3d import plan_fan_3d

        return plan_fan_3d(workspace.validate(query), workspace.volume, workspace.field)
    query = workspace.validate(query)
    return plan_fan(query, workspace.riskmap, workspace.field, cost)


def plan_many(queries, workspace: Workspace) -> list[PlanResult]:
    """Plan several queries in one workspace (e.g. one per entry point), after validating each;
    results in the order of `queries`. Their candidates are solved, evaluated and deformed
    together (see planner.fan.plan_fans), which is much faster than one plan() each. 2-D only."""
    if not isinstance(workspace, Workspace):
        raise InputError(f"plan_many needs a 2-D Workspace, got {type(workspace).__name__} "
                         "(plan a 3-D query with plan)")
    if isinstance(queries, (PlanQuery, str, bytes, Mapping)) or not hasattr(queries, "__iter__"):
        raise InputError(f"plan_many needs a list of PlanQuery (from Workspace.query), got {type(queries).__name__}")
    checked = [workspace.validate(q) for q in queries]
    if not checked:
        return []
    total = sum(len(q.thetas) * len(q.arrival_kappas or (0,)) for q in checked)
    if total > MAX_BATCH_CANDIDATES:
        raise InputError(f"plan_many has {len(checked)} queries with {total} candidates in all; "
                         f"the limit is {MAX_BATCH_CANDIDATES}")
    return plan_fans(checked, workspace.riskmap, workspace.field)


def check_probe(probe: ProbeModel, who: str) -> None:
    """InputError unless every number of `probe` is positive and finite (a ProbeModel made by hand
    has not been through load_probe's checks)."""
    for f in fields(ProbeModel):
        value = getattr(probe, f.name)
        if f.name != "name" and (isinstance(value, bool) or not isinstance(value, numbers.Real)
                                 or not (math.isfinite(value) and value > 0)):
            raise InputError(f"{who}'s probe {probe.name!r}: {f.name} must be a positive finite number, got {value!r}")
    for share in ("gain_uncertainty", "feedback_margin"):
        if not getattr(probe, share) < 1:
            raise InputError(f"{who}'s probe {probe.name!r}: {share} must be below 1, got {getattr(probe, share)!r}")


def check_common(q, probe: ProbeModel, field_clearance_mm: float) -> None:
    """The checks a 2-D and a 3-D query share: max_order's range, eq. 10 weights, the bounds
    against the probe's, and the clearance of the workspace's field."""
    if not MAX_ORDERS[0] <= q.max_order <= MAX_ORDERS[1]:
        raise InputError(f"max_order must be between {MAX_ORDERS[0]} and {MAX_ORDERS[1]}, got {q.max_order}")
    check_weights(q.weights)
    check_limits(q, probe)
    if q.clearance_mm != field_clearance_mm:
        raise InputError(f"the query's clearance {q.clearance_mm:g} mm differs from the workspace's "
                         f"field ({field_clearance_mm:g} mm); build the query from the workspace")


def _chord_fan(start, target) -> tuple[float, ...]:
    chord = math.atan2(float(target[1]) - float(start[1]), float(target[0]) - float(start[0]))
    return linspace_thetas(chord - DEFAULT_FAN_HALF_WIDTH, chord + DEFAULT_FAN_HALF_WIDTH, DEFAULT_FAN_COUNT)


def as_numbers(value, count, what) -> tuple[float, ...]:
    """`value` as a tuple of `count` finite floats (count None: any length), or InputError."""
    try:
        if isinstance(value, (str, bytes, Mapping, Set)):  # characters, keys or an unordered set: no sequence
            raise TypeError
        items = tuple(value)
    except TypeError:
        raise InputError(f"{what} must be a sequence of numbers, got {short_repr(value)}") from None
    if count is not None and len(items) != count:
        raise InputError(f"{what} needs {count} numbers, got {len(items)}")
    out = []
    for v in items:
        if isinstance(v, (bool, str, bytes)) or not isinstance(v, (int, float)) and not hasattr(v, "__float__"):
            raise InputError(f"{what} must hold numbers, got {short_repr(v)}")
        try:
            f = float(v)
        except (OverflowError, TypeError, ValueError):
            raise InputError(f"{what}: {short_repr(v)} is not a finite number") from None
        if not math.isfinite(f):
            raise InputError(f"{what} has a NaN or infinite value")
        out.append(f)
    return tuple(out)


def _normalised(q: PlanQuery) -> PlanQuery:
    kappas = None if q.arrival_kappas is None else as_numbers(q.arrival_kappas, None, "arrival_kappas")
    (kappa_max, dkappa_max, clearance) = as_numbers((q.kappa_max, q.dkappa_max, q.clearance_mm), 3,
                                                  "kappa_max, dkappa_max and clearance_mm")
    if isinstance(q.max_order, bool) or not isinstance(q.max_order, numbers.Integral):  # numpy ints too
        raise InputError(f"max_order must be an integer, got {q.max_order!r}")
    return replace(q, start=_start(q.start), target=_target(q.target), thetas=as_numbers(q.thetas, None, "thetas"),
                   weights=as_numbers(q.weights, 3, "weights (alpha, beta, gamma)"), arrival_kappas=kappas,
                   kappa_max=kappa_max, dkappa_max=dkappa_max, clearance_mm=clearance, max_order=int(q.max_order))


def _start(value) -> tuple[float, ...]:
    return as_numbers(value, 4, "start (x, y, theta, kappa)")


def _target(value) -> tuple[float, ...]:
    return as_numbers(value, 3, "target (x, y, kappa)")


def _check_settings(q: PlanQuery) -> None:
    if q.method not in METHODS:
        raise InputError(f"unknown method {q.method!r}; choose from {', '.join(METHODS)}")
    if q.optimizer not in OPTIMIZERS:
        raise InputError(f"unknown optimizer {q.optimizer!r}; choose from {', '.join(OPTIMIZERS)}")
    if not q.thetas:
        raise InputError("the heading range is empty")
    if any(b < a for a, b in zip(q.thetas, q.thetas[1:])):
        raise InputError("the heading range is reversed")
    if max(abs(q.start[2]), abs(q.thetas[0]), abs(q.thetas[-1])) > MAX_ANGLE_RAD:
        raise InputError(f"headings must lie within +-{MAX_ANGLE_RAD:g} rad, got start {q.start[2]:g}, "
                         f"thetas {q.thetas[0]:g}..{q.thetas[-1]:g}")
    if q.start[:2] == q.target[:2]:
        raise InputError(f"start and target are the same point ({q.start[0]:g}, {q.start[1]:g}) mm")
    if q.arrival_kappas is not None and not q.arrival_kappas:
        raise InputError("arrival_kappas is empty (use None for the target's curvature)")
    count = len(q.thetas) * len(q.arrival_kappas or (0,))
    if count > MAX_CANDIDATES:
        raise InputError(f"the fan has {count} candidates; the limit is {MAX_CANDIDATES}")


def check_limits(q: PlanQuery, probe: ProbeModel) -> None:
    """The bounds must be positive and within the probe's: a looser bound would mark paths the
    probe cannot follow as feasible."""
    if q.kappa_max <= 0 or q.dkappa_max <= 0:
        raise InputError("kappa_max and dkappa_max must be positive")
    if q.kappa_max > probe.kappa_max_per_mm:
        raise InputError(f"kappa_max {q.kappa_max:g} /mm exceeds the probe's limit "
                         f"{probe.kappa_max_per_mm:g} /mm ({probe.name})")
    if q.dkappa_max > probe.dkappa_max_per_mm2:
        raise InputError(f"dkappa_max {q.dkappa_max:g} /mm^2 exceeds the probe's limit "
                         f"{probe.dkappa_max_per_mm2:g} /mm^2 ({probe.name})")
    for k in getattr(q, "arrival_kappas", None) or ():  # a 3-D query has none
        if abs(k) > q.kappa_max:
            raise InputError(f"arrival curvature {k:g} /mm exceeds kappa_max {q.kappa_max:g} /mm")

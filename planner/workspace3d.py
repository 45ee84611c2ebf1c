"""The 3-D front door: a Workspace3D (risk volume, probe, 3-D clearance field, built once) whose
queries `planner.plan` validates and plans, as it does 2-D ones.

    from planner import Workspace3D, plan
    ws = Workspace3D.from_scenario("default3d")
    result = plan(ws.query(cone_deg=10.0, count=61), ws)

World frame of the volume's NIfTI affine (RAS, mm); curvatures in 1/mm.
"""

import math
import numbers
from dataclasses import dataclass, fields, replace

import numpy as np

from planner.bundled import DEFAULT_PROBE, resolve_scenario
from planner.cspace3d import ClearanceField3D, build_clearance_field_3d
from planner.errors import InputError
from planner.fan3d import METHODS_3D, PlanQuery3D, cone_directions
from planner.io import as_path
from planner.path3d import check_direction, check_frame, frame_from_tangent
from planner.probe import ProbeModel, load_probe
from planner.scenario3d import Scenario3D, load_scenario_3d
from planner.volume import RiskVolume, load_risk_volume
from planner.workspace import as_numbers, check_common, check_probe

MAX_DIRECTIONS = 2000  # arrival directions in one 3-D fan: each costs a 3-D integration per iteration
MAX_CONE_DEG = 90.0
DEFAULT_CONE_DEG, DEFAULT_COUNT = 15.0, 121
QUERY_SHORTCUTS = {"start_direction", "cone_deg", "count"}  # query() arguments that are not PlanQuery3D fields


@dataclass(frozen=True)
class Workspace3D:
    """A risk volume, the probe and the 3-D clearance field D_c = probe.clearance_mm (built once),
    plus the scenario it came from, if any."""

    volume: RiskVolume
    probe: ProbeModel
    field: ClearanceField3D
    scenario: Scenario3D | None = None

    def __init__(self, volume: RiskVolume, probe: ProbeModel, scenario: Scenario3D | None = None):
        if not isinstance(volume, RiskVolume) or not isinstance(probe, ProbeModel):
            raise InputError("Workspace3D needs a RiskVolume and a ProbeModel (see load_risk_volume, load_probe)")
        check_probe(probe, "Workspace3D")
        if scenario is not None and not isinstance(scenario, Scenario3D):
            raise InputError(f"Workspace3D's scenario must be a Scenario3D (see load_scenario_3d), got "
                             f"{type(scenario).__name__}")
        object.__setattr__(self, "volume", volume)
        object.__setattr__(self, "probe", probe)
        object.__setattr__(self, "field", build_clearance_field_3d(volume, probe.clearance_mm))
        object.__setattr__(self, "scenario", scenario)

    @classmethod
    def from_scenario(cls, name_or_path, volume_path=None, probe_path=None) -> "Workspace3D":
        """The workspace of a 3-D scenario file or bundled name ('default3d'), optionally with
        another volume or probe file."""
        scenario = load_scenario_3d(resolve_scenario(name_or_path))
        if volume_path is not None:
            scenario = replace(scenario, volume_path=as_path(volume_path, "volume_path"))
        probe = load_probe(as_path(probe_path, "probe_path") if probe_path is not None
                           else scenario.probe_path or DEFAULT_PROBE)
        return cls(load_risk_volume(scenario.volume_path), probe, scenario)

    @classmethod
    def from_files(cls, volume_path, probe_path=None) -> "Workspace3D":
        """A workspace without a scenario: a risk volume (NIfTI) and a probe TOML (default: bundled)."""
        probe = DEFAULT_PROBE if probe_path is None else as_path(probe_path, "probe_path")
        return cls(load_risk_volume(as_path(volume_path, "volume_path")), load_probe(probe))

    @property
    def name(self) -> str:
        if self.scenario is not None:
            return self.scenario.name
        return self.volume.path.name.split(".")[0] if self.volume.path else "volume"

    def query(self, **changes) -> PlanQuery3D:
        """A validated query: the scenario's, with PlanQuery3D fields replaced by `changes` (None
        values ignored). Also accepted: start_direction (3,) (then R0 = frame_from_tangent: N1 the
        world axis least aligned with it), cone_deg and count (the fan's cone around the
        entry-to-target direction). Without a scenario, start_p, start_direction and target_p
        are required; the cone defaults to 15 deg with 121 directions."""
        allowed = {f.name for f in fields(PlanQuery3D)} | QUERY_SHORTCUTS
        unknown = set(changes) - allowed
        if unknown:
            raise InputError(f"unknown query field(s) {sorted(unknown)}; allowed: {sorted(allowed - {'clearance_mm'})}")
        changes = {k: v for k, v in changes.items() if v is not None}
        if "clearance_mm" in changes:
            raise InputError("the clearance is the workspace's (probe radius + control error); "
                             "make a Workspace3D with another probe to change it")
        sc = self.scenario
        if sc is None and not {"start_p", "target_p"} <= set(changes):
            raise InputError("a 3-D workspace without a scenario needs start_p, start_direction and target_p")
        start_p = as_numbers(changes.pop("start_p", sc.start_p if sc else None), 3, "start point (x, y, z)")
        target_p = as_numbers(changes.pop("target_p", sc.target_p if sc else None), 3, "target point (x, y, z)")
        direction = changes.pop("start_direction", sc.start_direction if sc else None)
        if direction is None and "start_R" not in changes:
            raise InputError("a 3-D query needs the insertion direction (start_direction) or a start frame start_R")
        cone = as_numbers((changes.pop("cone_deg", sc.cone_deg if sc else DEFAULT_CONE_DEG),), 1, "cone half-angle [deg]")[0]
        count = changes.pop("count", sc.count if sc else DEFAULT_COUNT)
        start_R = changes.pop("start_R", None)
        if start_R is None:
            start_R = frame_from_tangent(check_direction(as_numbers(direction, 3, "start direction"), "start direction"))
        if "directions" not in changes:
            for name, p in (("start", start_p), ("target", target_p)):
                self._check_point(name, p)  # before the cone: a far-off point would overflow its chord
            changes["directions"] = _cone(start_p, target_p, cone, count)
        base = PlanQuery3D(
            start_p=start_p, start_R=tuple(map(tuple, np.asarray(start_R, float))),
            start_kappa=sc.start_kappa if sc else (0.0, 0.0), target_p=target_p,
            target_kappa=sc.target_kappa if sc else (0.0, 0.0), directions=(),
            kappa_max=sc.kappa_max if sc and sc.kappa_max is not None else self.probe.trackable_kappa_per_mm,
            dkappa_max=sc.dkappa_max if sc and sc.dkappa_max is not None else self.probe.dkappa_max_per_mm2,
            clearance_mm=self.probe.clearance_mm, weights=sc.weights if sc else (1 / 3, 1 / 3, 1 / 3),
            method=sc.method if sc else "sting", max_order=sc.max_order if sc else 7)
        return self.validate(replace(base, **changes))

    def validate(self, query: PlanQuery3D) -> PlanQuery3D:
        """Raise InputError naming the first problem of `query` in this workspace; return it with
        its numbers as floats and tuples and its directions normalised."""
        if not isinstance(query, PlanQuery3D):
            raise InputError(f"a 3-D plan needs a PlanQuery3D (from Workspace3D.query), got {type(query).__name__}")
        q = _normalised(query)
        if q.method not in METHODS_3D:
            raise InputError(f"unknown 3-D method {q.method!r}; choose from {', '.join(METHODS_3D)}")
        check_common(q, self.probe, self.field.clearance_mm)
        if q.start_p == q.target_p:
            raise InputError(f"start and target are the same point {q.start_p} mm")
        for name, p, kappa in (("start", q.start_p, q.start_kappa), ("target", q.target_p, q.target_kappa)):
            self._check_point(name, p)
            if math.hypot(*kappa) > q.kappa_max:
                raise InputError(f"{name} curvature |{kappa}| exceeds kappa_max {q.kappa_max:g} /mm")
        return q

    def _check_point(self, name: str, p) -> None:
        grid = self.volume.grid
        point = np.array([p], float)
        if not grid.contains(point)[0]:
            lo, hi = grid.voxel_to_world(np.zeros((1, 3)))[0], grid.voxel_to_world(np.array([grid.shape]) - 1.0)[0]
            raise InputError(f"{name} {_mm(p)} mm is outside the volume (voxel centres from {_mm(lo)} to {_mm(hi)} mm)")
        clearance = float(self.field.certified_distance_at(point)[0])
        if clearance < self.field.clearance_mm:
            voxel = tuple(np.rint(grid.world_to_voxel(point)[0]).astype(int))
            where = "inside an obstacle (Avoid)" if self.volume.avoid[voxel] else "too close to Avoid"
            raise InputError(f"{name} {_mm(p)} mm is {where}: clearance {clearance:.2f} mm "
                             f"< required {self.field.clearance_mm:g} mm")


def _mm(p) -> str:
    return "(" + ", ".join(f"{v:g}" for v in p) + ")"


def _cone(start_p, target_p, cone_deg: float, count) -> tuple:
    """The fan's arrival directions: `count` in a cone of half-angle cone_deg around the chord."""
    if isinstance(count, bool) or not isinstance(count, numbers.Integral) or not 1 <= count <= MAX_DIRECTIONS:
        raise InputError(f"the direction count must be an integer from 1 to {MAX_DIRECTIONS}, got {count!r}")
    if not 0 < cone_deg <= MAX_CONE_DEG:
        raise InputError(f"the cone half-angle must be in (0, {MAX_CONE_DEG:g}] deg, got {cone_deg:g}")
    chord = np.subtract(target_p, start_p)
    if not np.any(chord):
        raise InputError(f"start and target are the same point {tuple(start_p)} mm")
    return tuple(map(tuple, cone_directions(chord, math.radians(cone_deg), int(count))))


def _normalised(q: PlanQuery3D) -> PlanQuery3D:
    kappa_max, dkappa_max, clearance = as_numbers((q.kappa_max, q.dkappa_max, q.clearance_mm), 3,
                                                "kappa_max, dkappa_max and clearance_mm")
    if isinstance(q.max_order, bool) or not isinstance(q.max_order, numbers.Integral):
        raise InputError(f"max_order must be an integer, got {q.max_order!r}")
    try:
        directions = [check_direction(as_numbers(d, 3, "an arrival direction"), "an arrival direction")
                      for d in q.directions]
    except TypeError:
        raise InputError("directions must be a sequence of (x, y, z) vectors") from None
    if not directions:
        raise InputError("the fan has no arrival direction")
    if len(directions) > MAX_DIRECTIONS:
        raise InputError(f"the fan has {len(directions)} directions; the limit is {MAX_DIRECTIONS}")
    try:
        rows = [as_numbers(r, 3, "start frame row") for r in q.start_R]
    except TypeError:
        raise InputError("start_R must be a 3x3 matrix") from None
    R = check_frame(np.array(rows, float) if len(rows) == 3 else np.zeros((len(rows), 3)))
    return replace(q, start_p=as_numbers(q.start_p, 3, "start point"), start_R=tuple(map(tuple, R)),
                   start_kappa=as_numbers(q.start_kappa, 2, "start curvature (kappa1, kappa2)"),
                   target_p=as_numbers(q.target_p, 3, "target point"),
                   target_kappa=as_numbers(q.target_kappa, 2, "target curvature (kappa1, kappa2)"),
                   directions=tuple(map(tuple, directions)), weights=as_numbers(q.weights, 3, "weights (alpha, beta, gamma)"),
                   kappa_max=kappa_max, dkappa_max=dkappa_max, clearance_mm=clearance, max_order=int(q.max_order))

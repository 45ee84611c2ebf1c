"""Closed-loop checks for your own tests: follow a plan with chosen disturbances, then assert that
the probe stayed within its curvature and offset-rate limits (the rule of sting_sim.bounds, the
one scoring counts by).

With sting-sim installed, pytest loads its plugin (sting_sim.pytest_plugin, a `pytest11` entry
point), whose fixture `sting_run` is `follow`:

    from sting_sim.testing import assert_within_limits

    def test_my_plan_stays_within_the_probe_limits_in_stiff_tissue(sting_run):
        run = sting_run("out/plan.json", gain_error=0.2, noise_mm=0.5, seed=3)
        assert_within_limits(run)   # names the first sample beyond a limit, its time and the bound
        assert run.passed

`follow` and `assert_within_limits` work without pytest too. Units: mm, rad, s, 1/mm.
"""

import math
import os
from dataclasses import dataclass

from planner.probe import ProbeModel
from sting_sim.bounds import violations_in_log


@dataclass(frozen=True)
class ClosedLoopRun:
    """A closed-loop run of a plan: its log (sting_sim.run.SimLog in 2-D, sting_sim.run3d.SimLog3D
    in 3-D), the metrics sim.json (sim3d.json) would hold, the probe it was checked against and
    the reference path it followed (controllers.reference.PathReference or PathReference3D)."""

    log: object
    metrics: dict
    probe: ProbeModel
    reference: object

    @property
    def passed(self) -> bool:
        """Reached the target's arc length within the control error, kept its clearance and broke no bound."""
        return bool(self.metrics["passed"])


def follow(plan, workspace=None, *, gain_error: float = 0.0, kappa_disturbance=0.0, noise_mm: float = 0.0,
           noise_deg: float = 0.0, delay_s: float = 0.0, initial_error=None, seed: int = 0,
           controller: str | None = None, omega: float | None = None, speed: float | None = None,
           probe=None, fail_fast: bool = False) -> ClosedLoopRun:
    """Follow `plan` in the closed loop and score it as `sting-sim simulate` (simulate3d) does.

    plan: a plan.json or plan3d.json file (the dimension is read from its schema), or a path
    object (planner.CurvaturePath, planner.CurvaturePath3D) with the `workspace` (Workspace,
    Workspace3D) it was planned in, followed to the path's end.
    Disturbances (sting_sim.diagram.Disturbances, Disturbances3D): relative gain_error, additive
    kappa_disturbance [1/mm] (3-D: a pair in the body frame), tracker noise noise_mm and
    noise_deg, actuation delay_s [s], initial_error (2-D: dx, dy [mm], dtheta [rad]; 3-D: dx, dy,
    dz [mm], rotation vector [rad]) and the noise seed, checked as the command line checks them
    (InputError). controller, omega [rad/mm], speed [mm/s]: as the options of simulate;
    probe: a ProbeModel or a probe TOML (default: the workspace's, else the bundled probe);
    fail_fast: stop at the first sample beyond the probe's limits (log.stopped_at)."""
    from planner.curvature_path import CurvaturePath
    from planner.path3d import CurvaturePath3D

    twin = {CurvaturePath: "riskmap", CurvaturePath3D: "volume"}.get(type(plan))
    is_file = isinstance(plan, (str, os.PathLike))
    if not is_file and (twin is None or not hasattr(workspace, twin)):
        raise TypeError("follow(plan, workspace=None): a plan file, or a CurvaturePath with the Workspace or a "
                        f"CurvaturePath3D with the Workspace3D it was planned in; got {type(plan).__name__} and "
                        f"{type(workspace).__name__}")
    probe = _probe(probe, None if is_file else workspace)
    config = _config(controller, omega, speed, fail_fast, probe)
    if is_file:
        return _follow_file(plan, probe, config, gain_error, kappa_disturbance, noise_mm, noise_deg, delay_s,
                            initial_error, seed)
    if isinstance(plan, CurvaturePath):
        dist = _disturbances_2d(gain_error, kappa_disturbance, noise_mm, noise_deg, delay_s, initial_error, seed)
        return _ctrl_c_after(_follow_path_2d, plan, workspace, probe, config, dist)
    dist = _disturbances_3d(gain_error, kappa_disturbance, noise_mm, noise_deg, delay_s, initial_error, seed)
    return _ctrl_c_after(_follow_path_3d, plan, workspace, probe, config, dist)


def assert_within_limits(run, probe: ProbeModel | None = None) -> None:
    """AssertionError unless every logged sample of `run` (a ClosedLoopRun, or a SimLog or
    SimLog3D with its `probe`) is within the probe's limits: |kappa| <= kappa_max_per_mm (3-D: the
    norm of the curvature vector) and each |offset rate| <= offset_rate_max_mm_s. The message
    names the first sample beyond them, its time, its value and the bound, and how many broke one."""
    __tracebackhide__ = True  # pytest shows the failing assertion, not this helper
    log, probe = (run.log, probe or run.probe) if isinstance(run, ClosedLoopRun) else (run, probe)
    if probe is None:
        raise TypeError("assert_within_limits(log, probe): a log needs the ProbeModel it is checked against")
    first, count = violations_in_log(log, probe)
    if first is not None:
        raise AssertionError(f"beyond the probe's limits: {first.message} (the first of {count} such samples; "
                             f"probe {probe.name!r})")


def _probe(probe, workspace) -> ProbeModel:
    from planner.bundled import DEFAULT_PROBE
    from planner.probe import load_probe

    if isinstance(probe, ProbeModel):
        return probe
    if probe is None and workspace is not None:
        return workspace.probe
    return load_probe(DEFAULT_PROBE if probe is None else probe)


def _config(controller, omega, speed, fail_fast: bool, probe: ProbeModel):
    """The RunConfig, checked as simulate's options are."""
    from types import SimpleNamespace

    from controllers.laws import DEFAULT_LAW, LAWS
    from planner.errors import InputError
    from sting_sim.cli.simulate import run_config_from_args

    controller = controller or DEFAULT_LAW
    if controller not in LAWS:
        raise InputError(f"controller must be one of {', '.join(LAWS)}, got {controller!r}")
    return run_config_from_args(SimpleNamespace(controller=controller, omega=omega, speed=speed,
                                                fail_fast=bool(fail_fast)), probe)


def _disturbances_2d(gain_error, kappa_disturbance, noise_mm, noise_deg, delay_s, initial_error, seed):
    from planner.errors import InputError
    from planner.limits import MAX_NOISE_DEG, MAX_NOISE_MM, check_at_most
    from sting_sim.cli.simulate import check_disturbances
    from sting_sim.diagram import Disturbances

    values = {"gain_error": gain_error, "kappa_disturbance": _number(kappa_disturbance, "kappa_disturbance"),
              "noise_mm": noise_mm, "noise_deg": noise_deg, "delay_s": delay_s}
    check_disturbances(values, seed)
    error = tuple(map(float, initial_error)) if initial_error is not None else (0.0, 0.0, 0.0)
    if len(error) != 3 or not all(map(math.isfinite, error)):
        raise InputError(f"initial_error must be three finite numbers (dx, dy [mm], dtheta [rad]), got {initial_error!r}")
    check_at_most("initial_error position", math.hypot(*error[:2]), MAX_NOISE_MM, "mm")
    check_at_most("initial_error heading", math.degrees(abs(error[2])), MAX_NOISE_DEG, "deg")
    return Disturbances(initial_error=error, seed=seed, **values)


def _disturbances_3d(gain_error, kappa_disturbance, noise_mm, noise_deg, delay_s, initial_error, seed):
    from planner.errors import InputError
    from sting_sim.cli.simulate3d import checked_disturbances3d

    kappa = (0.0, 0.0) if kappa_disturbance in (0, 0.0, None) else tuple(kappa_disturbance)
    error = (0.0,) * 6 if initial_error is None else tuple(initial_error)
    if len(kappa) != 2 or len(error) != 6:
        raise InputError("in 3-D, kappa_disturbance is a pair (k1, k2) [1/mm] and initial_error six numbers "
                         f"(dx, dy, dz [mm], rx, ry, rz [rad]); got {kappa_disturbance!r} and {initial_error!r}")
    return checked_disturbances3d(gain_error, kappa, noise_mm, noise_deg, delay_s, error, seed)


def _number(value, what: str) -> float:
    from planner.errors import InputError

    if isinstance(value, (tuple, list)):
        raise InputError(f"in 2-D, {what} is one number [1/mm], got {value!r}")
    return float(value)


def _follow_file(plan_path, probe, config, gain_error, kappa_disturbance, noise_mm, noise_deg, delay_s,
                 initial_error, seed) -> ClosedLoopRun:
    from planner.io import read_json
    from planner.planfile3d import SCHEMA as SCHEMA3D

    record = read_json(plan_path, "plan")
    if isinstance(record, dict) and record.get("schema") == SCHEMA3D:
        from sting_sim.cli.simulate3d import run_plan3d

        dist = _disturbances_3d(gain_error, kappa_disturbance, noise_mm, noise_deg, delay_s, initial_error, seed)
        run = run_plan3d(plan_path, probe, config, dist)
        return ClosedLoopRun(run.log, run.metrics, probe, run.reference)
    from sting_sim.cli.simulate import run_plan

    dist = _disturbances_2d(gain_error, kappa_disturbance, noise_mm, noise_deg, delay_s, initial_error, seed)
    run = run_plan(plan_path, probe, config, dist)
    return ClosedLoopRun(run.log, run.metrics, probe, run.reference)


def _ctrl_c_after(run, *args) -> ClosedLoopRun:
    """run(*args), with Ctrl-C held back while Drake runs and raised once it is done, as the
    commands do (sting_sim.signals)."""
    from sting_sim.signals import sigint_deferred

    with sigint_deferred() as stop:
        result = run(*args)
    if stop.is_set():
        raise KeyboardInterrupt
    return result


def _follow_path_2d(path, workspace, probe, config, dist) -> ClosedLoopRun:
    """A planner.CurvaturePath on its Workspace's map, scored against the path's end."""
    from controllers.reference import PathReference
    from sting_sim.run import simulate
    from sting_sim.scoring import score

    reference = PathReference(path)
    log = simulate(path, probe, workspace.riskmap.grid, config, dist, reference)
    x, y, theta = path.end_state()[:3]
    return ClosedLoopRun(log, score(log, reference, workspace.field, probe, (x, y), theta, config.speed), probe,
                         reference)


def _follow_path_3d(path, workspace, probe, config, dist) -> ClosedLoopRun:
    """A planner.CurvaturePath3D in its Workspace3D's volume, scored against the path's end."""
    from planner.planfile import PATH_SPACING_MM
    from sting_sim.run3d import follow_path3d

    end = path.sample(PATH_SPACING_MM).p[-1]
    reference, log, metrics = follow_path3d(path, workspace.volume, workspace.field, probe, config, dist, end)
    return ClosedLoopRun(log, metrics, probe, reference)

"""One closed-loop run: build the diagram, simulate until the tip reaches the target's arc length
or leaves the map, and return the logged signals (world frame; mm, rad, s)."""

import time
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import Simulator, SimulatorStatus
from pydrake.systems.framework import EventStatus

from controllers.laws import DEFAULT_LAW, DEFAULT_PERIOD_S, ActuatorModel, make_law
from controllers.reference import PathReference
from planner.curvature_path import CurvaturePath
from planner.errors import InputError
from planner.frame import Grid
from planner.limits import MAX_SIM_STEPS, MIN_SIM_STEPS, MAX_STEP_MM, check_at_most
from planner.probe import ProbeModel
from sting_sim.diagram import Disturbances, build_closed_loop
from sting_sim.monitor import LimitMonitor, all_checks
from sting_sim.plant import TipParams
from sting_sim.signals import sigint_deferred

TIME_MARGIN = 1.5  # the run may last this many times the nominal insertion time
INTERRUPTED = "interrupted (Ctrl-C)"


@dataclass(frozen=True)
class RunConfig:
    """How to run: controller name and bandwidth [rad/mm], insertion speed [mm/s], period [s];
    with `fail_fast`, the run stops at the first sample beyond the probe's limits
    (sting_sim.monitor.LimitMonitor), its log ending with that sample."""

    controller: str = DEFAULT_LAW
    omega: float | None = None
    speed: float | None = None  # default: the probe's nominal speed
    period_s: float = DEFAULT_PERIOD_S
    fail_fast: bool = False


@dataclass(frozen=True)
class SimLog:
    """Signals at the controller period t_i: true state, applied offset rate, true curvature, and
    the measured pose when noise is on. offset_rate[i] is the rate applied from t_i onward, over
    [t_i, t_{i+1}), so offset[i+1] = offset[i] + offset_rate[i] (t_{i+1} - t_i) within the clip.
    `reason` says why the run ended; `replans` holds one record per on-line replan (see
    sting_sim.replanning), empty without replanning; `stopped_at` is the sting_sim.bounds.Violation
    at which a fail-fast run stopped (its last sample), else None."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    offset: np.ndarray
    offset_rate: np.ndarray
    kappa: np.ndarray
    measured: np.ndarray | None
    reason: str
    wall_s: float
    replans: tuple = ()
    followed: tuple = ()  # (t [s], controllers.reference.PathReference) of each replanned path, as replans
    stopped_at: object = None


def actuator_model(probe: ProbeModel, speed: float) -> ActuatorModel:
    return ActuatorModel(k_offset=probe.k_offset_per_mm2, offset_max=probe.offset_max_mm,
                         offset_rate_max=probe.offset_rate_max_mm_s, speed=speed,
                         kappa_max=probe.kappa_max_per_mm, gain_uncertainty=probe.gain_uncertainty)


def tip_params(probe: ProbeModel, speed: float, dist: Disturbances) -> TipParams:
    return TipParams(speed=speed, k_offset=probe.k_offset_per_mm2, offset_max=probe.offset_max_mm,
                     offset_rate_max=probe.offset_rate_max_mm_s, gain_error=dist.gain_error,
                     kappa_disturbance=dist.kappa_disturbance)


def check_start_curvature(path: CurvaturePath, probe: ProbeModel) -> None:
    """The curvature bound holds by construction only from an offset inside the governor's clip:
    a plan must start within kappa_max / (1 + gain_uncertainty) (nominal model)."""
    limit = actuator_model(probe, probe.speed_mm_s).kappa_command_max
    if abs(path.coeffs[0]) > limit:
        raise InputError(f"the plan's start curvature {path.coeffs[0]:.5f} /mm is beyond {limit:.5f} /mm, "
                         f"kappa_max / (1 + gain_uncertainty), the most execution can guarantee; plan again")


def check_speed(speed_mm_s: float, period_s: float) -> None:
    """InputError unless the insertion speed [mm/s] inserts at most MAX_STEP_MM a period [s]."""
    check_at_most("the insertion speed", speed_mm_s, MAX_STEP_MM / period_s, "mm/s")


def check_run_size(length_mm: float, speed_mm_s: float, period_s: float) -> None:
    """InputError unless the run, TIME_MARGIN times the insertion time length / speed, takes at
    most MAX_SIM_STEPS controller periods (a too slow speed would run for hours and fill memory)
    and inserts at most MAX_STEP_MM a period."""
    check_speed(speed_mm_s, period_s)
    steps = TIME_MARGIN * length_mm / speed_mm_s / period_s
    if steps < MIN_SIM_STEPS:
        raise InputError(f"a {length_mm:.3g} mm path at {speed_mm_s:g} mm/s takes {steps:.3g} controller steps, "
                         f"fewer than the {MIN_SIM_STEPS} a run needs")
    if not steps <= MAX_SIM_STEPS:
        slowest = TIME_MARGIN * length_mm / (period_s * MAX_SIM_STEPS)
        raise InputError(f"a {length_mm:.1f} mm path at {speed_mm_s:g} mm/s takes {steps:.3g} controller steps, "
                         f"beyond the limit of {MAX_SIM_STEPS}: the speed must be at least {slowest:.3g} mm/s")


def simulate(path: CurvaturePath, probe: ProbeModel, grid: Grid, config: RunConfig = RunConfig(),
             disturbances: Disturbances = Disturbances(), reference: PathReference | None = None,
             replanning=None, live=None) -> SimLog:
    """Follow `path` from its start pose (plus the registration error) with the configured
    controller, the offset starting at the planned start curvature (InputError if that is beyond
    what the execution guarantees, see check_start_curvature). With `replanning` (a
    sting_sim.replanning.ReplanSetup whose settings are on), the path is replanned on line; with
    `live` (a sting_sim.live.LiveView) the run streams to Meshcat, paced at its rate."""
    check_start_curvature(path, probe)
    speed = config.speed or probe.speed_mm_s
    check_run_size(path.length, speed, config.period_s)
    reference = reference or PathReference(path)
    duration = TIME_MARGIN * path.length / speed
    law = make_law(config.controller, config.omega)
    loop = build_closed_loop(reference, law, actuator_model(probe, speed), tip_params(probe, speed, disturbances),
                             disturbances, config.period_s, duration, (grid.width_mm, grid.height_mm),
                             replanning if replanning is not None and replanning.settings.on else None,
                             add_views=live.add_to if live is not None else None)
    simulator = paced_simulator(loop.diagram, live)
    root = simulator.get_mutable_context()
    x0, y0, th0 = path.start
    ex, ey, eth = disturbances.initial_error
    start = (x0 + ex, y0 + ey, th0 + eth)
    plant_ctx = loop.plant.GetMyMutableContextFromRoot(root)
    loop.plant.set_state(plant_ctx, *start, path.coeffs[0] / probe.k_offset_per_mm2)
    if loop.sensor is not None:
        loop.sensor.GetMyMutableContextFromRoot(root).SetDiscreteState(np.array(start))
    monitor = limit_monitor(loop.plant, probe, config)
    reason, wall = advance(simulator, duration, config.period_s, () if monitor is None else (monitor,))
    return _collect(loop, root, reason, wall, monitor)


def paced_simulator(diagram, live=None) -> Simulator:
    """A Simulator of `diagram`, paced at the live view's real-time rate when there is one."""
    simulator = Simulator(diagram)
    if live is not None:
        simulator.set_target_realtime_rate(live.realtime_rate)
    return simulator


def limit_monitor(plant, probe: ProbeModel, config: RunConfig) -> LimitMonitor | None:
    """The fail-fast monitor of a run's plant (ending the run as a termination, so that its log is
    kept), or None when config.fail_fast is off."""
    return LimitMonitor.for_plant(plant, probe, stop=True) if config.fail_fast else None


def advance(simulator: Simulator, duration_s: float, period_s: float, checks=()) -> tuple[str, float]:
    """Run a closed loop to its termination or `duration_s`: (why it ended, wall time [s]).
    The command is constant between controller samples and the dynamics are smooth, so one fixed
    third-order Runge-Kutta step per period is accurate to ~1e-6 mm (tests check 1e-4).
    Ctrl-C is held back inside Drake and ends the run at the next step (a monitor checks for it
    after every step): KeyboardInterrupt is then raised here, once Drake has returned. `checks`
    (root context -> EventStatus or None) run after every step beside it, as the Simulator's
    monitor (sting_sim.monitor.all_checks); one that terminates ends the run with its message."""
    integrator = simulator.get_mutable_integrator()
    integrator.set_maximum_step_size(period_s)
    integrator.set_fixed_step_mode(True)
    with sigint_deferred() as stop:
        def interrupted(context):
            return EventStatus.ReachedTermination(None, INTERRUPTED) if stop.is_set() else None

        simulator.set_monitor(all_checks(interrupted, *checks))
        t0 = time.perf_counter()
        status = simulator.AdvanceTo(duration_s)
        if stop.is_set():
            raise KeyboardInterrupt
    ended = status.reason() == SimulatorStatus.ReturnReason.kReachedTerminationCondition
    if not ended:
        simulator.AdvancePendingEvents()  # the updates due at the last sample: its outgoing rate
    return (status.message() if ended else "time limit reached"), time.perf_counter() - t0


def _collect(loop, root, reason, wall, monitor: LimitMonitor | None = None) -> SimLog:
    def log(name):
        return loop.loggers[name].FindLog(root)

    state = log("state")
    replans, followed = (), ()
    if loop.replanner is not None:
        final = loop.replanner.final_state(loop.replanner.GetMyContextFromRoot(root))
        replans, followed = final.records, final.followed
    measured = log("measured_pose").data().T.copy() if "measured_pose" in loop.loggers else None
    data = state.data()
    offset = data[3].copy()
    return SimLog(t=state.sample_times().copy(), x=data[0].copy(), y=data[1].copy(), theta=data[2].copy(),
                  offset=offset, offset_rate=_outgoing_rates(loop, root, offset),
                  kappa=loop.plant.curvatures_of(offset), measured=measured, reason=reason, wall_s=wall,
                  replans=replans, followed=followed, stopped_at=monitor.violation if monitor else None)


def _outgoing_rates(loop, root, offset: np.ndarray) -> np.ndarray:
    """The applied offset rate [mm/s] over [t_i, t_{i+1}) for each logged t_i. The logger
    publishes at t_i before the discrete updates at t_i, so it records the command of the period
    before, and the plant's rate at t_i is the saturated rate of that command at the offset of
    t_i; shift by one, and take the last from the final context, which holds the last update."""
    commands = loop.loggers["command"].FindLog(root).data()[0]
    before = loop.plant.applied_rates(offset[1:], commands[1:])
    last = loop.plant.GetOutputPort("offset_rate").Eval(loop.plant.GetMyContextFromRoot(root))[0]
    return np.append(before, last)

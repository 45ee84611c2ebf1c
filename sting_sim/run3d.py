"""One 3-D closed-loop run: build the diagram, simulate until the tip reaches the path's end or
leaves the volume, and return the log (world frame of the risk volume; mm, rad, s).

Inputs and outputs are plain arrays and frozen dataclasses, ready for JSON: the path as a
controllers.reference3d.PathReference3D of the planner's samples, the log by SimLog3D.as_dict().
"""

from dataclasses import dataclass

import numpy as np

from controllers.laws3d import make_law3d
from controllers.reference3d import PathReference3D
from controllers.so3 import exp_so3, matrix_to_quat
from planner.errors import InputError
from planner.probe import ProbeModel
from sting_sim.diagram import Disturbances3D, build_closed_loop_3d
from sting_sim.plant3d import TipParams3D
from sting_sim.run import (TIME_MARGIN, RunConfig, actuator_model, advance, check_run_size, limit_monitor,
                           paced_simulator)
from sting_sim.scoring import score3d


@dataclass(frozen=True)
class SimLog3D:
    """Signals at the controller period t_i (n,): true position p (n, 3) [mm], orientation
    quaternion (n, 4) (w, x, y, z of R = [T N1 N2], unit), offsets [mm], applied offset rates
    [mm/s] over [t_i, t_{i+1}), true body-frame curvature [1/mm]; the measured pose (n, 7) when
    noise is on; why the run ended and its wall time [s] (Simulator.AdvanceTo); the
    sting_sim.bounds.Violation at which a fail-fast run stopped (its last sample), else None."""

    t: np.ndarray
    p: np.ndarray
    quaternion: np.ndarray
    offset1: np.ndarray
    offset2: np.ndarray
    offset_rate1: np.ndarray
    offset_rate2: np.ndarray
    kappa1: np.ndarray
    kappa2: np.ndarray
    measured: np.ndarray | None
    reason: str
    wall_s: float
    stopped_at: object = None

    @property
    def kappa_norm(self) -> np.ndarray:
        return np.hypot(self.kappa1, self.kappa2)

    @property
    def offset_norm(self) -> np.ndarray:
        return np.hypot(self.offset1, self.offset2)

    def as_dict(self) -> dict:
        """The log of sim3d.json: {t, p, quaternion, offset1, offset2, offset_rate1, offset_rate2,
        kappa1, kappa2} as lists."""
        names = ("t", "p", "quaternion", "offset1", "offset2", "offset_rate1", "offset_rate2", "kappa1", "kappa2")
        return {name: getattr(self, name).tolist() for name in names}


def tip_params_3d(probe: ProbeModel, speed: float, dist: Disturbances3D) -> TipParams3D:
    return TipParams3D(speed=speed, k_offset=probe.k_offset_per_mm2, offset_max=probe.offset_max_mm,
                       offset_rate_max=probe.offset_rate_max_mm_s, gain_error=dist.gain_error,
                       kappa_disturbance=tuple(map(float, dist.kappa_disturbance)))


def start_pose(reference: PathReference3D, dist: Disturbances3D) -> tuple[np.ndarray, np.ndarray]:
    """True start (p (3,), q (4,)): the path's start plus the registration error."""
    p0, R0 = reference.start_pose
    err = np.asarray(dist.initial_error, float)
    return p0 + err[:3], matrix_to_quat(R0 @ exp_so3(err[3:]))


def check_start_curvature_3d(reference: PathReference3D, probe: ProbeModel) -> None:
    """The bound holds by construction only from offsets inside the governor's clip: the plan's
    start curvature vector must be within kappa_max / (1 + gain_uncertainty) (nominal model)."""
    limit = actuator_model(probe, probe.speed_mm_s).kappa_command_max
    k0 = float(np.hypot(*reference.kappa[0]))
    if k0 > limit:
        raise InputError(f"the plan's start curvature |kappa| {k0:.5f} /mm is beyond {limit:.5f} /mm, "
                         f"kappa_max / (1 + gain_uncertainty), the most execution can guarantee; plan again")


def simulate3d(reference: PathReference3D, probe: ProbeModel, config: RunConfig = RunConfig(),
               disturbances: Disturbances3D = Disturbances3D(), bounds_mm=None, live=None) -> SimLog3D:
    """Follow the 3-D path from its start pose (plus the registration error) with the configured
    controller (config.controller: feedforward, pi, chained), the offsets starting at the planned
    start curvature vector / k_offset (InputError if beyond what execution guarantees).
    `bounds_mm`: (lower (3), upper (3)) corners [mm] of the volume; the run stops if the tip
    leaves it. With `live` (a sting_sim.live.LiveView) the run streams to Meshcat, paced at its rate."""
    check_start_curvature_3d(reference, probe)
    speed = config.speed or probe.speed_mm_s
    check_run_size(reference.length, speed, config.period_s)
    duration = TIME_MARGIN * reference.length / speed
    loop = build_closed_loop_3d(reference, make_law3d(config.controller, config.omega), actuator_model(probe, speed),
                                tip_params_3d(probe, speed, disturbances), disturbances, config.period_s, duration,
                                bounds_mm, add_views=live.add_to if live is not None else None)
    simulator = paced_simulator(loop.diagram, live)
    root = simulator.get_mutable_context()
    p0, q0 = start_pose(reference, disturbances)
    loop.plant.set_state(loop.plant.GetMyMutableContextFromRoot(root), p0, q0,
                         reference.kappa[0] / probe.k_offset_per_mm2)
    if loop.sensor is not None:
        loop.sensor.GetMyMutableContextFromRoot(root).SetDiscreteState(np.concatenate([p0, q0]))
    monitor = limit_monitor(loop.plant, probe, config)
    reason, wall = advance(simulator, duration, config.period_s, () if monitor is None else (monitor,))
    return _collect(loop, root, reason, wall, monitor)


def _collect(loop, root, reason: str, wall: float, monitor=None) -> SimLog3D:
    def log(name):
        return loop.loggers[name].FindLog(root)

    state = log("state")
    data = state.data()
    # The logger publishes at t_i before the updates at t_i: shift the rates by one (see sting_sim.run).
    before = log("offset_rate").data()
    last = loop.plant.GetOutputPort("offset_rate").Eval(loop.plant.GetMyContextFromRoot(root))
    rates = np.column_stack([before[:, 1:], last])
    kappa = log("curvature").data()
    measured = log("measured_pose").data().T.copy() if "measured_pose" in loop.loggers else None
    return SimLog3D(t=state.sample_times().copy(), p=data[:3].T.copy(), quaternion=data[3:7].T.copy(),
                    offset1=data[7].copy(), offset2=data[8].copy(), offset_rate1=rates[0].copy(),
                    offset_rate2=rates[1].copy(), kappa1=kappa[0].copy(), kappa2=kappa[1].copy(),
                    measured=measured, reason=reason, wall_s=wall,
                    stopped_at=monitor.violation if monitor else None)


def follow_path3d(path, volume, field_, probe: ProbeModel, config: RunConfig, dist: Disturbances3D, target_p,
                  live=None):
    """Follow a planner.path3d.CurvaturePath3D (sampled every 0.5 mm as the reference) inside the
    box of `volume`'s voxel centres and score the run against the target point target_p (3,)
    [mm] and the path's arrival tangent, with the clearance of `field_` (a ClearanceField3D).
    Returns (reference, log, metrics). World frame of the volume (RAS mm). `live`: as simulate3d's."""
    from planner.planfile import PATH_SPACING_MM

    smp = path.sample(PATH_SPACING_MM)
    reference = PathReference3D(smp.s, smp.p, smp.R, smp.kappa1, smp.kappa2)
    grid = volume.grid
    corners = grid.voxel_to_world(np.array([[0.0, 0.0, 0.0], np.array(grid.shape) - 1.0]))
    log = simulate3d(reference, probe, config, dist, (corners.min(axis=0), corners.max(axis=0)), live)
    speed = config.speed or probe.speed_mm_s
    return reference, log, score3d(log, reference, probe, target_p, smp.T[-1], speed, field_)

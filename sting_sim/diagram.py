"""Closed-loop diagrams, 2-D and 3-D: planned path -> controller -> (delay) -> probe tip -> (sensor) -> controller."""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, DiscreteTimeDelay, LogVectorOutput, VectorLogSink

from controllers.laws import ActuatorModel
from controllers.reference import PathReference
from controllers.systems import PathTrackingController, PathTrackingController3D
from sting_sim.plant import PoseSensor, ProbeTip, TipParams
from sting_sim.plant3d import PoseSensor3D, ProbeTip3D, TipParams3D


@dataclass(frozen=True)
class Disturbances:
    """Tissue, sensing and actuation disturbances, all off by default; seeded.

    gain_error: relative error of the offset-to-curvature gain (true gain k (1 + e)).
    kappa_disturbance [1/mm]: constant additive curvature (tissue inhomogeneity, bevel bias).
    noise_mm, noise_deg: std of the tip-pose measurement noise (EM tracking ~0.5 mm, 1 deg).
    delay_s: actuation delay, rounded to whole controller periods.
    initial_error: (dx mm, dy mm, dtheta rad) of the true start pose (registration error).
    """

    gain_error: float = 0.0
    kappa_disturbance: float = 0.0
    noise_mm: float = 0.0
    noise_deg: float = 0.0
    delay_s: float = 0.0
    initial_error: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int = 0

    @property
    def noisy(self) -> bool:
        return self.noise_mm > 0 or self.noise_deg > 0


@dataclass(frozen=True)
class ClosedLoop:
    diagram: Diagram
    plant: ProbeTip
    controller: PathTrackingController
    sensor: PoseSensor | None
    loggers: dict[str, VectorLogSink]
    replanner: object | None = None  # sting_sim.replanning.Replanner, with on-line replanning


def add_probe(builder: DiagramBuilder, params: TipParams) -> ProbeTip:
    return builder.AddNamedSystem("probe_tip", ProbeTip(params))


def build_closed_loop(reference: PathReference, law, actuator: ActuatorModel, tip: TipParams,
                      disturbances: Disturbances, period_s: float, duration_s: float,
                      bounds_mm: tuple[float, float], replanning=None, add_views=None) -> ClosedLoop:
    """The diagram and named handles. Loggers record at the controller period; the controller
    ends the run at the path's end or when the tip leaves the (width, height) `bounds_mm`. With
    `replanning` (a sting_sim.replanning.ReplanSetup whose settings are on), a Replanner feeds
    the controller its reference from the measured pose, the offset and the progress.
    `add_views(builder, plant, period_s)`, if given, adds publish-only systems (a live view,
    sting_sim.live) before the diagram is built.

    The plant's state is split into the true pose and the encoder offset by a Demultiplexer
    (C++: no Python callback per period); loggers record the state and the command the plant
    receives ("command"), from which sting_sim.run derives the curvature and the applied rate."""
    builder = DiagramBuilder()
    plant = add_probe(builder, tip)
    split = builder.AddNamedSystem("state_split", Demultiplexer([3, 1]))
    builder.Connect(plant.GetOutputPort("state"), split.get_input_port())
    true_pose, offset = split.get_output_port(0), split.get_output_port(1)
    steps = int(round(disturbances.delay_s / period_s))
    controller = builder.AddNamedSystem(
        "controller", PathTrackingController(law, reference, actuator, period_s, bounds_mm, steps,
                                             replanning=replanning is not None,
                                             keep_integral=replanning is not None
                                             and replanning.settings.start_from == "reference",
                                             history=replanning.settings.pose_window if replanning is not None else 0))
    sensor, pose_port = add_sensor(builder, PoseSensor, true_pose, disturbances, period_s, duration_s)
    builder.Connect(pose_port, controller.GetInputPort("tip_pose"))
    replanner = None
    if replanning is not None:
        from sting_sim.replanning import Replanner

        replanner = builder.AddNamedSystem("replanner", Replanner(replanning, reference, actuator.k_offset,
                                                                  actuator.speed, period_s))
        builder.Connect(pose_port, replanner.GetInputPort("tip_pose"))
        builder.Connect(offset, replanner.GetInputPort("offset"))
        builder.Connect(controller.GetOutputPort("progress"), replanner.GetInputPort("progress"))
        builder.Connect(controller.GetOutputPort("history"), replanner.GetInputPort("history"))
        builder.Connect(replanner.GetOutputPort("reference"), controller.GetInputPort("reference"))
    command = connect_actuation(builder, controller, plant, period_s, steps, offset)
    loggers = {"state": LogVectorOutput(plant.GetOutputPort("state"), builder, period_s),
               "command": LogVectorOutput(command, builder, period_s)}
    if sensor is not None:
        loggers["measured_pose"] = LogVectorOutput(pose_port, builder, period_s)
    if add_views is not None:
        add_views(builder, plant, period_s)
    return ClosedLoop(builder.Build(), plant, controller, sensor, loggers, replanner)


def add_sensor(builder: DiagramBuilder, sensor_class, pose_port, disturbances, period_s: float, duration_s: float):
    """(sensor, the port the controller reads the pose from): the true pose `pose_port` through
    a seeded `sensor_class` (PoseSensor or PoseSensor3D) when the disturbances are noisy, else
    (None, `pose_port`) itself."""
    if not disturbances.noisy:
        return None, pose_port
    sensor = builder.AddNamedSystem("pose_sensor", sensor_class(
        period_s, disturbances.noise_mm, np.deg2rad(disturbances.noise_deg), disturbances.seed,
        int(duration_s / period_s) + 1))
    builder.Connect(pose_port, sensor.get_input_port(0))
    return sensor, sensor.GetOutputPort("measured_pose")


def connect_actuation(builder: DiagramBuilder, controller, plant, period_s: float, steps: int, offset_port=None):
    """Encoder to controller (`offset_port`, default the plant's "offset"), and the controller's
    "offset_rate" to the plant through a delay line of `steps` periods (none for 0), as wide as
    the command. Returns the port that drives the plant's command input."""
    builder.Connect(offset_port if offset_port is not None else plant.GetOutputPort("offset"),
                    controller.GetInputPort("offset"))
    command = controller.GetOutputPort("offset_rate")
    if steps > 0:
        delay = builder.AddNamedSystem("actuation_delay", DiscreteTimeDelay(period_s, steps, command.size()))
        builder.Connect(command, delay.get_input_port())
        command = delay.get_output_port()
    builder.Connect(command, plant.GetInputPort("offset_rate_command"))
    return command


def add_loggers(builder: DiagramBuilder, plant, measured_port, period_s: float) -> dict[str, VectorLogSink]:
    """Loggers at the controller period of the plant's "state", "curvature" and "offset_rate",
    and of the measured pose when there is a sensor."""
    loggers = {name: LogVectorOutput(plant.GetOutputPort(name), builder, period_s)
               for name in ("state", "curvature", "offset_rate")}
    if measured_port is not None:
        loggers["measured_pose"] = LogVectorOutput(measured_port, builder, period_s)
    return loggers


@dataclass(frozen=True)
class Disturbances3D:
    """The 3-D twin of Disturbances, all off by default; seeded.

    gain_error: relative error of the offset-to-curvature gain, both offsets (true gain k (1 + e)).
    kappa_disturbance (2,) [1/mm]: constant additive body-frame curvature vector.
    noise_mm, noise_deg: std of the tracker noise on each position axis and on each axis of a
    body-frame rotation vector.
    delay_s: actuation delay, rounded to whole controller periods.
    initial_error: (dx, dy, dz [mm, world], rx, ry, rz [rad, rotation vector in the start frame])
    of the true start pose (registration error): R_true = R0 exp(hat(r)).
    """

    gain_error: float = 0.0
    kappa_disturbance: tuple[float, float] = (0.0, 0.0)
    noise_mm: float = 0.0
    noise_deg: float = 0.0
    delay_s: float = 0.0
    initial_error: tuple[float, float, float, float, float, float] = (0.0,) * 6
    seed: int = 0

    @property
    def noisy(self) -> bool:
        return self.noise_mm > 0 or self.noise_deg > 0


@dataclass(frozen=True)
class ClosedLoop3D:
    diagram: Diagram
    plant: ProbeTip3D
    controller: PathTrackingController3D
    sensor: PoseSensor3D | None
    loggers: dict[str, VectorLogSink]


def build_closed_loop_3d(reference, law, actuator: ActuatorModel, tip: TipParams3D, disturbances: Disturbances3D,
                         period_s: float, duration_s: float, bounds_mm=None, add_views=None) -> ClosedLoop3D:
    """The 3-D diagram (the 2-D wiring: controller -> delay line -> tip -> sensor -> controller)
    and its named handles; loggers record at the controller period. `bounds_mm`: (lower (3),
    upper (3)) corners [mm] of the box the tip must stay in, None for no bound; `add_views` as
    in build_closed_loop."""
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("probe_tip", ProbeTip3D(tip))
    steps = int(round(disturbances.delay_s / period_s))
    controller = builder.AddNamedSystem("controller", PathTrackingController3D(law, reference, actuator, period_s,
                                                                               bounds_mm, steps))
    sensor, pose_port = add_sensor(builder, PoseSensor3D, plant.GetOutputPort("tip_pose"), disturbances,
                                   period_s, duration_s)
    builder.Connect(pose_port, controller.GetInputPort("tip_pose"))
    connect_actuation(builder, controller, plant, period_s, steps)
    loggers = add_loggers(builder, plant, pose_port if sensor is not None else None, period_s)
    if add_views is not None:
        add_views(builder, plant, period_s)
    return ClosedLoop3D(builder.Build(), plant, controller, sensor, loggers)

"""Closed-loop diagram: planned path -> controller -> (delay) -> probe tip -> (sensor) -> controller."""

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import DiscreteTimeDelay, LogVectorOutput, VectorLogSink

from controllers.laws import ActuatorModel
from controllers.reference import PathReference
from controllers.systems import PathTrackingController
from sting_sim.plant import PoseSensor, ProbeTip, TipParams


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
                      bounds_mm: tuple[float, float], replanning=None) -> ClosedLoop:
    """The diagram and named handles. Loggers record at the controller period; the controller
    ends the run at the path's end or when the tip leaves the (width, height) `bounds_mm`. With
    `replanning` (a sting_sim.replanning.ReplanSetup whose settings are on), a Replanner feeds
    the controller its reference from the measured pose, the offset and the progress."""
    builder = DiagramBuilder()
    plant = add_probe(builder, tip)
    steps = int(round(disturbances.delay_s / period_s))
    controller = builder.AddNamedSystem(
        "controller", PathTrackingController(law, reference, actuator, period_s, bounds_mm, steps,
                                             replanning=replanning is not None,
                                             keep_integral=replanning is not None
                                             and replanning.settings.start_from == "reference"))
    sensor = None
    pose_port = plant.GetOutputPort("tip_pose")
    if disturbances.noisy:
        sensor = builder.AddNamedSystem("pose_sensor", PoseSensor(
            period_s, disturbances.noise_mm, np.deg2rad(disturbances.noise_deg), disturbances.seed,
            int(duration_s / period_s) + 1))
        builder.Connect(pose_port, sensor.get_input_port(0))
        pose_port = sensor.GetOutputPort("measured_pose")
    builder.Connect(pose_port, controller.GetInputPort("tip_pose"))
    replanner = None
    if replanning is not None:
        from sting_sim.replanning import Replanner

        replanner = builder.AddNamedSystem("replanner", Replanner(replanning, reference, actuator.k_offset,
                                                                  actuator.speed, period_s))
        builder.Connect(pose_port, replanner.GetInputPort("tip_pose"))
        builder.Connect(plant.GetOutputPort("offset"), replanner.GetInputPort("offset"))
        builder.Connect(controller.GetOutputPort("progress"), replanner.GetInputPort("progress"))
        builder.Connect(replanner.GetOutputPort("reference"), controller.GetInputPort("reference"))
    builder.Connect(plant.GetOutputPort("offset"), controller.GetInputPort("offset"))
    command = controller.GetOutputPort("offset_rate")
    if steps > 0:
        delay = builder.AddNamedSystem("actuation_delay", DiscreteTimeDelay(period_s, steps, 1))
        builder.Connect(command, delay.get_input_port())
        command = delay.get_output_port()
    builder.Connect(command, plant.GetInputPort("offset_rate_command"))
    loggers = {
        "state": LogVectorOutput(plant.GetOutputPort("state"), builder, period_s),
        "curvature": LogVectorOutput(plant.GetOutputPort("curvature"), builder, period_s),
        "offset_rate": LogVectorOutput(plant.GetOutputPort("offset_rate"), builder, period_s),
    }
    if sensor is not None:
        loggers["measured_pose"] = LogVectorOutput(pose_port, builder, period_s)
    return ClosedLoop(builder.Build(), plant, controller, sensor, loggers, replanner)


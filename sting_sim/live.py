"""A live view of a closed-loop run in Drake's Meshcat, streamed while the run goes (`--meshcat`
on simulate, simulate3d, demo and demo3d), besides the recordings saved after it.

The server listens on localhost only (never on another interface), on the first free port of
7000-7099, and stops with the process. The scene is the recording's: in 2-D the map, candidates
and selected path seen top-down (sting_sim.recording: the planner frame drawn in Meshcat's x-z
plane), in 3-D the brain, ventricles and planned path in the volume's world frame, RAS mm
(sting_sim.scene3d). During the run a TipViewer moves the tip every controller period and grows
its travelled trail, and the Simulator is paced at `realtime_rate` times real time (0: as fast
as it runs).

On your own diagram: `add_tip_viewer(builder, meshcat, pose_port, place, point, period_s)`.
"""

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, MeshcatParams, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem, OutputPort

from planner.errors import InputError

HOST = "localhost"  # Meshcat's default, "*", listens on every interface
MIN_REALTIME_RATE = 0.1  # slow motion down to a tenth: slower turns a two-minute insertion into hours
MAX_REALTIME_RATE = 1000.0  # beyond, no run is paced any more (a 100 mm insertion at 20 mm/s lasts 5 s)
TRAIL_PIECE = 20  # samples in each finished piece of the trail (one Meshcat line each)
TRAIL_WIDTH_PX = 3.0
TIP_RGBA = Rgba(1.0, 0.15, 0.15, 1)
TRAIL_RGBA = Rgba(1.0, 0.55, 0.1, 0.9)


@dataclass(frozen=True)
class LiveOptions:
    """A live Meshcat view of the run, paced at `realtime_rate` times real time (0: unpaced)."""

    realtime_rate: float = 1.0


def start_meshcat() -> Meshcat:
    """Drake's Meshcat server on localhost only, on the first free port of 7000-7099, without
    Drake's INFO line (the commands print the URL themselves); InputError when it cannot start
    (every port taken, or Meshcat switched off by DRAKE_ALLOW_NETWORK)."""
    params = MeshcatParams()
    params.host = HOST
    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.WARNING)
    try:
        return Meshcat(params)
    except RuntimeError as exc:
        raise InputError(f"--meshcat: Drake's Meshcat server cannot start: {exc}") from None
    finally:
        drake_log.setLevel(level)


class TipViewer(LeafSystem):
    """Streams a probe tip to Meshcat while a simulation runs; it only publishes, so the run is the
    same with or without it. Every `period_s` [s] of simulated time the pose on its input
    "tip_pose" (`pose_size` entries) places the Meshcat object `path` at place(pose) (a
    RigidTransform) and adds point(pose) (3,) to the travelled trail ("/trail": finished pieces
    of TRAIL_PIECE samples and the piece under way); Meshcat's clock shows the simulated time
    (SetSimulationTime, as Drake's MeshcatVisualizer does). The trail is the last run's: it
    restarts at each Initialize."""

    def __init__(self, meshcat: Meshcat, pose_size: int, place: Callable[[np.ndarray], RigidTransform],
                 point: Callable[[np.ndarray], np.ndarray], period_s: float, path: str = "/tip"):
        super().__init__()
        self._meshcat, self._place, self._point, self._path = meshcat, place, point, path
        self._pose = self.DeclareVectorInputPort("tip_pose", pose_size)
        self.DeclareInitializationPublishEvent(self._restart)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)
        self._pieces, self._points = 0, []

    def _restart(self, context: Context) -> None:
        self._meshcat.Delete("/trail")
        self._pieces, self._points = 0, []

    def _publish(self, context: Context) -> None:
        pose = self._pose.Eval(context)
        self._meshcat.SetTransform(self._path, self._place(pose))
        self._points.append(np.asarray(self._point(pose), float))
        line = np.asfortranarray(np.array(self._points).T)
        if len(self._points) > TRAIL_PIECE:  # finish this piece; the next starts where it ends
            self._meshcat.SetLine(f"/trail/{self._pieces}", line, TRAIL_WIDTH_PX, TRAIL_RGBA)
            self._pieces, self._points = self._pieces + 1, self._points[-1:]
        elif len(self._points) > 1:
            self._meshcat.SetLine("/trail/current", line, TRAIL_WIDTH_PX, TRAIL_RGBA)
        self._meshcat.SetSimulationTime(context.get_time())


def add_tip_viewer(builder: DiagramBuilder, meshcat: Meshcat, pose_port: OutputPort, place, point,
                   period_s: float) -> TipViewer:
    """A TipViewer fed by `pose_port`, added to `builder` as "live_view" (see TipViewer)."""
    viewer = builder.AddNamedSystem("live_view", TipViewer(meshcat, pose_port.size(), place, point, period_s))
    builder.Connect(pose_port, viewer.get_input_port())
    return viewer


@dataclass(frozen=True)
class LiveView:
    """A Meshcat server with a run's still scene drawn, the tip's drawing (place, point, as
    TipViewer's) and the pace; `add_to` is the closed-loop builders' `add_views` hook."""

    meshcat: Meshcat
    realtime_rate: float
    place: Callable
    point: Callable
    anatomy: object = None  # 3-D: the brain meshes drawn, for the recording to reuse

    @property
    def url(self) -> str:
        return self.meshcat.web_url()

    def add_to(self, builder: DiagramBuilder, plant, period_s: float) -> TipViewer:
        """A TipViewer of `plant`'s "tip_pose" (ProbeTip: x, y, theta; ProbeTip3D: p, quaternion)."""
        return add_tip_viewer(builder, self.meshcat, plant.GetOutputPort("tip_pose"), self.place, self.point,
                              period_s)


def live_view_2d(options: LiveOptions, riskmap, field_, candidates, selected, window,
                 probe_diameter_mm: float) -> LiveView:
    """A live 2-D view: the recording's still scene (sting_sim.recording.draw_plan_scene, the same
    arguments) and the tip as a sphere of the probe's diameter."""
    from sting_sim.recording import DEPTH, draw_plan_scene

    meshcat = start_meshcat()
    draw_plan_scene(meshcat, riskmap, field_, candidates, selected, window)
    meshcat.SetObject("/tip", Sphere(probe_diameter_mm / 2), TIP_RGBA)
    return LiveView(meshcat, options.realtime_rate, lambda pose: RigidTransform([pose[0], DEPTH["tip"], pose[1]]),
                    lambda pose: np.array([pose[0], DEPTH["body"], pose[1]]))


def live_view_3d(options: LiveOptions, volume, planned, probe_diameter_mm: float, anatomy=None) -> LiveView:
    """A live 3-D view: brain, ventricles and the planned path (N, 3) world [mm], framed as the
    recording frames it, and the tip as the recording's cylinder ending at the tip point."""
    from sting_sim.anatomy3d import anatomy_meshes
    from sting_sim.scene3d import TIP_LENGTH_DIAMETERS, draw_planned_scene, frame_camera, tip_pose

    meshcat = start_meshcat()
    anatomy = anatomy or anatomy_meshes(volume)
    draw_planned_scene(meshcat, anatomy, planned)
    frame_camera(meshcat, anatomy, planned)
    length = TIP_LENGTH_DIAMETERS * probe_diameter_mm
    meshcat.SetObject("/tip", Cylinder(probe_diameter_mm / 2, length), TIP_RGBA)
    return LiveView(meshcat, options.realtime_rate, lambda pose: tip_pose(pose[:3], pose[3:7], length),
                    lambda pose: pose[:3], anatomy)

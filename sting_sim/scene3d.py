"""Meshcat views of a 3-D plan and of a 3-D closed-loop run, each saved as one self-contained HTML
file (Meshcat's StaticHtml: the viewer's JavaScript and every mesh inline, nothing fetched).

Everything is drawn in the world frame of `planner.frame3d` (NIfTI RAS+ mm: x Right, y Anterior,
z Superior), which Meshcat shows as it is (Drake's Meshcat world is z-up). Meshcat's default
camera clips beyond 100 units and would cut a brain in mm, so the camera is replaced by one with a
far plane of CAMERA_FAR_MM, aimed halfway between the middle of the path and the brain's centre
from a distance at which the whole brain fits the view (camera_pose); its point lights are moved
out likewise (frame_camera). Meshcat's grid and axes, sized for metres, are hidden.
"""

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.geometry import Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix

from planner.io import atomic_write_bytes
from planner.volume import RiskVolume
from sting_sim.anatomy3d import Anatomy, SurfaceMesh, anatomy_meshes
from sting_sim.figures3d import Candidate3D, as_candidates
from sting_sim.recording import (FPS, PLAYBACK_SPEEDUP, REPLAN_RGBA, STATUS_RGBA, SUPERSEDED_RGBA, animate_replans,
                                 quiet_meshcat)

BRAIN_RGBA = Rgba(1.0, 0.75, 0.68, 0.2)
VENTRICLE_RGBA = Rgba(0.3, 0.6, 1.0, 0.6)
INFEASIBLE_RGBA = Rgba(0.84, 0.15, 0.16, 0.6)  # a candidate given only as infeasible (no status)
SELECTED_RGBA = Rgba(0.0, 0.9, 1.0, 1)  # figures.SELECTED_COLOUR
PLANNED_RGBA = Rgba(0.0, 0.9, 1.0, 0.9)
TRACE_RGBA = Rgba(1.0, 0.55, 0.1, 0.6)
TIP_RGBA = Rgba(1.0, 0.15, 0.15, 1)
START_RGBA, TARGET_RGBA = Rgba(1, 1, 1, 1), Rgba(1.0, 0.9, 0.0, 1)
SELECTED_RADIUS_MM = 0.8
PLANNED_RADIUS_MM = 0.4
MARKER_RADIUS_MM = 2.0
TUBE_SIDES = 10
TIP_LENGTH_DIAMETERS = 2.5  # the drawn tip cylinder is this many probe diameters long
TRACE_SEGMENTS = 120
TRACE_SPACING_MM = 0.5  # the travelled trace is resampled to about this spacing
CAMERA_FOV_DEG = 40.0
CAMERA_NEAR_MM, CAMERA_FAR_MM = 1.0, 10000.0
CAMERA_ELEVATION = 0.35  # tan of the angle the camera looks down by, on top of the view across the chord
FRAME_MARGIN = 1.08  # the camera stands this much farther back than where the brain just fits


def candidate_rgba(c: Candidate3D) -> Rgba:
    """The Meshcat colour of a candidate: recording.STATUS_RGBA by status, INFEASIBLE_RGBA for a bare False."""
    return STATUS_RGBA.get(c.label, INFEASIBLE_RGBA)


def _columns(points) -> np.ndarray:
    """(N, 3) points [mm] as the (3, N) Fortran-ordered float array Meshcat's bindings take."""
    return np.asfortranarray(np.asarray(points, float).T)


def tube(points, radius_mm: float, sides: int = TUBE_SIDES) -> tuple[np.ndarray, np.ndarray]:
    """A tube of `radius_mm` around the polyline `points` (N, 3) [mm], open at its ends:
    (vertices (3, N * sides), faces (3, M)) for Meshcat.SetTriangleMesh. The cross-section's
    frame is parallel-transported along the line, so the tube does not twist."""
    p = np.asarray(points, float)
    keep = np.r_[True, np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9]
    p = p[keep]
    if len(p) < 2:
        raise ValueError("a tube needs at least two distinct points")
    t = np.gradient(p, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n = np.empty_like(p)
    seed = np.eye(3)[np.argmin(np.abs(t[0]))]
    n[0] = np.cross(t[0], seed) / np.linalg.norm(np.cross(t[0], seed))
    for i in range(1, len(p)):  # parallel transport: project the previous normal off the new tangent
        v = n[i - 1] - t[i] * (n[i - 1] @ t[i])
        n[i] = v / np.linalg.norm(v)
    b = np.cross(t, n)
    angle = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.cos(angle)[None, :, None] * n[:, None, :] + np.sin(angle)[None, :, None] * b[:, None, :]
    verts = (p[:, None, :] + radius_mm * ring).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(len(p) - 1), np.arange(sides), indexing="ij")
    a, c = i * sides + j, i * sides + (j + 1) % sides
    quads = np.stack([a, c, a + sides, c, c + sides, a + sides], axis=-1).reshape(-1, 3)
    return _columns(verts), np.asfortranarray(quads.T.astype(np.int32))


def _set_mesh(meshcat: Meshcat, path: str, mesh: SurfaceMesh, rgba: Rgba) -> None:
    meshcat.SetTriangleMesh(path, _columns(mesh.vertices_mm), np.asfortranarray(mesh.faces.T), rgba)


def _add_anatomy(meshcat: Meshcat, anatomy: Anatomy) -> None:
    """Brain surface (semi-transparent) and ventricles in their own colour, world RAS mm."""
    if anatomy.ventricles is not None:
        _set_mesh(meshcat, "/anatomy/ventricles", anatomy.ventricles, VENTRICLE_RGBA)
    _set_mesh(meshcat, "/anatomy/brain", anatomy.brain, BRAIN_RGBA)
    # three.js sorts transparent objects by their origins, here both the world's: draw the
    # ventricles (inside) before the brain surface (around them)
    meshcat.SetProperty("/anatomy/ventricles/<object>", "renderOrder", 1.0)
    meshcat.SetProperty("/anatomy/brain/<object>", "renderOrder", 2.0)
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    meshcat.SetProperty("/Background", "top_color", [1.0, 1.0, 1.0])
    meshcat.SetProperty("/Background", "bottom_color", [0.78, 0.8, 0.86])


def _add_markers(meshcat: Meshcat, start, target) -> None:
    meshcat.SetObject("/start", Sphere(MARKER_RADIUS_MM), START_RGBA)
    meshcat.SetTransform("/start", RigidTransform(np.asarray(start, float)[:3]))
    meshcat.SetObject("/target", Sphere(MARKER_RADIUS_MM), TARGET_RGBA)
    meshcat.SetTransform("/target", RigidTransform(np.asarray(target, float)[:3]))


def camera_pose(anatomy: Anatomy, focus_points) -> tuple[np.ndarray, np.ndarray]:
    """(camera position, look-at point), world [mm]: looking at the point halfway between the
    middle of `focus_points` (N, 3) (the path) and the brain's centre from where the whole brain surface fits a CAMERA_FOV_DEG view, across the
    entry-to-target chord (the path's bends show) from the entry's side of the brain, then
    raised by CAMERA_ELEVATION (a little from above)."""
    focus = np.asarray(focus_points, float)
    brain = anatomy.brain.vertices_mm
    centre = (brain.min(axis=0) + brain.max(axis=0)) / 2
    target = ((focus.min(axis=0) + focus.max(axis=0)) / 2 + centre) / 2  # path nearer the middle, brain smaller
    chord = focus[-1] - focus[0]
    chord = chord / np.linalg.norm(chord) if np.linalg.norm(chord) > 1e-9 else np.zeros(3)
    side = focus[0] - centre
    side[2] = 0.0
    side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-9 else np.array([1.0, 0.0, 0.0])
    view = side - chord * (side @ chord)
    if np.linalg.norm(view) < 1e-6:  # a path along the chosen view: look from the front instead
        view = np.array([0.0, 1.0, 0.0]) - chord * chord[1]
    view = view / np.linalg.norm(view) + [0.0, 0.0, CAMERA_ELEVATION]
    view /= np.linalg.norm(view)
    towards_camera = (brain - target) @ view
    off_axis = np.linalg.norm(brain - target - towards_camera[:, None] * view, axis=1)
    # the nearest distance at which every vertex lies inside the (vertical) field of view
    distance = (off_axis / np.tan(np.radians(CAMERA_FOV_DEG) / 2) + towards_camera).max()
    return target + FRAME_MARGIN * distance * view, target


def frame_camera(meshcat: Meshcat, anatomy: Anatomy, focus_points) -> None:
    camera = Meshcat.PerspectiveCamera(fov=CAMERA_FOV_DEG, near=CAMERA_NEAR_MM, far=CAMERA_FAR_MM)
    meshcat.SetCamera(camera)
    position, target = camera_pose(anatomy, focus_points)
    meshcat.SetCameraPose(position, target)
    # Meshcat's point lights sit 2 units from the origin and reach 10 (fading as 1/d^2): inside a
    # brain in mm, so one goes to the camera and one above the far side, without range or fading.
    behind_above = 2 * target - position + [0.0, 0.0, np.linalg.norm(position - target)]
    for light, place, intensity in [("PointLightNegativeX", position, 0.9), ("PointLightPositiveX", behind_above, 0.4)]:
        meshcat.SetProperty(f"/Lights/{light}/<object>", "position", list(map(float, place)))
        meshcat.SetProperty(f"/Lights/{light}/<object>", "intensity", intensity)
        meshcat.SetProperty(f"/Lights/{light}/<object>", "distance", 0.0)
        meshcat.SetProperty(f"/Lights/{light}/<object>", "decay", 0.0)  # three.js's 1/d^2 is for metres


def write_plan3d_html(path, volume: RiskVolume, candidates, selected: int | None, start, target,
                      anatomy: Anatomy | None = None) -> None:
    """plan3d.html: the brain surface (semi-transparent) and ventricles of `volume`, every
    candidate as a thin line coloured by status, the selected one (index into `candidates`, or
    None) as a bold tube, and start and target marked; saved atomically (InputError if the file
    cannot be written).

    candidates: Candidate3D or (p (N, 3) world [mm], status or feasible flag) items;
    start, target: world points [mm] (only the first three entries of `start` are used);
    anatomy: the meshes of `volume` if already built (anatomy_meshes)."""
    candidates = as_candidates(candidates)
    anatomy = anatomy or anatomy_meshes(volume)
    meshcat = quiet_meshcat()
    _add_anatomy(meshcat, anatomy)
    for i, c in sorted(enumerate(candidates), key=lambda ic: ic[1].feasible):
        meshcat.SetLine(f"/candidates/{i}", _columns(c.p), 1.0, candidate_rgba(c))
    focus = [np.asarray(start, float)[:3], np.asarray(target, float)[:3]]
    if selected is not None:
        v, f = tube(candidates[selected].p, SELECTED_RADIUS_MM)
        meshcat.SetTriangleMesh("/selected", v, f, SELECTED_RGBA)
        focus = candidates[selected].p
    _add_markers(meshcat, start, target)
    frame_camera(meshcat, anatomy, focus)
    atomic_write_bytes(path, meshcat.StaticHtml().encode())


def tip_pose(p, quaternion_wxyz, length_mm: float) -> RigidTransform:
    """Pose of the drawn tip cylinder (Meshcat cylinders lie along their z-axis): z along T, the
    first column of R = [T N1 N2] given as a unit quaternion (w, x, y, z); origin half the
    cylinder's `length_mm` behind the tip point p [mm], so that the cylinder ends at p."""
    R = RotationMatrix(Quaternion(np.asarray(quaternion_wxyz, float) / np.linalg.norm(quaternion_wxyz))).matrix()
    T, N1, N2 = R.T
    return RigidTransform(RotationMatrix(np.column_stack([N1, N2, T])), np.asarray(p, float) - T * length_mm / 2)


def _add_trace(meshcat: Meshcat, log_p: np.ndarray, radius_mm: float) -> np.ndarray:
    """The travelled trace as TRACE_SEGMENTS tubes (hidden until the animation reaches them);
    returns the log index at which each one is complete."""
    bounds = np.linspace(0, len(log_p) - 1, TRACE_SEGMENTS + 1).astype(int)  # equal-time pieces
    ends = np.full(TRACE_SEGMENTS, -1)
    for j in range(TRACE_SEGMENTS):
        piece = log_p[bounds[j] : bounds[j + 1] + 1]
        length = np.linalg.norm(np.diff(piece, axis=0), axis=1).sum()
        if len(piece) < 2 or length < 1e-6:
            continue
        step = max(1, int(len(piece) * TRACE_SPACING_MM / length))
        v, f = tube(np.vstack([piece[::step], piece[-1:]]), radius_mm)
        meshcat.SetTriangleMesh(f"/trace/{j}", v, f, TRACE_RGBA)
        ends[j] = bounds[j + 1]
    return ends


def _add_replans(meshcat: Meshcat, replans) -> list[float]:
    """Each replanned path (t [s], p (N, 3) [mm]) as a bright and a faded line; their times."""
    for i, (_, p) in enumerate(replans):
        meshcat.SetLine(f"/replans/{i}/current", _columns(p), 3.0, REPLAN_RGBA)
        meshcat.SetLine(f"/replans/{i}/superseded", _columns(p), 2.0, SUPERSEDED_RGBA)
    return [float(t) for t, _ in replans]


def draw_planned_scene(meshcat: Meshcat, anatomy: Anatomy, planned) -> None:
    """The still part of a run's scene: brain and ventricles, the planned path (N, 3) world [mm]
    as a thin tube, start and target marked (also the live view's, sting_sim.live)."""
    _add_anatomy(meshcat, anatomy)
    v, f = tube(planned, PLANNED_RADIUS_MM)
    meshcat.SetTriangleMesh("/planned", v, f, PLANNED_RGBA)
    _add_markers(meshcat, planned[0], planned[-1])


def write_recording3d_html(path, volume: RiskVolume, planned, log_t, log_p, log_quaternion,
                           probe_diameter_mm: float, replans=(), anatomy: Anatomy | None = None) -> None:
    """recording3d.html: brain and ventricles semi-transparent, the planned path, and the probe
    tip animated (a cylinder of the probe's diameter along T, ending at the tip) with the
    travelled trace growing behind it; playback PLAYBACK_SPEEDUP times faster than the run.
    Saved atomically (InputError if the file cannot be written).

    planned: (N, 3) world [mm]; log_t (K,) [s] increasing; log_p (K, 3) world [mm];
    log_quaternion (K, 4) (w, x, y, z) of R = [T N1 N2]; replans: (t [s], p (N, 3) [mm]) of each
    replanned path, shown from its time on and faded once superseded."""
    planned, log_t, log_p = np.asarray(planned, float), np.asarray(log_t, float), np.asarray(log_p, float)
    log_q = np.asarray(log_quaternion, float)
    anatomy = anatomy or anatomy_meshes(volume)
    meshcat = quiet_meshcat()
    draw_planned_scene(meshcat, anatomy, planned)
    ends = _add_trace(meshcat, log_p, probe_diameter_mm / 2)
    times = _add_replans(meshcat, replans)
    tip_length = TIP_LENGTH_DIAMETERS * probe_diameter_mm
    meshcat.SetObject("/tip", Cylinder(probe_diameter_mm / 2, tip_length), TIP_RGBA)
    meshcat.StartRecording(FPS, False)
    animate_replans(meshcat, [t - log_t[0] for t in times])
    for j in np.flatnonzero(ends >= 0):
        meshcat.SetProperty(f"/trace/{j}", "visible", False, 0.0)
        meshcat.SetProperty(f"/trace/{j}", "visible", True, (log_t[ends[j]] - log_t[0]) / PLAYBACK_SPEEDUP)
    duration = (log_t[-1] - log_t[0]) / PLAYBACK_SPEEDUP
    for t in np.arange(0.0, duration + 1.0 / FPS, 1.0 / FPS):
        k = min(int(np.searchsorted(log_t, log_t[0] + t * PLAYBACK_SPEEDUP)), len(log_t) - 1)
        meshcat.SetTransform("/tip", tip_pose(log_p[k], log_q[k], tip_length), t)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    frame_camera(meshcat, anatomy, np.vstack([planned, log_p]))
    atomic_write_bytes(path, meshcat.StaticHtml().encode())

"""Meshcat recording of a run: a top-down 2-D view saved as one self-contained HTML file.

Scene (world frame of `planner.frame`, drawn in Meshcat's x-z plane so that the orthographic
2-D mode looks straight at it): the risk map as an unlit textured quad in its true grey levels,
the configuration-space outline, every candidate coloured by status, the selected path, and the
probe tip animated along the executed path with the inserted body (probe diameter wide) growing
behind it. Drake's Meshcat tone-maps materials by default, which shifts greys (255 shows as
226), so the map's material has tone mapping switched off.
"""

import json
import logging
import tempfile
from pathlib import Path

import cv2
import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams, Mesh, Rgba, Sphere
from pydrake.math import RigidTransform

from planner.io import atomic_write_bytes

TEXTURE_UPSCALE = 4  # nearest-neighbour, so pixel edges stay sharp when the texture is filtered
MAX_TEXTURE_PX = 4096  # ... but no further than this a side: the texture is embedded in the HTML
BODY_SEGMENTS = 120
PLAYBACK_SPEEDUP = 10.0  # the animation plays ten times faster than the insertion
FPS = 30
DEPTH = {"map": 0.0, "cspace": -0.1, "candidates": -0.2, "body": -0.3, "selected": -0.4, "tip": -2.5}
STATUS_RGBA = {"feasible": Rgba(0.17, 0.63, 0.17, 1), "curvature": Rgba(1.0, 0.5, 0.05, 1),
               "curvature_rate": Rgba(0.9, 0.76, 0.0, 1), "collision": Rgba(0.84, 0.15, 0.16, 1),
               "no_convergence": Rgba(0.5, 0.5, 0.5, 1)}
CAMERA_DEPTH = -100.0  # [mm] on Y, in front of everything drawn (within Drake's 2-D near/far of +-1000)
FIT_SCRIPT = """<script>
(function () {  // see _fit_window_to_pane
  const [cx, cy, hx, hy] = WINDOW;  // centre and half extents [mm]
  const meshcat_resize = viewer.set_3d_pane_size.bind(viewer);
  viewer.set_3d_pane_size = function (width, height) {
    meshcat_resize(width, height);
    const camera = viewer.camera;
    width = width || viewer.dom_element.offsetWidth;
    height = height || viewer.dom_element.offsetHeight;
    if (!camera.isOrthographicCamera || !(width > 0 && height > 0)) return;
    const mm_per_px = Math.max(2 * hx / width, 2 * hy / height);
    camera.left = cx - mm_per_px * width / 2;
    camera.right = cx + mm_per_px * width / 2;
    camera.top = cy + mm_per_px * height / 2;
    camera.bottom = cy - mm_per_px * height / 2;
    camera.updateProjectionMatrix();
    viewer.set_dirty();
  };
  viewer.set_3d_pane_size();
})();
</script>
"""


def _xz(x, y, depth):
    """World (x, y) [mm] to Meshcat points (3, N): x -> X, y -> Z, depth on Y (towards the camera)."""
    return np.vstack([x, np.full(len(x), depth), y]).astype(float).copy(order="F")


def _ribbon(x, y, width, depth):
    """Triangle strip of `width` [mm] along a polyline: (vertices 3xN, faces 3xM)."""
    dx, dy = np.gradient(x), np.gradient(y)
    norm = np.hypot(dx, dy) + 1e-12
    nx, ny = -dy / norm * width / 2, dx / norm * width / 2
    left, right = _xz(x + nx, y + ny, depth), _xz(x - nx, y - ny, depth)
    verts = np.empty((3, 2 * len(x)))
    verts[:, 0::2], verts[:, 1::2] = left, right
    k = np.arange(len(x) - 1) * 2
    faces = np.hstack([np.vstack([k, k + 1, k + 2]), np.vstack([k + 1, k + 3, k + 2])]).astype(np.int32)
    return verts.copy(order="F"), faces.copy(order="F")


def _add_map(meshcat, riskmap, folder: Path):
    scale = max(1, min(TEXTURE_UPSCALE, MAX_TEXTURE_PX // max(riskmap.levels.shape)))
    levels = cv2.resize(riskmap.levels, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(folder / "map.png"), levels)
    (folder / "map.mtl").write_text("newmtl map\nKa 0 0 0\nKd 0 0 0\nKs 0 0 0\nKe 1 1 1\nillum 0\nmap_Ke map.png\n")
    w, h = riskmap.grid.width_mm, riskmap.grid.height_mm
    (folder / "map.obj").write_text(
        f"mtllib map.mtl\nv 0 0 0\nv {w} 0 0\nv {w} 0 {h}\nv 0 0 {h}\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        "vn 0 -1 0\nusemtl map\nf 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n")
    meshcat.SetObject("/map", Mesh(str(folder / "map.obj")))  # emissive texture: unlit
    meshcat.SetProperty("/map/<object>", "material.toneMapped", False)
    meshcat.SetProperty("/map/<object>", "material.needsUpdate", True)


def _add_cspace_outline(meshcat, field_):
    contours, _ = cv2.findContours(field_.cspace.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    for i, c in enumerate(contours):
        c = np.vstack([c[:, 0, :], c[:1, 0, :]])
        x, y = field_.grid.pixel_centre(c[:, 1], c[:, 0])
        meshcat.SetLine(f"/cspace/{i}", _xz(x, y, DEPTH["cspace"]), 2.0, Rgba(1.0, 0.4, 0.8, 1))


def quiet_meshcat() -> Meshcat:
    """A Meshcat on any free port (so runs can share a machine) of localhost (Meshcat's default
    listens on every interface), opened without its INFO line: it only builds a scene for
    StaticHtml(), its server is never used."""
    params = MeshcatParams()
    params.port = 0
    params.host = "localhost"
    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.WARNING)
    try:
        return Meshcat(params)
    finally:
        drake_log.setLevel(level)


def write_recording(html_path, riskmap, field_, candidates, selected, log, probe_diameter_mm, window,
                    target_at=None):
    """Build the scene and the animation and save Meshcat's StaticHtml() atomically. With on-line
    replanning (log.replans), each replanned path appears at its replan time and fades once a
    newer one supersedes it; `target_at(t) -> (x, y)` [mm], if given, moves the target marker.

    candidates: [(status, x, y)] in mm; selected: (x, y) of the selected path or None;
    log: a SimLog; window: (x0, x1, y0, y1) [mm] in the planner frame, shown whole and centred in the
    browser pane at any size (the longer side of the pane shows more of the map around it)."""
    meshcat = quiet_meshcat()
    draw_plan_scene(meshcat, riskmap, field_, candidates, selected, window)
    _add_replans(meshcat, log.replans)
    _animate(meshcat, log, probe_diameter_mm, target_at)
    atomic_write_bytes(html_path, _fit_window_to_pane(meshcat.StaticHtml(), window).encode())


def draw_plan_scene(meshcat, riskmap, field_, candidates, selected, window) -> None:
    """The still part of the scene (module docstring): the map, the configuration-space outline,
    the candidates and the selected path, seen top-down over `window` (x0, x1, y0, y1) [mm];
    the arguments as write_recording's. Also the scene of the live view (sting_sim.live)."""
    with tempfile.TemporaryDirectory() as tmp:  # Meshcat reads the map's files at once
        _add_map(meshcat, riskmap, Path(tmp))
    _add_cspace_outline(meshcat, field_)
    for i, (status, x, y) in enumerate(candidates):
        meshcat.SetLine(f"/candidates/{i}", _xz(x, y, DEPTH["candidates"]), 1.5, STATUS_RGBA[status])
    if selected is not None:
        v, f = _ribbon(*selected, 0.8, DEPTH["selected"])
        meshcat.SetTriangleMesh("/selected", v, f, Rgba(0.0, 0.9, 1.0, 1))
    x0, x1, y0, y1 = window
    # The camera stays on the world's X = Z = 0 line: Meshcat's orbit controls turn it towards the origin.
    meshcat.Set2dRenderMode(RigidTransform([0.0, CAMERA_DEPTH, 0.0]), x0, x1, y0, y1)


def _fit_window_to_pane(html, window):
    """Make the viewer show `window` (x0, x1, y0, y1) [mm] whole and centred in a pane of any size.

    Meshcat's resize handler (viewer.set_3d_pane_size, called on load, on resize and when the camera is
    set) keeps an orthographic camera's left, top and bottom and sets right = left + pane width *
    (top - bottom) / pane height: the view stays anchored at its left edge and always spans the same
    height, so a wide pane shows empty space on the right and a tall one cuts the right side off. No
    fixed camera setting fits both, so the page wraps the handler: after Meshcat's own resizing, the
    frustum becomes the smallest one centred on the window that holds it at the pane's aspect ratio
    (frustum x, y are world x, y here, as the camera sits at x = y = 0)."""
    x0, x1, y0, y1 = (float(v) for v in window)
    script = FIT_SCRIPT.replace("WINDOW", json.dumps([(x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2]))
    if html.count("</body>") != 1 or "var viewer = new MeshCat.Viewer" not in html:
        raise RuntimeError("unexpected Meshcat StaticHtml layout")
    return html.replace("</body>", script + "</body>")


REPLAN_RGBA, SUPERSEDED_RGBA = Rgba(0.85, 0.1, 0.85, 1), Rgba(0.85, 0.1, 0.85, 0.25)


def _add_replans(meshcat, replans):
    """Each replanned path (sim.json "replans"), bright while it is followed, faded after; both
    lines are made now and shown or hidden by the animation (see _animate)."""
    from planner.curvature_path import CurvaturePath

    for i, r in enumerate(x for x in replans if x["status"] == "replanned"):
        smp = CurvaturePath(tuple(r["tip"][:3]), np.array(r["coeffs"]), r["length"]).sample(1.0)
        meshcat.SetLine(f"/replans/{i}/current", _xz(smp.x, smp.y, DEPTH["selected"] - 0.05), 3.0, REPLAN_RGBA)
        meshcat.SetLine(f"/replans/{i}/superseded", _xz(smp.x, smp.y, DEPTH["selected"] - 0.05), 2.0,
                        SUPERSEDED_RGBA)


def animate_replans(meshcat, times_s) -> None:
    """Replanned path i (meshcat paths /replans/i/current and /replans/i/superseded) appears at
    run time times_s[i] [s] and fades once the next one supersedes it (playback PLAYBACK_SPEEDUP
    times faster); call between StartRecording and StopRecording."""
    times = [t / PLAYBACK_SPEEDUP for t in times_s]
    for i, t in enumerate(times):
        nxt = times[i + 1] if i + 1 < len(times) else None
        meshcat.SetProperty(f"/replans/{i}/current", "visible", False, 0.0)
        meshcat.SetProperty(f"/replans/{i}/superseded", "visible", False, 0.0)
        meshcat.SetProperty(f"/replans/{i}/current", "visible", True, t)
        if nxt is not None:
            meshcat.SetProperty(f"/replans/{i}/current", "visible", False, nxt)
            meshcat.SetProperty(f"/replans/{i}/superseded", "visible", True, nxt)


def _animate(meshcat, log, probe_diameter_mm, target_at=None):
    """The tip moves along the executed path; the inserted body appears behind it; replanned
    paths appear and fade; the target marker moves with `target_at(t)`."""
    meshcat.SetObject("/tip", Sphere(probe_diameter_mm / 2), Rgba(1.0, 0.15, 0.15, 1))
    if target_at is not None:
        meshcat.SetObject("/target", Sphere(1.0), Rgba(0.1, 0.2, 1.0, 1))
    bounds = np.linspace(0, len(log.t) - 1, BODY_SEGMENTS + 1).astype(int)
    for j in range(BODY_SEGMENTS):
        a, b = bounds[j], bounds[j + 1] + 1
        if b - a < 2:  # a run that ended at its first sample has no body to draw
            continue
        v, f = _ribbon(log.x[a:b], log.y[a:b], probe_diameter_mm, DEPTH["body"])
        meshcat.SetTriangleMesh(f"/body/{j}", v, f, Rgba(1.0, 0.55, 0.1, 0.55))
    meshcat.StartRecording(FPS, False)
    animate_replans(meshcat, [r["t"] for r in log.replans if r["status"] == "replanned"])
    duration = log.t[-1] / PLAYBACK_SPEEDUP
    for j in range(BODY_SEGMENTS):
        meshcat.SetProperty(f"/body/{j}", "visible", False, 0.0)
        meshcat.SetProperty(f"/body/{j}", "visible", True, log.t[bounds[j + 1]] / PLAYBACK_SPEEDUP)
    for t in np.arange(0.0, duration + 1.0 / FPS, 1.0 / FPS):
        k = min(int(np.searchsorted(log.t, t * PLAYBACK_SPEEDUP)), len(log.t) - 1)
        X = RigidTransform([log.x[k], DEPTH["tip"], log.y[k]])
        meshcat.SetTransform("/tip", X, t)
        if target_at is not None:
            tx, ty = target_at(log.t[k])
            meshcat.SetTransform("/target", RigidTransform([tx, DEPTH["tip"], ty]), t)
    meshcat.StopRecording()
    meshcat.PublishRecording()

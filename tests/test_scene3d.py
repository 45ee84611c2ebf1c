"""The 3-D views: anatomy meshes in world coordinates, plan3d.html, recording3d.html and plan3d.png."""

import base64
import re

import msgpack
import numpy as np
import pytest
from matplotlib.image import imread
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RotationMatrix
from scipy.spatial.transform import Rotation

from planner.errors import InputError
from tests.conftest import CHROMIUM, screenshot
from planner.frame3d import VoxelGrid
from planner.volume import RiskVolume
from sting_sim.anatomy3d import anatomy_meshes, brain_mask, mask_surface, ventricle_mask
from sting_sim.figures3d import plan3d_figure, world_slice
from sting_sim.scene3d import camera_pose, tip_pose, write_plan3d_html, write_recording3d_html

CENTRE = np.array([10.0, -20.0, 30.0])  # world [mm]
RADIUS = 20.0
VENTRICLE_AT, POCKET_AT = CENTRE + [8.0, 0.0, 0.0], CENTRE + [-10.0, 0.0, 0.0]


def _rotation(axis, angle_deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return Rotation.from_rotvec(np.radians(angle_deg) * axis).as_matrix()


OBLIQUE_FLIPPED = (_rotation([1, 2, 3], 35.0), np.array([1.2, -0.9, 1.5]))  # rotated, a flipped and unequal axes
AXIS_ALIGNED = (np.eye(3), np.array([1.0, 1.0, 1.0]))


def _grid(rotation, sizes) -> VoxelGrid:
    """A grid whose middle voxel sits at CENTRE, big enough for a RADIUS ball and a margin."""
    shape = tuple(int(n) for n in np.ceil(2 * (RADIUS + 5) / np.abs(sizes)) + 1)
    linear = rotation @ np.diag(sizes)
    affine = np.eye(4)
    affine[:3, :3] = linear
    affine[:3, 3] = CENTRE - linear @ ((np.array(shape) - 1) / 2)
    return VoxelGrid(shape, affine)


def _head(rotation, sizes, inner=True) -> RiskVolume:
    """Avoid outside a RADIUS ball of Common; inside, optionally, a ventricle (Avoid ball wrapped
    in a 3 mm Warning band) and a sulcal pocket (Avoid ball in Common)."""
    grid = _grid(rotation, sizes)
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in grid.shape], indexing="ij"), axis=-1).reshape(-1, 3)
    world = grid.voxel_to_world(ijk).reshape(grid.shape + (3,))
    distance = lambda c: np.linalg.norm(world - c, axis=-1)  # noqa: E731
    levels = np.full(grid.shape, 255, np.uint8)
    levels[distance(CENTRE) < RADIUS] = 51
    if inner:
        levels[distance(VENTRICLE_AT) < 7.0] = 153
        levels[distance(VENTRICLE_AT) < 4.0] = 255
        levels[distance(POCKET_AT) < 4.5] = 255
    return RiskVolume(levels=levels, grid=grid)


@pytest.mark.parametrize("frame", [OBLIQUE_FLIPPED, AXIS_ALIGNED], ids=["oblique-flipped-anisotropic", "axis-aligned"])
def test_the_brain_surface_lies_on_the_world_sphere_within_a_voxel_and_faces_outward(frame):
    volume = _head(*frame)
    mesh = mask_surface(brain_mask(volume.levels), volume.grid, step_voxels=1)
    radius = np.linalg.norm(mesh.vertices_mm - CENTRE, axis=1)
    voxel = volume.grid.voxel_sizes_mm.max()
    assert np.abs(radius - RADIUS).max() < voxel
    assert abs(np.median(radius) - RADIUS) < 0.25 * voxel
    assert mesh.enclosed_volume_mm3() == pytest.approx(4 / 3 * np.pi * RADIUS**3, rel=0.05)
    a, b, c = (mesh.vertices_mm[mesh.faces[:, i]] for i in range(3))
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3 - CENTRE)
    assert (outward > 0).mean() > 0.99  # the flipped affine's mirrored winding is undone


def test_ventricles_are_the_enclosed_avoid_wrapped_in_warning_not_a_sulcal_pocket():
    volume = _head(*OBLIQUE_FLIPPED)
    mask = ventricle_mask(volume.levels, volume.grid)
    ijk = np.argwhere(mask)
    world = volume.grid.voxel_to_world(ijk)
    assert len(ijk) > 100
    assert np.linalg.norm(world - VENTRICLE_AT, axis=1).max() < 4.0
    anatomy = anatomy_meshes(volume)
    centre = anatomy.ventricles.vertices_mm.mean(axis=0)
    assert np.linalg.norm(centre - VENTRICLE_AT) < 1.0
    brain_radius = np.linalg.norm(anatomy.brain.vertices_mm - CENTRE, axis=1)
    assert brain_radius.min() > RADIUS - 2.0  # the inner Avoid is filled in: no surface inside


def test_an_empty_head_has_no_ventricles_and_an_all_avoid_volume_is_refused():
    volume = _head(*AXIS_ALIGNED, inner=False)
    assert anatomy_meshes(volume).ventricles is None
    nothing = RiskVolume(levels=np.full((8, 8, 8), 255, np.uint8), grid=VoxelGrid((8, 8, 8), np.eye(4)))
    with pytest.raises(InputError, match="no brain"):
        anatomy_meshes(nothing)


def html_commands(html: str) -> list[dict]:
    """Meshcat's StaticHtml commands (each a base64 msgpack data URL)."""
    urls = re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]*)"\)', html)
    return [msgpack.unpackb(base64.b64decode(u), raw=False, strict_map_key=False) for u in urls]


def _sheet(k: int) -> RiskVolume:
    """A brain one voxel thick: Accessible in slice k of 10 mm voxels, Avoid around it."""
    levels = np.full((30, 30, 6), 255, np.uint8)
    levels[5:25, 5:25, k] = 0
    return RiskVolume(levels, VoxelGrid(levels.shape, np.diag([2.0, 2.0, 10.0, 1.0])))


@pytest.mark.parametrize("k", [2, 3])
def test_a_brain_one_voxel_thick_is_drawn_whatever_the_parity_of_its_slice(k):
    """Marching cubes at the brain's step of 2 voxels stepped over slice 2 ("No surface found",
    after planning); the surface is then drawn at every voxel."""
    brain = anatomy_meshes(_sheet(k)).brain
    z = brain.vertices_mm[:, 2]
    assert brain.n_triangles > 100 and 10.0 * k - 10.0 <= z.min() < z.max() <= 10.0 * k + 10.0  # within a voxel


def test_plan3d_in_a_brain_one_voxel_thick_writes_its_scene(tmp_path, capsys):
    from planner.volume import save_risk_volume
    from sting_sim.cli import main

    save_risk_volume(_sheet(2), tmp_path / "sheet.nii.gz")
    code = main(["plan3d", "--volume", str(tmp_path / "sheet.nii.gz"), "--start", "12,30,20,1,0,0",
                 "--target", "40,31,20", "--count", "5", "--out", str(tmp_path / "o")])
    assert code in (0, 3), capsys.readouterr().err
    assert (tmp_path / "o" / "plan3d.html").stat().st_size > 10_000


def _assert_self_contained(html: str) -> None:
    assert not re.search(r"<(script|link|img)[^>]+(src|href)\s*=", html)
    literal_fetches = re.findall(r'fetch\("([^"]{0,30})', html)
    assert literal_fetches and all(u.startswith("data:") for u in literal_fetches)


def _geometry(commands, path):
    (cmd,) = [c for c in commands if c["type"] == "set_object" and c["path"] == path]
    data = cmd["object"]["geometries"][0]["data"]
    vertices = np.frombuffer(data["attributes"]["position"]["array"].data, np.float32).reshape(-1, 3)
    faces = np.frombuffer(data["index"]["array"].data, np.uint32).reshape(-1, 3)
    return vertices, faces


def _path(n=60):
    s = np.linspace(0.0, 1.0, n)[:, None]
    start, target = CENTRE + [0.0, 5.0, RADIUS - 1.0], CENTRE + [0.0, 0.0, -5.0]
    return start + s * (target - start) + 4.0 * np.sin(np.pi * s) * np.array([1.0, 0.0, 0.0])


def test_plan3d_html_is_self_contained_and_holds_the_world_meshes_candidates_and_selected_path(tmp_path):
    volume = _head(*OBLIQUE_FLIPPED)
    anatomy = anatomy_meshes(volume)
    path = _path()
    candidates = [(path, "feasible"), (path + [2.0, 0.0, 0.0], "collision"), (path - [2.0, 0.0, 0.0], False)]
    out = tmp_path / "plan3d.html"
    write_plan3d_html(out, volume, candidates, 0, path[0], path[-1], anatomy)
    html = out.read_text()
    _assert_self_contained(html)
    commands = html_commands(html)
    vertices, faces = _geometry(commands, "/anatomy/brain")
    np.testing.assert_allclose(vertices, anatomy.brain.vertices_mm, atol=1e-4)  # world mm, as built
    np.testing.assert_array_equal(faces, anatomy.brain.faces)
    assert len(_geometry(commands, "/anatomy/ventricles")[1]) == anatomy.ventricles.n_triangles
    tube_vertices, _ = _geometry(commands, "/selected")
    assert np.abs(np.linalg.norm(tube_vertices[:10] - path[0], axis=1) - 0.8).max() < 1e-3
    lines = {c["path"] for c in commands if c["type"] == "set_object" and c["path"].startswith("/candidates/")}
    assert lines == {"/candidates/0", "/candidates/1", "/candidates/2"}
    (camera,) = [c["object"]["object"] for c in commands
                 if c.get("path") == "/Cameras/default/rotated" and c["type"] == "set_object"]
    (target,) = [c["value"] for c in commands if c["type"] == "set_target"]
    (position,) = [c["value"] for c in commands
                   if c.get("path") == "/Cameras/default/rotated/<object>" and c.get("property") == "position"]
    target, position = (np.array([x, -z, y]) for x, y, z in (target, position))  # three.js is y-up
    np.testing.assert_allclose(np.vstack(camera_pose(anatomy, path)), [position, target], atol=1e-6)
    middle = (path.min(axis=0) + path.max(axis=0)) / 2
    assert np.linalg.norm(target - (middle + CENTRE) / 2) < 1.0  # between the path's middle and the brain's
    assert position[2] > target[2]  # from above
    to_brain = anatomy.brain.vertices_mm - position
    off_axis = np.degrees(np.arccos(to_brain @ (target - position) / np.linalg.norm(to_brain, axis=1)
                                    / np.linalg.norm(target - position)))
    assert off_axis.max() < camera["fov"] / 2  # the whole brain is in view ...
    assert off_axis.max() > 0.8 * camera["fov"] / 2  # ... and fills it
    assert np.linalg.norm(to_brain, axis=1).max() < camera["far"]


def _straight_log(direction, n=200, speed=1.0):
    T = np.asarray(direction, float) / np.linalg.norm(direction)
    R = RotationMatrix.MakeFromOneVector(T, 0)  # its first column is T
    q = R.ToQuaternion()
    t = np.linspace(0.0, 20.0, n)
    p = CENTRE + [0.0, 0.0, RADIUS - 2.0] + (speed * t)[:, None] * T
    return t, p, np.tile([q.w(), q.x(), q.y(), q.z()], (n, 1)), T


def test_tip_pose_lays_the_cylinder_along_T_and_ends_it_at_the_tip():
    _, p, quaternion, T = _straight_log([0.3, -0.2, -1.0], n=2)
    pose = tip_pose(p[1], quaternion[1], 10.0)
    np.testing.assert_allclose(pose.rotation().matrix()[:, 2], T, atol=1e-12)
    np.testing.assert_allclose(pose.translation() + 5.0 * T, p[1], atol=1e-12)


def test_recording3d_html_animates_the_tip_along_the_log_and_grows_the_trace(tmp_path):
    volume = _head(*AXIS_ALIGNED)
    t, p, quaternion, T = _straight_log([0.3, -0.2, -1.0])
    out = tmp_path / "recording3d.html"
    write_recording3d_html(out, volume, p[::10], t, p, quaternion, 4.0, replans=[(10.0, p[100:])])
    html = out.read_text()
    _assert_self_contained(html)
    commands = html_commands(html)
    (animation,) = [c for c in commands if c["type"] == "set_animation"]
    clips = {a["path"]: a["clip"] for a in animation["animations"]}
    tracks = {tr["name"]: tr["keys"] for tr in clips["/tip"]["tracks"]}
    positions = np.array([k["value"] for k in tracks[".position"]])
    assert len(positions) >= 2 * 30  # 20 s at 10x is 2 s at 30 frames/s
    tip_end = positions + 5.0 * T  # the 10 mm tip cylinder's centre is 5 mm behind the tip
    assert np.abs(np.cross(tip_end - p[0], T)).max() < 1e-6  # every frame on the logged line
    np.testing.assert_allclose(tip_end[[0, -1]], p[[0, -1]], atol=1e-6)
    x, y, z, w = tracks[".quaternion"][0]["value"]  # three.js order
    axis = RotationMatrix(Quaternion(w, x, y, z)).matrix()[:, 2]
    np.testing.assert_allclose(axis, T, atol=1e-9)
    shown_at = [[k["time"] for k in clips[f"/trace/{j}"]["tracks"][0]["keys"] if k["value"]][0] for j in range(120)]
    assert np.all(np.diff(shown_at) >= 0) and shown_at[-1] == pytest.approx(60, abs=1)  # frames: 20 s / 10 * 30
    assert "/replans/0/current" in clips


def _cyan_pixels(png) -> int:
    image = imread(png)[..., :3]
    return int(((image[..., 0] < 0.25) & (image[..., 1] > 0.8) & (image[..., 2] > 0.9)).sum())


def test_plan3d_png_has_its_size_and_the_selected_path_drawn_over_the_slices(tmp_path):
    volume = _head(*OBLIQUE_FLIPPED)
    path = _path()
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    kappa = np.column_stack([np.sin(s / 10) * 0.01, np.zeros_like(s)])
    with_path, without = tmp_path / "plan3d.png", tmp_path / "none.png"
    plan3d_figure(volume, s, path, kappa, [(path + [3.0, 0, 0], False)], path[0], path[-1], with_path,
                  title="test", kappa_max=0.02, dkappa=np.gradient(kappa[:, 0], s), dkappa_max=0.003)
    plan3d_figure(volume, None, None, None, [(path + [3.0, 0, 0], False)], path[0], path[-1], without)
    image = imread(with_path)
    assert image.shape[:2] == (1155, 1760)  # 16 x 10.5 in at 110 dpi
    assert _cyan_pixels(with_path) > 500  # the bold selected path, in three slices
    assert _cyan_pixels(without) == 0


def test_world_slices_resample_an_oblique_volume_through_its_affine():
    volume = _head(*OBLIQUE_FLIPPED, inner=False)
    for axis in range(3):
        image, extent, _ = world_slice(volume, axis, CENTRE[axis], spacing_mm=0.5)
        inside = (image != 255).sum() * 0.25  # [mm^2]
        assert inside == pytest.approx(np.pi * RADIUS**2, rel=0.04)
        rows, cols = np.nonzero(image != 255)
        middle = np.array([extent[0] + (cols.mean() + 0.5) * 0.5, extent[2] + (rows.mean() + 0.5) * 0.5])
        np.testing.assert_allclose(middle, np.delete(CENTRE, axis), atol=0.5)


def test_an_unwritable_output_folder_gives_a_one_line_error(tmp_path):
    volume = _head(*AXIS_ALIGNED, inner=False)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    path = _path()
    t, p, quaternion, _ = _straight_log([0.0, 0.0, -1.0], n=20)
    with pytest.raises(InputError, match="cannot write .*a_file"):
        write_plan3d_html(blocker / "plan3d.html", volume, [(path, True)], None, path[0], path[-1])
    with pytest.raises(InputError, match="cannot write .*a_file"):
        write_recording3d_html(blocker / "recording3d.html", volume, path, t, p, quaternion, 4.0)
    with pytest.raises(InputError, match="cannot write .*a_file"):
        plan3d_figure(volume, None, None, None, [], path[0], path[-1], blocker / "plan3d.png")


@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (installed by .ci/run)")
def test_plan3d_html_shows_the_brain_and_the_selected_path_framed_in_chromium(tmp_path):
    """Rendered offline: the lit brain fills most of the pane's height without leaving it (the
    camera's far plane and lights suit mm), and the cyan selected path shows inside it."""
    volume = _head(*OBLIQUE_FLIPPED)
    path = _path()
    write_plan3d_html(tmp_path / "plan3d.html", volume, [(path, True)], 0, path[0], path[-1])
    shot = tmp_path / "shot.png"
    screenshot(tmp_path / "plan3d.html", shot, 1200, 900)
    image = (imread(shot)[..., :3] * 255).astype(int)
    assert image.shape[:2] == (900, 1200)
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    brain = (r > g + 12) & (r > b + 12)  # the pinkish surface over a grey-blue background
    rows, cols = np.nonzero(brain)
    assert 0.5 * 900 < rows.max() - rows.min() < 900 - 4 and cols.min() > 0 and cols.max() < 1199
    cyan = (r < 90) & (g > r + 60) & (b > r + 60)
    assert cyan.sum() > 100
    cyan_rows, cyan_cols = np.nonzero(cyan)
    assert rows.min() <= cyan_rows.min() and cyan_rows.max() <= rows.max()
    assert cols.min() <= cyan_cols.min() and cyan_cols.max() <= cols.max()

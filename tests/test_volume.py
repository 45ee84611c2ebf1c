"""The 3-D frame (one affine, voxel <-> world), risk volumes on disk and the 3-D clearance field."""

import gzip

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planner.cspace3d import build_clearance_field_3d
from planner.errors import InputError
from planner.frame3d import VoxelGrid
from planner.riskmap import AVOID
from planner.volume import RiskVolume, load_risk_volume, save_risk_volume

nib = pytest.importorskip("nibabel")


def affine(linear, origin=(0.0, 0.0, 0.0)):
    a = np.eye(4)
    a[:3, :3], a[:3, 3] = linear, origin
    return a


ROTATION = Rotation.from_euler("xyz", [20, -35, 50], degrees=True).as_matrix()
AFFINES = {
    "identity": affine(np.eye(3)),
    "anisotropic": affine(np.diag([0.7, 1.3, 2.5]), (-90, -126, -72)),
    "flipped": affine(np.diag([-1.0, 1.0, -2.0]), (90, -126, 72)),
    "oblique": affine(ROTATION @ np.diag([0.9, 1.1, 1.6]), (12.5, -40, 7)),
    "oblique flipped": affine(ROTATION @ np.diag([-1.0, 0.8, 1.2]), (-3, 4, 5)),
}


@pytest.mark.parametrize("name", AFFINES)
def test_voxel_to_world_to_voxel_is_exact(name):
    grid = VoxelGrid((20, 30, 40), AFFINES[name])
    ijk = np.random.default_rng(1).uniform(-5, 45, (500, 3))
    assert np.allclose(grid.world_to_voxel(grid.voxel_to_world(ijk)), ijk, atol=1e-9, rtol=0)
    centre = grid.voxel_to_world([[3, 4, 5]])
    assert np.allclose(centre[0], (AFFINES[name] @ [3, 4, 5, 1])[:3], atol=1e-12)


@pytest.mark.parametrize("name", AFFINES)
def test_contains_is_half_a_voxel_around_the_centres(name):
    grid = VoxelGrid((4, 5, 6), AFFINES[name])
    inside = grid.voxel_to_world([[-0.49, 0, 0], [3.49, 4.49, 5.49], [0, 0, 0]])
    outside = grid.voxel_to_world([[-0.51, 0, 0], [0, 4.51, 0], [0, 0, 5.51]])
    assert grid.contains(inside).all() and not grid.contains(outside).any()


@pytest.mark.parametrize("name", AFFINES)
def test_trilinear_gradient_is_exact_against_central_differences(name):
    rng = np.random.default_rng(2)
    grid = VoxelGrid((6, 7, 8), AFFINES[name])
    field = rng.normal(size=grid.shape)
    # points strictly inside cells (away from the kinks at cell faces)
    ijk = np.floor(rng.uniform(0, 5, (200, 3))) + rng.uniform(0.1, 0.9, (200, 3))
    points = grid.voxel_to_world(ijk)
    value, grad = grid.trilinear_with_gradient(field, points)
    assert np.allclose(value, grid.sample_trilinear(field, points), atol=1e-12)
    beyond = grid.voxel_to_world(rng.uniform(-3, 10, (200, 3)))  # held at the faces by both
    assert np.allclose(grid.trilinear_with_gradient(field, beyond)[0], grid.sample_trilinear(field, beyond), atol=1e-12)
    points = np.vstack([points, beyond])
    grad = grid.trilinear_with_gradient(field, points)[1]
    h = 1e-6
    for axis in range(3):
        step = np.zeros(3)
        step[axis] = h
        fd = (grid.sample_trilinear(field, points + step) - grid.sample_trilinear(field, points - step)) / (2 * h)
        assert np.allclose(grad[:, axis], fd, atol=1e-6)


def test_trilinear_is_exact_on_a_linear_field():
    grid = VoxelGrid((5, 6, 7), AFFINES["oblique"])
    ijk = np.stack(np.meshgrid(*map(np.arange, grid.shape), indexing="ij"), axis=-1).reshape(-1, 3)
    g = np.array([0.3, -1.2, 2.0])
    field = (grid.voxel_to_world(ijk) @ g).reshape(grid.shape)
    points = grid.voxel_to_world(np.random.default_rng(3).uniform(0, 4, (100, 3)))
    value, grad = grid.trilinear_with_gradient(field, points)
    assert np.allclose(value, points @ g, atol=1e-9) and np.allclose(grad, g, atol=1e-9)


@pytest.mark.parametrize("bad, words", [
    (np.diag([1.0, 0.0, 1.0, 1.0]), "not invertible"),
    (affine(np.full((3, 3), 1.0)), "not invertible"),
    (np.where(np.eye(4) > 0, np.nan, 0.0), "non-finite"),
    (np.eye(3), "4x4"),
])
def test_bad_affines_are_rejected(bad, words):
    with pytest.raises(InputError, match=words):
        VoxelGrid((2, 2, 2), bad)


def test_non_3d_shapes_are_rejected():
    for shape in [(4, 4), (4, 4, 4, 2), (4, 0, 4)]:
        with pytest.raises(InputError, match="3-D"):
            VoxelGrid(shape, np.eye(4))


def random_volume(name, shape=(9, 10, 11), seed=0):
    levels = np.random.default_rng(seed).choice(np.array([0, 51, 102, 153, 204, 255], np.uint8), shape)
    return RiskVolume(levels, VoxelGrid(shape, AFFINES[name]))


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz"])
@pytest.mark.parametrize("name", ["flipped", "oblique"])
def test_save_and_load_keep_levels_and_affine(tmp_path, suffix, name):
    vol = random_volume(name)
    save_risk_volume(vol, tmp_path / f"v{suffix}")
    img = nib.load(tmp_path / f"v{suffix}")
    assert img.get_data_dtype() == np.uint8
    assert np.allclose(img.get_qform(), vol.grid.affine, atol=1e-5) and np.allclose(img.get_sform(), vol.grid.affine, atol=1e-5)
    back = load_risk_volume(tmp_path / f"v{suffix}")
    assert np.array_equal(back.levels, vol.levels) and back.grid.shape == vol.grid.shape
    assert np.allclose(back.grid.affine, vol.grid.affine, atol=1e-5)  # NIfTI stores float32
    if suffix == ".nii.gz":
        gzip.decompress((tmp_path / "v.nii.gz").read_bytes())  # really gzipped


def nifti(tmp_path, data, aff=None, name="x.nii.gz"):
    path = tmp_path / name
    nib.save(nib.Nifti1Image(data, np.eye(4) if aff is None else aff), path)
    return path


def test_bad_risk_volumes_are_rejected(tmp_path):
    (tmp_path / "not.nii").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(400))
    cases = [
        (tmp_path / "not.nii", "not a readable NIfTI"),
        (tmp_path / "missing.nii", "not found"),
        (nifti(tmp_path, np.zeros((3, 3, 3, 2), np.uint8), name="4d.nii"), "got shape (3, 3, 3, 2)"),
        (nifti(tmp_path, np.full((3, 3, 3), 50, np.uint8), name="lvl.nii"), "not one of the levels"),
        (nifti(tmp_path, np.full((3, 3, 3), 51.5, np.float32), name="f.nii"), "not whole numbers"),
    ]
    for path, words in cases:
        with pytest.raises(InputError, match=words.replace("(", r"\(").replace(")", r"\)")):
            load_risk_volume(path)


def test_a_trailing_singleton_time_axis_is_squeezed(tmp_path):
    vol = load_risk_volume(nifti(tmp_path, np.full((3, 4, 5, 1), 51, np.int16)))
    assert vol.levels.shape == (3, 4, 5) and vol.levels.dtype == np.uint8


def test_the_size_limit_is_checked_from_the_header(tmp_path, monkeypatch):
    import planner.volume

    monkeypatch.setattr(planner.volume, "MAX_VOXELS", 26)
    with pytest.raises(InputError, match="exceed the limit of 26"):
        load_risk_volume(nifti(tmp_path, np.zeros((3, 3, 3), np.uint8)))


def one_voxel_volume(name):
    levels = np.zeros((15, 16, 17), np.uint8)
    levels[7, 8, 9] = AVOID
    return RiskVolume(levels, VoxelGrid(levels.shape, AFFINES[name]))


@pytest.mark.parametrize("name", ["anisotropic", "flipped", "oblique", "oblique flipped"])
def test_3d_distance_is_euclidean_to_the_avoid_voxel_centre(name):
    vol = one_voxel_volume(name)
    field = build_clearance_field_3d(vol, clearance_mm=4.0)
    ijk = np.stack(np.meshgrid(*map(np.arange, vol.grid.shape), indexing="ij"), axis=-1).reshape(-1, 3)
    centre = vol.grid.voxel_to_world([[7, 8, 9]])[0]
    true = np.linalg.norm(vol.grid.voxel_to_world(ijk) - centre, axis=1).reshape(vol.grid.shape)
    assert np.allclose(field.distance_mm, true, atol=1e-9)
    clear_cut = np.abs(true - 4.0) > 1e-9  # rounding decides a centre at exactly D_c
    assert np.array_equal(field.cspace[clear_cut], (true < 4.0)[clear_cut])
    assert field.signed_mm[7, 8, 9] < 0 and np.all(field.signed_mm[true > 0.5] > 0)


def test_3d_signed_distance_gradient_points_away_from_avoid():
    vol = one_voxel_volume("oblique")
    field = build_clearance_field_3d(vol, clearance_mm=4.0)
    centre = vol.grid.voxel_to_world([[7, 8, 9]])[0]
    points = centre + np.random.default_rng(4).normal(size=(50, 3)) * 3
    value, grad = field.signed_with_gradient(points)
    assert np.allclose(value, field.signed_distance_at(points), atol=1e-12)
    away = points - centre
    assert np.all(np.einsum("ij,ij->i", grad, away) > 0)


def test_a_sheared_volume_has_no_clearance_field():
    shear = affine([[1.0, 0.3, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    vol = RiskVolume(np.zeros((3, 3, 3), np.uint8), VoxelGrid((3, 3, 3), shear))
    with pytest.raises(InputError, match="sheared"):
        build_clearance_field_3d(vol, 4.0)

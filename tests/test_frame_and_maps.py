"""The world frame, risk-map loading and its rejections."""

import cv2
import numpy as np
import pytest

from planner.errors import InputError
from planner.frame import Grid
from planner.riskmap import AVOID, RiskMap, load_riskmap, save_riskmap
from planner.synthetic import synthetic_map


def asymmetric_map():
    """10 rows x 20 cols; one Avoid pixel at PNG row 2, column 7 (upper left part)."""
    levels = np.zeros((10, 20), np.uint8)
    levels[2, 7] = AVOID
    levels[9, :] = 51  # bottom row (y in [0, 1) mm) is Common
    return levels


def test_png_pixel_covers_the_documented_world_square():
    grid = Grid((10, 20), mm_per_px=1.0)
    # PNG pixel (row 2, col 7) covers x in [7, 8), y in [10-1-2, 10-2) = [7, 8)
    assert grid.pixel_centre(2, 7) == (7.5, 7.5)
    assert tuple(map(int, grid.pixel_index(7.0, 7.0))) == (2, 7)
    assert tuple(map(int, grid.pixel_index(7.999, 7.999))) == (2, 7)
    assert tuple(map(int, grid.pixel_index(8.0, 7.5))) == (2, 8)
    assert tuple(map(int, grid.pixel_index(7.5, 8.0))) == (1, 7)  # y up = row up


def test_bottom_row_of_the_png_is_y_zero(tmp_path):
    path = tmp_path / "asym.png"
    cv2.imwrite(str(path), asymmetric_map())
    m = load_riskmap(path)
    r, c = m.grid.pixel_index(3.2, 0.4)
    assert m.levels[r, c] == 51
    r, c = m.grid.pixel_index(7.5, 7.5)
    assert m.levels[r, c] == AVOID
    assert m.grid.width_mm == 20 and m.grid.height_mm == 10


def test_sidecar_sets_scale_and_contains_uses_it(tmp_path):
    path = tmp_path / "half.png"
    cv2.imwrite(str(path), asymmetric_map())
    path.with_suffix(".toml").write_text('mm_per_px = 0.5\nprovenance = "test"\n')
    m = load_riskmap(path)
    assert m.mm_per_px == 0.5 and m.provenance == "test"
    assert m.grid.contains(9.9, 4.9) and not m.grid.contains(10.0, 1.0) and not m.grid.contains(1.0, -0.1)
    assert m.grid.pixel_centre(2, 7) == (3.75, 3.75)


def test_save_and_load_round_trip(tmp_path):
    m = synthetic_map(seed=3, shape=(40, 50))
    save_riskmap(m, tmp_path / "m.png")
    back = load_riskmap(tmp_path / "m.png")
    assert np.array_equal(back.levels, m.levels) and back.mm_per_px == m.mm_per_px


def test_synthetic_map_is_seeded():
    a, b, c = synthetic_map(1), synthetic_map(1), synthetic_map(2)
    assert np.array_equal(a.levels, b.levels) and not np.array_equal(a.levels, c.levels)
    assert a.avoid.any() and (a.levels == 0).any()


@pytest.mark.parametrize("make, message", [
    (lambda: np.zeros((5, 5, 3), np.uint8), "3 channels"),
    (lambda: np.full((5, 5), 100, np.uint8), "not one of the levels"),
    (lambda: np.zeros((5, 5), np.uint16), "uint16"),
])
def test_bad_images_are_rejected(tmp_path, make, message):
    path = tmp_path / "bad.png"
    cv2.imwrite(str(path), make())
    with pytest.raises(InputError, match=message):
        load_riskmap(path)


def test_missing_corrupt_and_bad_sidecar(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_riskmap(tmp_path / "nope.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="not a readable image"):
        load_riskmap(tmp_path / "junk.png")
    cv2.imwrite(str(tmp_path / "m.png"), asymmetric_map())
    (tmp_path / "m.toml").write_text("mm_per_pix = 1\n")
    with pytest.raises(InputError, match="unknown keys"):
        load_riskmap(tmp_path / "m.png")
    (tmp_path / "m.toml").write_text("mm_per_px = -1\n")
    with pytest.raises(InputError, match="positive"):
        load_riskmap(tmp_path / "m.png")
    (tmp_path / "m.toml").write_text("mm_per_px = [\n")
    with pytest.raises(InputError, match="malformed TOML"):
        load_riskmap(tmp_path / "m.png")


def test_bundled_default_map_has_all_six_levels():
    from planner.bundled import DEFAULT_MAP

    m = load_riskmap(DEFAULT_MAP)
    assert m.levels.shape == (200, 200)
    assert set(np.unique(m.levels)) == {0, 51, 102, 153, 204, 255}
    assert "McGill" in m.provenance
    assert isinstance(m, RiskMap)


def test_bilinear_sampling_is_scipys_map_coordinates_to_the_last_bit():
    from scipy.ndimage import map_coordinates

    from planner.frame import interpolate_linear

    rng = np.random.default_rng(0)
    field = rng.normal(size=(40, 60)) * 50
    row, col = rng.uniform(-3, 43, 20000), rng.uniform(-3, 63, 20000)  # beyond the edges too
    row[:500] = np.round(row[:500])  # exactly on pixel rows, and the last one
    col[500:1000] = np.round(col[500:1000] * 4) / 4
    row[1000], col[1001], row[1002], row[1003], col[1003] = np.nan, np.inf, -np.inf, 39.0, 59.0
    ours = interpolate_linear(field, row, col)
    ref = map_coordinates(field, np.stack([row, col]), order=1, mode="nearest")
    assert np.array_equal(ours.view(np.int64), ref.view(np.int64))  # NaN where scipy gives NaN


def test_sample_bilinear_holds_the_edge_value_and_is_exact_at_centres():
    grid = Grid((4, 5), mm_per_px=2.0)
    field = np.arange(20, dtype=float).reshape(4, 5)
    x, y = grid.pixel_centre(*np.mgrid[0:4, 0:5])
    assert np.array_equal(grid.sample_bilinear(field, x, y), field)
    assert grid.sample_bilinear(field, -5.0, 100.0) == field[0, 0]  # top-left, beyond the map
    assert grid.sample_bilinear(field, 2.0, 6.0) == pytest.approx(np.mean(field[:2, :2]))

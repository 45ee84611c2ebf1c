"""Clearance field and configuration space against analytic distances."""

import numpy as np
import pytest

from planner.cspace import build_clearance_field, configuration_space
from planner.riskmap import AVOID, RiskMap
from planner.synthetic import synthetic_map


def one_pixel_map(mm_per_px=1.0):
    levels = np.zeros((41, 61), np.uint8)
    levels[10, 40] = AVOID  # centre at x = 40.5, y = 41 - 10 - 0.5 = 30.5 (times mm_per_px)
    return RiskMap(levels=levels, mm_per_px=mm_per_px)


@pytest.mark.parametrize("mm", [1.0, 0.5])
def test_distance_to_one_avoid_pixel_is_euclidean_to_its_centre(mm):
    field = build_clearance_field(one_pixel_map(mm), clearance_mm=4.0)
    cx, cy = 40.5 * mm, 30.5 * mm
    rows, cols = np.mgrid[0:41, 0:61]
    x, y = field.grid.pixel_centre(rows, cols)
    assert np.allclose(field.distance_mm, np.hypot(x - cx, y - cy), atol=1e-12)
    # off the grid, bilinear: within h^2 / (8 (d - 0.71 h)) of the true distance
    rng = np.random.default_rng(0)
    px, py = rng.uniform(5, 55, 500) * mm, rng.uniform(5, 38, 500) * mm
    true = np.hypot(px - cx, py - cy)
    far = true > 3 * mm
    err = np.abs(field.distance_at(px, py) - true)[far]
    assert np.all(err <= mm * mm / (8 * (true[far] - 0.71 * mm)))


def test_half_plane_distance_is_exact_everywhere():
    levels = np.zeros((30, 50), np.uint8)
    levels[:, :12] = AVOID  # Avoid centres up to x = 11.5
    field = build_clearance_field(RiskMap(levels=levels), clearance_mm=4.0)
    x = np.linspace(11.5, 49.5, 200)
    y = np.full_like(x, 13.3)
    assert np.allclose(field.distance_at(x, y), x - 11.5, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("clearance", [4.0, 2.5, 6.3])
def test_opencv_dilation_equals_the_distance_threshold(seed, clearance):
    m = synthetic_map(seed, shape=(90, 120))
    field = build_clearance_field(m, clearance_mm=clearance)
    assert np.array_equal(field.cspace, field.distance_mm < clearance)
    assert np.array_equal(configuration_space(m.avoid, clearance, 1.0), field.cspace)


def test_signed_distance_is_negative_inside_avoid():
    levels = np.zeros((30, 30), np.uint8)
    levels[10:20, 10:20] = AVOID
    field = build_clearance_field(RiskMap(levels=levels), 4.0)
    assert field.signed_distance_at(15.0, 15.0) < -3.5  # centre of a 10 mm block
    assert field.signed_distance_at(25.5, 15.0) == pytest.approx(25.5 - 19.5)


def test_probe_clearance_is_radius_plus_control_error():
    from planner.probe import load_probe
    from planner.bundled import DEFAULT_PROBE

    probe = load_probe(DEFAULT_PROBE)
    assert probe.clearance_mm == 4.0
    assert probe.k_offset_per_mm2 * probe.offset_max_mm == pytest.approx(probe.kappa_max_per_mm)


def _scipy_edt(mask, sampling):
    from scipy.ndimage import distance_transform_edt

    return distance_transform_edt(mask, sampling=sampling)


def test_opencv_edt_is_scipys_exact_edt_to_the_last_bit_on_the_bundled_map():
    from planner.bundled import DEFAULT_MAP
    from planner.cspace import exact_edt
    from planner.riskmap import load_riskmap

    avoid = load_riskmap(DEFAULT_MAP).avoid
    for mask in (~avoid, avoid):
        assert np.array_equal(exact_edt(mask, 1.0), _scipy_edt(mask, 1.0))


@pytest.mark.parametrize("shape, fraction, mm", [((90, 120), 0.002, 1.0), ((600, 500), 0.0005, 1.0),
                                                 ((300, 200), 0.001, 0.5), ((200, 300), 0.001, 2.0)])
def test_opencv_edt_equals_scipys_on_random_masks(shape, fraction, mm):
    from planner.cspace import exact_edt

    mask = np.random.default_rng(3).random(shape) >= fraction  # True = far from the sparse False cells
    ours, ref = exact_edt(mask, mm), _scipy_edt(mask, mm)
    assert ref.max() > 20 * mm  # long distances, not only neighbours
    if mm == 1.0:
        assert np.array_equal(ours, ref)
    else:  # sqrt(n) h against scipy's sqrt((dr h)^2 + (dc h)^2): round-off only
        assert np.allclose(ours, ref, rtol=1e-15, atol=0)


def test_edt_beyond_float32_exactness_goes_to_scipy():
    from planner.cspace import EXACT_FLOAT32_EDT_PX, exact_edt

    mask = np.ones((3, 2300), bool)
    mask[1, 0] = False
    ours = exact_edt(mask, 1.0)
    assert ours.max() > EXACT_FLOAT32_EDT_PX
    assert np.array_equal(ours, _scipy_edt(mask, 1.0))

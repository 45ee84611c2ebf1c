"""The atlas rules are written once: a slice extruded into a volume is classified in 3-D, away
from its ends, exactly as the slice is in 2-D."""

import numpy as np
import pytest
from scipy import ndimage as ndi

from planner.cspace import ball_kernel, disk_kernel
from sting_sim import atlas

pytest.importorskip("nilearn", reason="nilearn is part of the test extra")


def test_an_extruded_slice_classifies_in_3d_as_in_2d():
    vols, affine = atlas._load_volumes()
    t1, gm, wm = (atlas.resample_slice(vols[k], affine, -8.0) for k in ("t1", "gm", "wm"))
    x_mm = np.arange(atlas.SIZE_PX) + 0.5 - atlas.X_OFFSET_MM
    z_mm = atlas.SIZE_PX - np.arange(atlas.SIZE_PX) - 0.5 - atlas.Z_OFFSET_MM
    two = atlas.classify(t1, gm, wm, x_mm, z_mm)
    extruded = (np.repeat(a[:, :, None], 21, axis=2) for a in (t1, gm, wm))  # 21 coronal planes, 1 mm apart
    three = atlas.classify(*extruded, x_mm, z_mm)
    assert np.array_equal(three[:, :, 4:17], np.repeat(two[:, :, None], 13, axis=2))


def test_hole_filling_by_labelling_equals_scipy():
    rng = np.random.default_rng(0)
    for shape in [(60, 70), (20, 25, 30)]:
        mask = ndi.binary_opening(rng.random(shape) < 0.6)
        assert np.array_equal(atlas._fill_holes(mask), ndi.binary_fill_holes(mask))


def test_a_ball_is_the_disk_in_its_middle_plane():
    for r in (1.5, 2.5, 3.5, 4.0):
        assert np.array_equal(ball_kernel(r, 3)[int(np.ceil(r))], disk_kernel(r))

"""Risk maps and risk volumes from the MNI ICBM152 2009a symmetric template (nilearn's copy).

2-D (`build_riskmap`): a coronal slice on a 200 x 200 px canvas at 1 mm, world x = MNI x + 100,
world y = MNI z + 96 (pixel centres resampled trilinearly from the template at exactly those
coordinates). 3-D (`build_risk_volume`): the template's own 1 mm voxels, no resampling, cropped to
the brain's bounding box plus 3 voxels. One set of tissue-to-risk rules serves both (`classify`;
disks in 2-D are balls in 3-D), highest level winning where they overlap:

  Avoid (255)      outside the brain; ventricles (CSF enclosed by tissue); vessel proxies: wide CSF
                   spaces (Sylvian fissure, basal cisterns: CSF surviving an opening with a 2 mm
                   radius disk/ball) and the interhemispheric fissure from the vertex down to the
                   corpus callosum (the band |MNI x| < 2 mm, per coronal plane)
  Dangerous (204)  sulcal / subarachnoid CSF (CSF connected to the outside)
  Warning (153)    a 3 mm band around the ventricles
  Careful (102)    deep grey nuclei (thick grey matter more than 12 mm inside the brain outline)
  Common (51)      cortex, and white matter within 3 mm of a deep nucleus (internal capsule)
  Accessible (0)   the remaining (deep) white matter

Tissue is the argmax of (CSF = 1 - GM - WM, GM, WM) inside the brain mask (T1 > 0.1, holes
filled), except that CSF probability >= 0.4 already counts as CSF (the template is smooth enough
that thin sulci never win the argmax). Deep nuclei are found by shape, not by connectivity: in the
template the putamen and thalamus join the cortical ribbon through the insula and claustrum.
Whether CSF is enclosed (ventricle) or reaches the outside (sulcal) is judged within each coronal
plane, in 3-D as in a slice: in 3-D the template's ventricles reach the basal cisterns through
thin channels and would otherwise all be sulcal CSF. Every other rule is n-D (face neighbours,
balls, 3-D distances). Speck sizes count pixels, or voxels connected within a coronal plane.
Needs nilearn (the `atlas` extra) and reads only files inside its package."""

from pathlib import Path

import numpy as np
from scipy import ndimage as ndi

from planner.cspace import ball_kernel
from planner.errors import InputError
from planner.riskmap import RiskMap

SIZE_PX = 200
X_OFFSET_MM, Z_OFFSET_MM = 100.0, 96.0
CSF_MIN_P = 0.4
DEEP_NUCLEI_DEPTH_MM = 12.0
CALLOSUM_MIN_Z_MM = 0.0  # the corpus callosum lies above the AC-PC plane
_FILES = "mni_icbm152_{}_tal_nlin_sym_09a_converted.nii.gz"

NOTICE = (
    "Built by `sting-sim riskmap` from a coronal slice of the MNI ICBM152 2009a symmetric template "
    "(1 mm), as bundled with nilearn. Copyright (C) 1993-2009 Louis Collins, McConnell Brain Imaging "
    "Centre, Montreal Neurological Institute, McGill University. Permission to use, copy, modify, and "
    "distribute this software and its documentation for any purpose and without fee is hereby "
    "granted, provided that the above copyright notice appear in all copies. The authors and McGill "
    "University make no representations about the suitability of this software for any purpose. It "
    "is provided 'as is' without express or implied warranty. Cite: Fonov et al., NeuroImage 47 S102 "
    "(2009); Fonov et al., NeuroImage 54(1) 313-327 (2011); Collins et al., NeuroImage (1999)."
)


def _load_volumes():
    try:
        import nibabel
        import nilearn
    except ImportError:
        raise InputError("riskmap needs the atlas extra: pip install -e '.[atlas]'") from None
    folder = Path(nilearn.__file__).parent / "datasets" / "data"
    vols = {}
    for key in ("t1", "gm", "wm"):
        path = folder / _FILES.format(key)
        if not path.is_file():
            raise InputError(f"nilearn does not bundle {path.name}; install nilearn >= 0.10")
        img = nibabel.load(path)
        vols[key] = np.asarray(img.dataobj, dtype=np.float32) / 255.0
        affine = img.affine
    return vols, affine


def resample_slice(volume: np.ndarray, affine: np.ndarray, mni_y: float) -> np.ndarray:
    """Coronal slice at MNI y on the 200 x 200 canvas, PNG order (row 0 = top = MNI z 103.5)."""
    rows, cols = np.mgrid[0:SIZE_PX, 0:SIZE_PX]
    mni = np.stack([cols + 0.5 - X_OFFSET_MM, np.full(rows.shape, mni_y), SIZE_PX - rows - 0.5 - Z_OFFSET_MM,
                    np.ones(rows.shape)])
    vox = np.tensordot(np.linalg.inv(affine), mni, axes=1)[:3]
    return ndi.map_coordinates(volume, vox, order=1, mode="constant", cval=0.0)


def classify(t1, gm, wm, x_mm, z_mm) -> np.ndarray:
    """Six-level risk levels (uint8) from T1, GM and WM probabilities (0..1) on a 1 mm grid.

    The rules are the same for a 2-D slice and a 3-D volume (disks become balls). Arrays are in
    "slice order": axis 0 runs from the top (superior) down, axis 1 is lateral (MNI x) and any
    further axis is free (3-D: MNI y). `x_mm` and `z_mm` are the MNI x and z [mm] of the cell
    centres along axes 1 and 0 (they place the interhemispheric fissure).
    """
    brain = _fill_holes(t1 > 0.1)
    csf_p = np.clip(1.0 - gm - wm, 0.0, 1.0)
    tissue = np.argmax(np.stack([csf_p, gm, wm]), axis=0)  # 0 CSF, 1 GM, 2 WM
    # The template is smooth, so thin sulci rarely make CSF the argmax: count CSF from p >= 0.4.
    csf = brain & ((tissue == 0) | (csf_p >= CSF_MIN_P))
    grey, white = brain & ~csf & (tissue == 1), brain & ~csf & (tissue == 2)

    # Enclosure is judged within each coronal plane (axes 0 and 1): in 3-D the template's
    # ventricles reach the cisterns through thin channels and would all count as sulcal CSF.
    in_plane = _in_plane_structure(t1.ndim)
    labels, _ = ndi.label(csf | ~brain, structure=in_plane)
    sulcal = csf & np.isin(labels, np.unique(labels[~brain]))
    ventricles = _drop_specks(csf & ~sulcal, min_px=4, structure=in_plane)
    sulcal |= csf & ~ventricles  # enclosed specks are cut sulci, not ventricles
    wide_csf = ndi.binary_opening(sulcal, structure=_ball(2.5, t1.ndim))
    near_ventricle = ndi.distance_transform_edt(~ventricles) <= 3.0
    deep_nuclei = _deep_nuclei(grey, brain)
    cortex = grey & ~deep_nuclei
    near_nuclei = ndi.distance_transform_edt(~deep_nuclei) <= 3.0

    levels = np.zeros(t1.shape, np.uint8)
    for mask, level in [
        (cortex | (white & near_nuclei), 51),
        (deep_nuclei, 102),
        (near_ventricle & brain, 153),
        (sulcal, 204),
        (~brain | ventricles | wide_csf | _interhemispheric_fissure(brain, white, x_mm, z_mm), 255),
    ]:
        levels[mask] = np.maximum(levels[mask], level)
    return levels


def _ball(radius_mm: float, ndim: int) -> np.ndarray:
    """Boolean disk (2-D) or ball (3-D) structuring element on the 1 mm grid."""
    return ball_kernel(radius_mm, ndim).astype(bool)


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """`mask` with every background component that does not touch the array's border filled
    (what ndi.binary_fill_holes does, by one labelling instead of iterated dilations)."""
    labels, _ = ndi.label(~mask)
    faces = np.concatenate([np.moveaxis(labels, axis, 0)[[0, -1]].ravel() for axis in range(mask.ndim)])
    return mask | ~np.isin(labels, np.unique(faces[faces > 0]))


def _deep_nuclei(grey: np.ndarray, brain: np.ndarray) -> np.ndarray:
    """Thick grey matter deep inside the brain: survives an opening with a 3 mm disk/ball (the
    cortical ribbon does not), lies over 12 mm inside the brain outline, then grown back within
    grey matter by up to 3 mm."""
    thick = ndi.binary_opening(grey, structure=_ball(3.5, grey.ndim))
    deep = thick & (ndi.distance_transform_edt(brain) > DEEP_NUCLEI_DEPTH_MM)
    deep = _drop_specks(deep, min_px=12)
    return ndi.binary_dilation(deep, structure=_ball(1.5, grey.ndim), iterations=3, mask=grey)


def _in_plane_structure(ndim: int) -> np.ndarray:
    """Face-neighbour connectivity along axes 0 and 1 only (the coronal plane in slice order)."""
    structure = ndi.generate_binary_structure(ndim, 1)
    structure[(1, 1) + (slice(None),) * (ndim - 2)] = False
    structure[(1,) * ndim] = True
    return structure


def _drop_specks(mask: np.ndarray, min_px: int, structure=None) -> np.ndarray:
    labels, n = ndi.label(mask, structure=structure)
    sizes = ndi.sum(mask, labels, index=np.arange(1, n + 1))
    return np.isin(labels, 1 + np.flatnonzero(sizes >= min_px))


def _interhemispheric_fissure(brain: np.ndarray, white: np.ndarray, x_mm, z_mm) -> np.ndarray:
    """The midline band |MNI x| < 2 mm from the top down to the first row where it is all white
    matter at MNI z >= 0 (the corpus callosum; lower down, behind the splenium, the first
    all-white midline is brainstem or cerebellum), in every plane of the further axes that has one."""
    band = np.zeros(brain.shape, bool)
    midline = np.flatnonzero(np.abs(np.asarray(x_mm)) < 2.0)
    rows = np.arange(brain.shape[0]).reshape((-1,) + (1,) * (brain.ndim - 2))
    above_acpc = (np.asarray(z_mm) >= CALLOSUM_MIN_Z_MM).reshape(rows.shape)
    on_midline = (white[:, midline] & brain[:, midline]).all(axis=1) & above_acpc  # (rows, *further axes)
    above = (rows < np.argmax(on_midline, axis=0)) & on_midline.any(axis=0)
    band[:, midline] = above[:, None]
    return band


def build_riskmap(mni_y: float) -> RiskMap:
    """The risk map of the coronal slice at MNI y [mm] (must lie inside the template)."""
    vols, affine = _load_volumes()
    y_min = affine[1, 3]
    y_max = y_min + affine[1, 1] * (vols["t1"].shape[1] - 1)
    if not (np.isfinite(mni_y) and y_min <= mni_y <= y_max):
        raise InputError(f"--mni-y {mni_y} is outside the template's range [{y_min:g}, {y_max:g}] mm")
    t1, gm, wm = (resample_slice(vols[k], affine, mni_y) for k in ("t1", "gm", "wm"))
    provenance = f"MNI ICBM152 2009a sym, coronal slice MNI y = {mni_y:g} mm. " + NOTICE
    x_mm = np.arange(SIZE_PX) + 0.5 - X_OFFSET_MM
    z_mm = SIZE_PX - np.arange(SIZE_PX) - 0.5 - Z_OFFSET_MM
    return RiskMap(levels=classify(t1, gm, wm, x_mm, z_mm), mm_per_px=1.0, provenance=provenance)



CROP_MARGIN_VOX = 3


def build_risk_volume():
    """The 3-D risk volume of the whole template by the same rules, on the template's own 1 mm
    grid cropped to the brain's bounding box plus CROP_MARGIN_VOX voxels (padded with outside
    where the brain reaches the template's bottom face); a planner.volume.RiskVolume."""
    from planner.frame3d import VoxelGrid
    from planner.volume import RiskVolume

    vols, affine = _load_volumes()
    lo, hi = _brain_box(vols["t1"] > 0.1, CROP_MARGIN_VOX)
    t1, gm, wm = (_to_slice_order(_crop(vols[k], lo, hi)) for k in ("t1", "gm", "wm"))
    box_affine = affine.copy()
    box_affine[:3, 3] = (affine @ [*lo, 1])[:3]
    x_mm = box_affine[0, 0] * np.arange(t1.shape[1]) + box_affine[0, 3]
    z_mm = (box_affine[2, 2] * np.arange(t1.shape[0]) + box_affine[2, 3])[::-1]  # slice order: top first
    levels = _from_slice_order(classify(t1, gm, wm, x_mm, z_mm))
    return RiskVolume(levels=levels, grid=VoxelGrid(levels.shape, box_affine))


def _brain_box(mask: np.ndarray, margin: int) -> tuple[np.ndarray, np.ndarray]:
    """Voxel index bounds [lo, hi) of `mask`'s bounding box grown by `margin` (may leave the array)."""
    lo = np.array([np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != ax)))[0] for ax in range(3)])
    hi = np.array([np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != ax)))[-1] for ax in range(3)])
    return lo - margin, hi + 1 + margin


def _crop(volume: np.ndarray, lo, hi) -> np.ndarray:
    """volume[lo:hi] per axis, zero beyond the array."""
    pad = [(max(0, -a), max(0, b - n)) for a, b, n in zip(lo, hi, volume.shape)]
    padded = np.pad(volume, pad)
    return padded[tuple(slice(a + p[0], b + p[0]) for a, b, p in zip(lo, hi, pad))]


def _to_slice_order(volume: np.ndarray) -> np.ndarray:
    """Template (x, y, z) axes -> classify's slice order (z from the top down, x, y)."""
    return np.ascontiguousarray(volume[:, :, ::-1].transpose(2, 0, 1))


def _from_slice_order(levels: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(levels.transpose(1, 2, 0)[:, :, ::-1])

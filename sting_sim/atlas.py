"""Risk maps from coronal slices of the MNI ICBM152 2009a symmetric template (nilearn's copy).

Canvas: 200 x 200 px at 1 mm, world x = MNI x + 100, world y = MNI z + 96 (pixel centres are
resampled trilinearly from the template at exactly those coordinates). The tissue-to-risk rules,
highest level winning where they overlap:

  Avoid (255)      outside the brain; ventricles (CSF enclosed by tissue); vessel proxies: wide CSF
                   spaces (Sylvian fissure, basal cisterns: CSF surviving an opening with a 2 mm
                   radius disk) and the interhemispheric fissure from the vertex down to the corpus
                   callosum (a 3 mm band on the midline)
  Dangerous (204)  sulcal / subarachnoid CSF (CSF connected to the outside)
  Warning (153)    a 3 mm band around the ventricles
  Careful (102)    deep grey nuclei (thick grey matter more than 12 mm inside the brain outline)
  Common (51)      cortex, and white matter within 3 mm of a deep nucleus (internal capsule)
  Accessible (0)   the remaining (deep) white matter

Tissue is the argmax of (CSF = 1 - GM - WM, GM, WM) inside the brain mask (T1 > 0.1, holes
filled), except that CSF probability >= 0.4 already counts as CSF (the template is smooth enough
that thin sulci never win the argmax). Deep nuclei are found by shape, not by connectivity: in the
template the putamen and thalamus join the cortical ribbon through the insula and claustrum. Needs nilearn (the `atlas` extra) and reads only files inside its package.
"""

from pathlib import Path

import numpy as np
from scipy import ndimage as ndi

from planner.cspace import disk_kernel
from planner.errors import InputError
from planner.riskmap import RiskMap

SIZE_PX = 200
X_OFFSET_MM, Z_OFFSET_MM = 100.0, 96.0
CSF_MIN_P = 0.4
DEEP_NUCLEI_DEPTH_MM = 12.0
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


def classify(t1, gm, wm) -> np.ndarray:
    """Six-level risk map (uint8, PNG order) from T1, GM and WM slices (0..1)."""
    brain = ndi.binary_fill_holes(t1 > 0.1)
    csf_p = np.clip(1.0 - gm - wm, 0.0, 1.0)
    tissue = np.argmax(np.stack([csf_p, gm, wm]), axis=0)  # 0 CSF, 1 GM, 2 WM
    # The template is smooth, so thin sulci rarely make CSF the argmax: count CSF from p >= 0.4.
    csf = brain & ((tissue == 0) | (csf_p >= CSF_MIN_P))
    grey, white = brain & ~csf & (tissue == 1), brain & ~csf & (tissue == 2)

    labels, _ = ndi.label(csf | ~brain)
    sulcal = csf & np.isin(labels, np.unique(labels[~brain]))
    ventricles = _drop_specks(csf & ~sulcal, min_px=4)
    sulcal |= csf & ~ventricles  # enclosed specks are cut sulci, not ventricles
    wide_csf = ndi.binary_opening(sulcal, structure=disk_kernel(2.5).astype(bool))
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
        (~brain | ventricles | wide_csf | _interhemispheric_fissure(brain, white), 255),
    ]:
        levels[mask] = np.maximum(levels[mask], level)
    return levels


def _deep_nuclei(grey: np.ndarray, brain: np.ndarray) -> np.ndarray:
    """Thick grey matter deep inside the brain: survives an opening with a 3 mm disk (the cortical
    ribbon does not), lies over 12 mm inside the brain outline, then grown back within grey
    matter by up to 3 mm."""
    thick = ndi.binary_opening(grey, structure=disk_kernel(3.5).astype(bool))
    deep = thick & (ndi.distance_transform_edt(brain) > DEEP_NUCLEI_DEPTH_MM)
    deep = _drop_specks(deep, min_px=12)
    return ndi.binary_dilation(deep, structure=disk_kernel(1.5).astype(bool), iterations=3, mask=grey)


def _drop_specks(mask: np.ndarray, min_px: int) -> np.ndarray:
    labels, n = ndi.label(mask)
    sizes = ndi.sum(mask, labels, index=np.arange(1, n + 1))
    return np.isin(labels, 1 + np.flatnonzero(sizes >= min_px))


def _interhemispheric_fissure(brain: np.ndarray, white: np.ndarray) -> np.ndarray:
    """Midline band MNI x in [-2, 2) mm, from the vertex down to the corpus callosum."""
    band = np.zeros(brain.shape, bool)
    cols = slice(int(X_OFFSET_MM) - 2, int(X_OFFSET_MM) + 2)
    midline_white = white[:, cols].all(axis=1) & brain[:, cols].all(axis=1)
    if midline_white.any():
        band[: int(np.argmax(midline_white)), cols] = True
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
    return RiskMap(levels=classify(t1, gm, wm), mm_per_px=1.0, provenance=provenance)


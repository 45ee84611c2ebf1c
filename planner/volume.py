"""Risk volumes: NIfTI files of uint8 voxels holding the paper's six risk levels (the 3-D twin of
`planner.riskmap`), in the world frame of `planner.frame3d` (NIfTI RAS+ mm, one affine).

Reading checks, each failure one InputError line: a NIfTI-1 or NIfTI-2 file (not Analyze, MGH, a
PNG, ...); at most MAX_VOXELS voxels (from the header, before the data are read); 3-D (a 4-D
volume with one time point, shape (I, J, K, 1), is squeezed to (I, J, K); any other 4-D volume
is refused); whole-number data (an integer type, or floats that are all whole numbers); a
finite, invertible affine (nibabel's choice of sform or qform). Needs nibabel (imported on use).
"""

import gzip
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.errors import InputError
from planner.frame3d import VoxelGrid, check_affine
from planner.io import atomic_write_bytes
from planner.riskmap import RiskLevels, check_level_values, check_levels

MAX_VOXELS = 512**3
NIFTI_SUFFIXES = (".nii", ".nii.gz")


@dataclass(frozen=True)
class RiskVolume(RiskLevels):
    """Six-level risk voxels `levels` (uint8, shape grid.shape) on `grid`. `frame_header` is the
    NIfTI header the grid was read from, if any: saving copies its qform and sform verbatim, so
    the written affine is bit for bit the one read (not re-encoded from `grid.affine`)."""

    levels: np.ndarray
    grid: VoxelGrid
    path: Path | None = field(default=None, compare=False)
    frame_header: object = field(default=None, compare=False, repr=False)



def _nibabel():
    try:
        import nibabel
    except ImportError:
        raise InputError("NIfTI volumes need nibabel: pip install nibabel") from None
    return nibabel


def read_nifti_integers(path, what: str = "volume"):
    """(voxels as int64 (I, J, K), VoxelGrid, nibabel header) of a 3-D NIfTI file; InputError on
    any problem listed in the module docstring."""
    nib = _nibabel()
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} not found: {path}")
    try:
        img = nib.load(path)
    except Exception as exc:  # nibabel raises ImageFileError, HeaderDataError, OSError, zlib errors, ...
        raise InputError(f"{path}: not a readable NIfTI file ({type(exc).__name__}: {_one_line(exc)})") from None
    if not isinstance(img, (nib.Nifti1Image, nib.Nifti2Image)):
        raise InputError(f"{path}: not a NIfTI file (nibabel reads it as {type(img).__name__})")
    shape = _check_shape(img.shape, path)
    grid = VoxelGrid(shape, check_affine(img.affine, str(path)))
    try:
        data = np.asarray(img.dataobj).reshape(shape)
    except Exception as exc:
        raise InputError(f"{path}: could not read the voxels ({type(exc).__name__}: {_one_line(exc)})") from None
    return _whole_numbers(data, path), grid, img.header


def _check_shape(shape, path) -> tuple[int, int, int]:
    n = int(np.prod(shape, dtype=np.int64))
    if n > MAX_VOXELS:
        raise InputError(f"{path}: {n} voxels {tuple(shape)} exceed the limit of {MAX_VOXELS} (512^3)")
    if len(shape) == 4 and shape[3] == 1:
        shape = shape[:3]
    if len(shape) != 3:
        raise InputError(f"{path}: expected a 3-D volume, got shape {tuple(shape)}")
    return tuple(int(s) for s in shape)


def _whole_numbers(data: np.ndarray, path) -> np.ndarray:
    if np.issubdtype(data.dtype, np.integer) or data.dtype == bool:
        return data.astype(np.int64)
    if not np.issubdtype(data.dtype, np.floating):
        raise InputError(f"{path}: voxels must be whole numbers, this volume holds {data.dtype}")
    bad = ~np.isfinite(data) | (data != np.round(data))
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(f"{path}: {int(bad.sum())} voxels are not whole numbers, e.g. {data[idx]!r} at voxel {idx}")
    return data.astype(np.int64)


def _one_line(exc) -> str:
    return " ".join(str(exc).split())[:200]


def load_risk_volume(path) -> RiskVolume:
    """Read a risk volume NIfTI (voxels only the six levels); InputError on any problem."""
    data, grid, header = read_nifti_integers(path, "risk volume")
    check_level_values(data, str(path))
    return RiskVolume(levels=data.astype(np.uint8), grid=grid, path=Path(path), frame_header=header)


def check_nifti_path(path, option: str = "--out") -> Path:
    """`path` as a Path; InputError unless it ends in .nii or .nii.gz."""
    path = Path(path)
    if not path.name.lower().endswith(NIFTI_SUFFIXES):
        raise InputError(f"{option} must name a .nii or .nii.gz file, got {path}")
    return path


def risk_volume_bytes(volume: RiskVolume, gzipped: bool) -> bytes:
    """The volume as NIfTI-1 bytes (uint8, mm; qform and sform both the grid's affine, or both
    copied from `volume.frame_header`)."""
    nib = _nibabel()
    check_levels(volume.levels, "risk volume", ndim=3)
    img = nib.Nifti1Image(volume.levels, volume.grid.affine)
    img.set_qform(volume.grid.affine, code=1)
    img.set_sform(volume.grid.affine, code=1)
    if volume.frame_header is not None:
        _copy_frame(volume.frame_header, img.header)
    img.header.set_xyzt_units("mm")
    raw = img.to_bytes()
    return gzip.compress(raw, compresslevel=9, mtime=0) if gzipped else raw


_FRAME_FIELDS = ("qform_code", "quatern_b", "quatern_c", "quatern_d", "qoffset_x", "qoffset_y", "qoffset_z",
                 "sform_code", "srow_x", "srow_y", "srow_z")


def _copy_frame(source, target) -> None:
    for key in _FRAME_FIELDS:
        target[key] = source[key]
    target["pixdim"][:4] = source["pixdim"][:4]  # qfac and the voxel sizes the qform uses


def save_risk_volume(volume: RiskVolume, path) -> None:
    """Write `volume` to a .nii or .nii.gz file (gzip by the suffix) atomically."""
    path = check_nifti_path(path)
    atomic_write_bytes(path, risk_volume_bytes(volume, path.name.lower().endswith(".gz")))

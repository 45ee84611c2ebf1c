"""Risk volumes: NIfTI files of uint8 voxels holding the paper's six risk levels (the 3-D twin of
`planner.riskmap`), in the world frame of `planner.frame3d` (NIfTI RAS+ mm, one affine).

Reading checks, each failure one InputError line: a NIfTI-1 or NIfTI-2 file (not Analyze, MGH, a
PNG, ...); 3-D (trailing axes of length 1 are squeezed: (I, J, K, 1) is (I, J, K); a 4-D volume
of several, a 2-D image or a negative dimension is refused); at most MAX_VOXELS voxels (both
from the header, before the data are read); an orientation (a qform or an sform code > 0:
without one nibabel makes a frame up from the voxel sizes, which is not RAS); a finite,
invertible affine (nibabel's choice: the sform when its code is set, else the qform); voxels
that are whole numbers within int64 (an integer type, uint64 up to 2^63 - 1, or floats that are
all whole and in range). Needs nibabel (imported on use).
"""

import gzip
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.errors import InputError
from planner.frame3d import VoxelGrid, check_affine
from planner.io import atomic_write_bytes, check_input_file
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
    path = check_input_file(path, what)
    try:
        with nib.imageglobals.LoggingOutputSuppressor():  # else it prints the header fixes it makes to stderr
            img = nib.load(path)
    except Exception as exc:  # nibabel raises ImageFileError, HeaderDataError, OSError, zlib errors, ...
        raise InputError(f"{path}: not a readable NIfTI file ({type(exc).__name__}: {_one_line(exc)})") from None
    if not isinstance(img, (nib.Nifti1Image, nib.Nifti2Image)):
        raise InputError(f"{path}: not a NIfTI file (nibabel reads it as {type(img).__name__})")
    shape = _check_shape(img.shape, path)
    _check_orientation(img.header, path)
    grid = VoxelGrid(shape, check_affine(img.affine, str(path)))
    try:
        with np.errstate(over="ignore", invalid="ignore"):  # a huge scl_slope gives inf, refused below
            data = np.asarray(img.dataobj).reshape(shape)
    except Exception as exc:
        raise InputError(f"{path}: could not read the voxels ({type(exc).__name__}: {_one_line(exc)})") from None
    return _whole_numbers(data, path), grid, img.header


def _check_shape(shape, path) -> tuple[int, int, int]:
    """The 3-D shape of a header's dims; the voxels counted in Python ints (a NIfTI-2 header's
    int64 dims can overflow a numpy product to 0)."""
    shape = tuple(int(s) for s in shape)
    if any(s < 1 for s in shape):
        raise InputError(f"{path}: the header's dimensions {shape} are not all positive")
    squeezed = shape[:3] + tuple(s for s in shape[3:] if s != 1)
    if len(squeezed) != 3:
        raise InputError(f"{path}: expected a 3-D volume, got shape {shape} ({len(shape)}-D)")
    n = math.prod(squeezed)
    if n > MAX_VOXELS:
        raise InputError(f"{path}: {n} voxels {squeezed} exceed the limit of {MAX_VOXELS} (512^3)")
    return squeezed


def _check_orientation(header, path) -> None:
    if int(header["qform_code"]) == 0 and int(header["sform_code"]) == 0:
        raise InputError(f"{path}: the header gives no orientation (no valid qform_code or sform_code above 0), so its "
                         f"frame is unknown, not RAS; set the scanner's or template's affine as the sform or qform "
                         f"(e.g. nibabel's img.set_sform(affine, code=1)) first")


_INT64_MAX = np.iinfo(np.int64).max


def _whole_numbers(data: np.ndarray, path) -> np.ndarray:
    """`data` as int64; InputError naming a voxel that is not a whole number within int64."""
    if data.dtype == bool or (np.issubdtype(data.dtype, np.integer) and data.dtype != np.uint64):
        return data.astype(np.int64)
    if data.dtype == np.uint64:
        _refuse_voxels(data > _INT64_MAX, data, path, "hold labels beyond int64 (2^63 - 1)")
        return data.astype(np.int64)
    if not np.issubdtype(data.dtype, np.floating):
        raise InputError(f"{path}: voxels must be whole numbers, this volume holds {data.dtype}")
    _refuse_voxels(~np.isfinite(data) | (data != np.round(data)), data, path, "are not whole numbers")
    _refuse_voxels((data < -2.0**63) | (data >= 2.0**63), data, path, "are beyond the range of int64 labels")
    return data.astype(np.int64)


def _refuse_voxels(bad: np.ndarray, data: np.ndarray, path, what: str) -> None:
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        value = data[idx].item()
        shown = f"{value:.9g}" if isinstance(value, float) else str(value)
        raise InputError(f"{path}: {int(bad.sum())} voxels {what}, e.g. {shown} at voxel {idx}")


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
    return gzip.compress(raw, compresslevel=6, mtime=0) if gzipped else raw  # 9: 14x the time for 10 % less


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

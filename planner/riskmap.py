"""Risk maps: 8-bit greyscale PNGs with the paper's six risk levels, plus an optional sidecar.

Grey values other than the six levels are rejected, not snapped: a map that has been resampled
or saved lossily would otherwise be silently re-classified (an Avoid edge becoming Dangerous).
The sidecar `NAME.toml` beside `NAME.png` may set `mm_per_px` (default 1.0), `level_names`
(six strings) and `provenance` (free text); any other key is an error.
"""

import hashlib
import struct
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from planner.errors import InputError
from planner.frame import Grid
from planner.io import atomic_write_bytes, finite_float, read_input_bytes, read_toml
from planner.limits import MAX_MAP_SIDE_PX, MAX_MM_PER_PX, MIN_MAP_SIDE_PX, MIN_MM_PER_PX

LEVELS = (0, 51, 102, 153, 204, 255)
LEVEL_NAMES = ("Accessible", "Common", "Careful", "Warning", "Dangerous", "Avoid")
AVOID = 255
_SIDECAR_KEYS = {"mm_per_px", "level_names", "provenance"}
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


class RiskLevels:
    """What a risk map and a risk volume share: `levels` (the six grey levels) and the `path` of
    the file they came from."""

    levels: np.ndarray
    path: Path | None

    @property
    def avoid(self) -> np.ndarray:
        """Boolean mask of Avoid pixels or voxels."""
        return self.levels == AVOID

    @property
    def risk(self) -> np.ndarray:
        """Per-pixel or per-voxel risk r = level / 255 in [0, 1]."""
        return self.risk_at(slice(None))

    def risk_at(self, index) -> np.ndarray:
        """The risk of the pixels or voxels `index` selects (a numpy index), without converting
        the whole map or volume."""
        return self.levels[index] / 255.0

    def sha256(self) -> str:
        """Hash of the file the levels came from (of the level bytes when made in memory)."""
        data = self.path.read_bytes() if self.path else self.levels.tobytes()
        return hashlib.sha256(data).hexdigest()


@dataclass(frozen=True)
class RiskMap(RiskLevels):
    """A risk map in the world frame of `planner.frame` (levels stored in PNG row order)."""

    levels: np.ndarray
    mm_per_px: float = 1.0
    level_names: tuple[str, ...] = LEVEL_NAMES
    provenance: str = ""
    path: Path | None = field(default=None, compare=False)

    @property
    def grid(self) -> Grid:
        return Grid(self.levels.shape, self.mm_per_px)

    def sidecar_sha256(self) -> str | None:
        """Hash of the sidecar NAME.toml beside the PNG, None when there is none (or no file)."""
        sidecar = self.path.with_suffix(".toml") if self.path else None
        if sidecar is None or not sidecar.is_file():
            return None
        return hashlib.sha256(sidecar.read_bytes()).hexdigest()


def check_levels(levels: np.ndarray, where: str, ndim: int = 2) -> None:
    """Raise InputError unless `levels` is an `ndim`-D uint8 array holding only the six levels
    (2-D: a greyscale PNG's pixels; 3-D: a risk volume's voxels)."""
    if levels.ndim != ndim:
        if ndim == 2 and levels.ndim == 3:
            raise InputError(f"{where}: risk maps are 8-bit greyscale, this image has {levels.shape[2]} channels")
        raise InputError(f"{where}: expected a {ndim}-D array of risk levels, got shape {levels.shape}")
    if levels.dtype != np.uint8:
        what = "risk maps are 8-bit greyscale, this image is" if ndim == 2 else "risk levels are uint8, got"
        raise InputError(f"{where}: {what} {levels.dtype}")
    check_level_values(levels, where)


def check_level_values(levels: np.ndarray, where: str) -> None:
    """Raise InputError naming the first element of `levels` (any shape, any number type) that is
    not one of the six levels."""
    bad = ~np.isin(levels, LEVELS)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        at = f"row {idx[0]}, column {idx[1]}" if levels.ndim == 2 else f"voxel {idx}"
        kind = "pixels" if levels.ndim == 2 else "voxels"
        raise InputError(
            f"{where}: {int(bad.sum())} {kind} are not one of the levels {LEVELS}, "
            f"e.g. value {levels[idx].item()} at {at}"
        )


def load_riskmap(png_path) -> RiskMap:
    """Read a risk map PNG and its optional TOML sidecar; raise InputError on any problem."""
    png_path = Path(png_path)
    data = read_input_bytes(png_path, "risk map")
    check_png_size(data, str(png_path))
    levels = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if levels is None:
        raise InputError(f"{png_path}: not a readable image file (a corrupt PNG)")
    check_levels(levels, str(png_path))
    return RiskMap(levels=levels, path=png_path, **_read_sidecar(png_path.with_suffix(".toml")))


def check_png_size(data: bytes, where: str) -> None:
    """InputError unless `data` starts like a PNG whose width and height (its IHDR chunk, bytes
    16-24) lie within the map limits: checked before the image is decoded into memory."""
    if data[:8] != _PNG_SIGNATURE or data[12:16] != b"IHDR":
        raise InputError(f"{where}: not a readable image file: not a PNG (risk maps are 8-bit greyscale PNGs)")
    width, height = struct.unpack(">II", data[16:24])
    if not (MIN_MAP_SIDE_PX <= width <= MAX_MAP_SIDE_PX and MIN_MAP_SIDE_PX <= height <= MAX_MAP_SIDE_PX):
        raise InputError(f"{where}: {width} x {height} px is outside the map size limits "
                         f"({MIN_MAP_SIDE_PX} to {MAX_MAP_SIDE_PX} px a side)")


def _read_sidecar(toml_path: Path) -> dict:
    if not toml_path.is_file():
        return {}
    meta = read_toml(toml_path, "sidecar")
    unknown = set(meta) - _SIDECAR_KEYS
    if unknown:
        raise InputError(f"{toml_path}: unknown keys {sorted(unknown)}; allowed: {sorted(_SIDECAR_KEYS)}")
    out = {}
    if "mm_per_px" in meta:
        mm = finite_float(meta["mm_per_px"], f"{toml_path}: mm_per_px")
        if not MIN_MM_PER_PX <= mm <= MAX_MM_PER_PX:
            raise InputError(f"{toml_path}: mm_per_px must be a positive pixel size in "
                             f"[{MIN_MM_PER_PX:g}, {MAX_MM_PER_PX:g}] mm, got {mm!r}")
        out["mm_per_px"] = mm
    if "level_names" in meta:
        names = meta["level_names"]
        if not (isinstance(names, list) and len(names) == 6 and all(isinstance(n, str) for n in names)):
            raise InputError(f"{toml_path}: level_names must be a list of six strings")
        out["level_names"] = tuple(names)
    if "provenance" in meta:
        out["provenance"] = str(meta["provenance"])
    return out


def save_riskmap(riskmap: RiskMap, png_path, provenance: str = "") -> None:
    """Write the PNG and its sidecar atomically (each via a temporary file and rename)."""
    check_levels(riskmap.levels, "risk map")
    ok, buf = cv2.imencode(".png", riskmap.levels, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise InputError(f"{png_path}: could not encode PNG")
    png_path = Path(png_path)
    lines = [f"mm_per_px = {riskmap.mm_per_px!r}"]
    text = provenance or riskmap.provenance
    if text:
        lines.append("provenance = " + _toml_string(text))
    atomic_write_bytes(png_path.with_suffix(".toml"), ("\n".join(lines) + "\n").encode())
    atomic_write_bytes(png_path, buf.tobytes())


def _toml_string(text: str) -> str:
    return '"""\n' + text.replace("\\", "\\\\").replace('"""', '\\"""') + '"""'

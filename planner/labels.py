"""Risk volumes from users' own segmentations: a label volume (e.g. a FreeSurfer aseg) and a
label map file that names the risk level of each label.

MAP.toml (schema "sting-labels/1"):

    schema = "sting-labels/1"
    default = "Common"        # optional: the level of every label [labels] does not name
    [labels]
    0 = "Avoid"               # outside the head
    4 = "Avoid"               # Left-Lateral-Ventricle
    43 = "Avoid"              # Right-Lateral-Ventricle

Keys are integer labels (TOML keys are strings: "4", "-1"; anything else is an error); values are
level names from planner.riskmap.LEVEL_NAMES, matched case-insensitively ("avoid" = "Avoid").
Without `default`, a label present in the volume but absent from [labels] is an error.
"""

import re
from dataclasses import dataclass

import numpy as np

from planner.errors import InputError
from planner.io import read_toml
from planner.riskmap import LEVEL_NAMES, LEVELS

SCHEMA = "sting-labels/1"
_KEYS = {"schema", "default", "labels"}
_LEVEL_OF_NAME = {name.lower(): level for name, level in zip(LEVEL_NAMES, LEVELS)}
_LISTED = 20  # unmapped labels named in the error message


@dataclass(frozen=True)
class LabelMap:
    """Risk level (0..255, one of LEVELS) of each integer label, and of any other label (`default`)."""

    levels: dict[int, int]
    default: int | None = None


def load_label_map(path) -> LabelMap:
    """Read and check a MAP.toml; InputError naming the problem."""
    meta = read_toml(path, "label map")
    if meta.get("schema") != SCHEMA:
        raise InputError(f"{path}: schema must be {SCHEMA!r}, got {meta.get('schema')!r}")
    unknown = set(meta) - _KEYS
    if unknown:
        raise InputError(f"{path}: unknown keys {sorted(unknown)}; allowed: {sorted(_KEYS)}")
    table = meta.get("labels")
    if not isinstance(table, dict):
        raise InputError(f"{path}: needs a [labels] table mapping integer labels to level names")
    levels = {}
    for key, name in table.items():
        if not re.fullmatch(r"[+-]?[0-9]{1,19}", key):  # ASCII digits; int64 labels have at most 19
            raise InputError(f"{path}: label {key[:40]!r} in [labels] is not an integer of at most 19 digits")
        if int(key) in levels:
            raise InputError(f"{path}: label {int(key)} appears twice in [labels] (as {key!r} and another spelling)")
        levels[int(key)] = _level(name, f"{path}: label {key}")
    default = _level(meta["default"], f"{path}: default") if "default" in meta else None
    return LabelMap(levels, default)


def _level(name, where: str) -> int:
    if not isinstance(name, str) or name.lower() not in _LEVEL_OF_NAME:
        raise InputError(f"{where}: unknown level name {name!r}; levels are {', '.join(LEVEL_NAMES)}")
    return _LEVEL_OF_NAME[name.lower()]


def apply_label_map(labels: np.ndarray, label_map: LabelMap, where: str) -> np.ndarray:
    """uint8 risk levels of integer `labels` (any shape); InputError listing unmapped labels."""
    present, inverse = np.unique(labels, return_inverse=True)
    missing = [int(v) for v in present if int(v) not in label_map.levels]
    if missing and label_map.default is None:
        shown = ", ".join(map(str, missing[:_LISTED])) + (", ..." if len(missing) > _LISTED else "")
        raise InputError(f"{where}: {len(missing)} labels have no level in the label map and it sets no "
                         f"default: {shown}")
    lut = np.array([label_map.levels.get(int(v), label_map.default) for v in present], np.uint8)
    return lut[inverse].reshape(labels.shape)

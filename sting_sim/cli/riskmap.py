"""`sting-sim riskmap`: build a risk map from an MNI152 coronal slice (the atlas extra)."""

from pathlib import Path

import numpy as np

from planner.errors import InputError
from planner.io import check_output_file
from planner.riskmap import LEVELS, save_riskmap


def run(args) -> int:
    """Build the slice at --mni-y and write PNG + sidecar atomically."""
    from sting_sim import atlas

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise InputError(f"--out must name a .png file, got {out}")
    check_output_file(out)
    check_output_file(out.with_suffix(".toml"), "--out's sidecar")
    riskmap = atlas.build_riskmap(args.mni_y)
    save_riskmap(riskmap, out)
    counts = np.bincount(riskmap.levels.ravel(), minlength=256)[list(LEVELS)]
    print(f"wrote {out} ({atlas.SIZE_PX} x {atlas.SIZE_PX} mm) and {out.with_suffix('.toml').name}; "
          f"pixels per level: {', '.join(str(c) for c in counts)}")
    return 0

"""`sting-sim riskmap`: build a risk map from an MNI152 coronal slice, the MNI152 risk volume
(both the atlas extra), or a risk volume from a user's label volume and label map."""

from pathlib import Path

import numpy as np

from planner.errors import InputError
from planner.io import atomic_write_bytes, check_output_file
from planner.riskmap import LEVELS, save_riskmap


def run(args) -> int:
    """Dispatch on the mode: --mni-y (PNG), --volume or --nifti/--labels (NIfTI)."""
    if args.labels and not args.nifti:
        raise InputError("--labels goes with --nifti LABELS.nii.gz")
    return _run_volume(args) if args.nifti or args.volume else _run_slice(args)


def _run_slice(args) -> int:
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


def _run_volume(args) -> int:
    """Build the MNI152 volume (--volume) or map --nifti's labels through --labels; write --out."""
    from planner.volume import check_nifti_path, risk_volume_bytes

    out = check_nifti_path(args.out)
    check_output_file(out)
    if args.volume:
        from sting_sim import atlas

        volume = atlas.build_risk_volume()
    else:
        volume = _labels_to_risk(args.nifti, args.labels)
    atomic_write_bytes(out, risk_volume_bytes(volume, gzipped=out.name.lower().endswith(".gz")))
    counts = np.bincount(volume.levels.ravel(), minlength=256)[list(LEVELS)]
    shape = " x ".join(map(str, volume.grid.shape))
    print(f"wrote {out} ({shape} voxels of {' x '.join(f'{s:g}' for s in volume.grid.voxel_sizes_mm)} mm); "
          f"voxels per level: {', '.join(str(c) for c in counts)}")
    return 0


def _labels_to_risk(nifti, labels_toml):
    from planner.labels import apply_label_map, load_label_map
    from planner.volume import RiskVolume, read_nifti_integers

    if not labels_toml:
        raise InputError("--nifti needs --labels MAP.toml (integer label -> level name)")
    label_map = load_label_map(labels_toml)
    labels, grid, header = read_nifti_integers(nifti, "label volume")
    return RiskVolume(levels=apply_label_map(labels, label_map, str(nifti)), grid=grid, frame_header=header)


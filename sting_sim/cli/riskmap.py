"""`sting-sim riskmap`: build a risk map from an MNI152 coronal slice, the MNI152 risk volume
(both the atlas extra), or a risk volume from a user's label volume, label map and label table."""

from pathlib import Path

import numpy as np

from planner.errors import InputError
from planner.io import atomic_write_bytes, check_output_file, short_repr
from planner.riskmap import LEVEL_NAMES, LEVELS, save_riskmap

TABLE_WIDTH = 100  # characters a line of the printed level table
TABLE_LABELS = 8  # labels listed a level, the largest first


def run(args) -> int:
    """Dispatch on the mode: --mni-y (PNG), --volume or --nifti/--labels[/--lut] (NIfTI)."""
    for option in ("labels", "lut"):
        if getattr(args, option) and not args.nifti:
            raise InputError(f"--{option} goes with --nifti LABELS.nii.gz")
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
    table = []
    if args.volume:
        from sting_sim import atlas

        volume = atlas.build_risk_volume()
    else:
        volume, labelling, names = _labels_to_risk(args.nifti, args.labels, args.lut, out)
        table = level_table(labelling, names)
    atomic_write_bytes(out, risk_volume_bytes(volume, gzipped=out.name.lower().endswith(".gz")))
    counts = np.bincount(volume.levels.ravel(), minlength=256)[list(LEVELS)]
    shape = " x ".join(map(str, volume.grid.shape))
    print(f"wrote {out} ({shape} voxels of {' x '.join(f'{s:g}' for s in volume.grid.voxel_sizes_mm)} mm); "
          f"voxels per level: {', '.join(str(c) for c in counts)}")
    if table:
        print("\n".join(table))
    return 0


def _labels_to_risk(nifti, labels_toml, lut, out: Path):
    """(RiskVolume, Labelling, LabelTable or None) of --nifti through --labels, named by --lut;
    the map and the table are checked before the volume is read."""
    from planner.labels import apply_label_map, check_patterns, load_label_map, load_label_table
    from planner.volume import RiskVolume, read_nifti_integers

    if not labels_toml:
        raise InputError("--nifti needs --labels MAP.toml (integer label or name pattern -> level name)")
    if Path(nifti).resolve() == out.resolve():
        raise InputError(f"--out {out} is the label volume --nifti: it would be overwritten")
    label_map = load_label_map(labels_toml)
    table = load_label_table(lut) if lut else None
    check_patterns(label_map, table)
    labels, grid, header = read_nifti_integers(nifti, "label volume")
    labelling = apply_label_map(labels, label_map, table, str(nifti))
    return RiskVolume(levels=labelling.levels, grid=grid, frame_header=header), labelling, table


def level_table(labelling, table) -> list[str]:
    """Lines of the table riskmap prints: for each level its voxels, its number of labels and the
    largest of them, 'label (name): voxels' (the name when `table` has one), wrapped."""
    from planner.labels import LabelTable

    table = table or LabelTable({})
    lines = [f"{'level':<10} {'voxels':>10} {'labels':>6}  the largest: label (name): voxels"]
    for level, level_name in zip(LEVELS, LEVEL_NAMES):
        mine = np.flatnonzero(labelling.label_levels == level)
        mine = mine[np.argsort(-labelling.voxels[mine], kind="stable")]
        items = [f"{table.describe(int(labelling.labels[i]))}: {labelling.voxels[i]}" for i in mine[:TABLE_LABELS]]
        items += [f"and {mine.size - TABLE_LABELS} more"] if mine.size > TABLE_LABELS else []
        head = f"{level_name:<10} {int(labelling.voxels[mine].sum()):>10} {mine.size:>6}  "
        lines += _wrapped(head, items or ["-"])
    if labelling.idle_patterns:
        lines += _wrapped(f"{'[names] that decide no label:':<30}",
                          [short_repr(p) for p in labelling.idle_patterns])
    return lines


def _wrapped(head: str, items: list[str]) -> list[str]:
    """`head` and the comma-separated `items` in lines of TABLE_WIDTH, broken between items only."""
    lines, line = [], head
    for n, item in enumerate(items):
        item += "," if n < len(items) - 1 else ""
        if len(line) > len(head) and len(line) + len(item) > TABLE_WIDTH:  # an item is on it: break
            lines.append(line.rstrip())
            line = " " * len(head)
        line += item + " "
    return lines + [line.rstrip()]

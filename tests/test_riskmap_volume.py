"""`sting-sim riskmap --volume` and `--nifti LABELS --labels MAP`: risk volumes as a user makes them."""

import logging.handlers
import struct
import warnings

import numpy as np
import pytest

from planner.bundled import MNI_RISK_VOLUME
from planner.volume import load_risk_volume
from tests.conftest import assert_one_line_error
from tests.test_volume import AFFINES

nib = pytest.importorskip("nibabel")

MAP = '''schema = "sting-labels/1"
[labels]
0 = "Avoid"
2 = "Accessible"
3 = "common"
4 = "AVOID"
43 = "Avoid"
'''
LEVEL_OF = {0: 255, 2: 0, 3: 51, 4: 255, 43: 255}


def write_nifti(path, data, aff, qform=True):
    img = nib.Nifti1Image(data, None)
    if qform:  # a qform cannot hold a singular affine
        img.set_qform(aff, code=1)
    img.set_sform(aff, code=1)
    nib.save(img, path)
    return path


def aseg(shape=(6, 7, 8), seed=0, labels=(0, 2, 3, 4, 43)):
    return np.random.default_rng(seed).choice(np.array(labels, np.int16), shape)


def test_committed_volume_is_what_riskmap_builds(cli, tmp_path):
    out = cli("riskmap", "--volume", "--out", tmp_path / "v.nii.gz")
    assert out.returncode == 0, out.stderr
    built, committed = load_risk_volume(tmp_path / "v.nii.gz"), load_risk_volume(MNI_RISK_VOLUME)
    assert np.array_equal(built.levels, committed.levels) and built.grid == committed.grid
    assert set(np.unique(committed.levels)) == {0, 51, 102, 153, 204, 255}
    assert MNI_RISK_VOLUME.stat().st_size < 1_000_000


def test_the_bundled_volume_is_in_mni_space():
    vol = load_risk_volume(MNI_RISK_VOLUME)
    assert np.array_equal(vol.grid.affine[:3, :3], np.eye(3))
    # MNI (x, y, z) [mm]: lateral ventricles, the septum between them, deep white matter, outside the head
    points = [[-6, 0, 18], [6, -20, 18], [0, 0, 18], [-27, 0, 18], [0, 0, 84]]
    ijk = np.round(vol.grid.world_to_voxel(points)).astype(int)
    assert vol.levels[tuple(ijk.T)].tolist() == [255, 255, 153, 0, 255]


@pytest.mark.parametrize("name", ["anisotropic", "flipped", "oblique", "oblique flipped"])
@pytest.mark.parametrize("suffix", [".nii", ".nii.gz"])
def test_labels_become_levels_on_the_input_grid(cli, tmp_path, name, suffix):
    labels = aseg()
    src = write_nifti(tmp_path / "aseg.nii.gz", labels, AFFINES[name])
    (tmp_path / "map.toml").write_text(MAP)
    out = cli("riskmap", "--nifti", src, "--labels", tmp_path / "map.toml", "--out", tmp_path / f"risk{suffix}")
    assert out.returncode == 0, out.stderr
    risk, inp = nib.load(tmp_path / f"risk{suffix}"), nib.load(src)
    assert risk.shape == inp.shape and np.array_equal(risk.affine, inp.affine)
    assert risk.get_data_dtype() == np.uint8
    assert np.array_equal(np.asarray(risk.dataobj), np.vectorize(LEVEL_OF.get)(labels))


def test_a_qform_only_oblique_input_keeps_its_affine_bit_for_bit(cli, tmp_path):
    img = nib.Nifti1Image(aseg(), None)
    img.set_qform(AFFINES["oblique flipped"], code=1)
    img.set_sform(None, code=0)
    nib.save(img, tmp_path / "q.nii")
    (tmp_path / "map.toml").write_text(MAP)
    out = cli("riskmap", "--nifti", tmp_path / "q.nii", "--labels", tmp_path / "map.toml", "--out", tmp_path / "r.nii")
    assert out.returncode == 0, out.stderr
    assert np.array_equal(nib.load(tmp_path / "r.nii").affine, nib.load(tmp_path / "q.nii").affine)


def test_default_covers_unnamed_labels_and_whole_floats_are_labels(cli, tmp_path):
    labels = aseg(labels=(2, 7, 1000)).astype(np.float32)
    src = write_nifti(tmp_path / "seg.nii", labels, AFFINES["anisotropic"])
    (tmp_path / "map.toml").write_text('schema = "sting-labels/1"\ndefault = "Careful"\n[labels]\n2 = "Warning"\n')
    out = cli("riskmap", "--nifti", src, "--labels", tmp_path / "map.toml", "--out", tmp_path / "r.nii.gz")
    assert out.returncode == 0, out.stderr
    levels = load_risk_volume(tmp_path / "r.nii.gz").levels
    assert np.array_equal(levels, np.where(labels == 2, 153, 102))


def bad_inputs(tmp_path):
    """(name -> (argv, words)) for every kind of bad input, files built in tmp_path."""
    good_map = tmp_path / "map.toml"
    good_map.write_text(MAP)
    good = write_nifti(tmp_path / "good.nii.gz", aseg(), AFFINES["oblique"])
    (tmp_path / "png.nii.gz").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(500))
    files = {
        "4d": write_nifti(tmp_path / "4d.nii.gz", np.zeros((4, 4, 4, 3), np.int16), np.eye(4)),
        "singular": write_nifti(tmp_path / "sing.nii.gz", aseg(), np.diag([1.0, 1.0, 0.0, 1.0]), qform=False),
        "floats": write_nifti(tmp_path / "f.nii.gz", aseg().astype(np.float32) + 0.5, np.eye(4)),
        "unmapped": write_nifti(tmp_path / "u.nii.gz", np.arange(6 * 7 * 8, dtype=np.int16).reshape(6, 7, 8),
                                np.eye(4)),
    }
    files["mgh"] = tmp_path / "seg.mgz"
    nib.save(nib.MGHImage(aseg().astype(np.int32), np.eye(4)), files["mgh"])
    maps = {
        "level": 'schema = "sting-labels/1"\n[labels]\n0 = "Forbidden"\n',
        "malformed": 'schema = "sting-labels/1"\n[labels\n',
        "schema": 'schema = "sting-labels/2"\n[labels]\n0 = "Avoid"\n',
        "key": 'schema = "sting-labels/1"\n[labels]\nventricle = "Avoid"\n',
        "huge key": 'schema = "sting-labels/1"\n[labels]\n' + "9" * 5000 + ' = "Avoid"\n',
        "unicode key": 'schema = "sting-labels/1"\n[labels]\n"\u0664" = "Avoid"\n',
        "twice": 'schema = "sting-labels/1"\n[labels]\n4 = "Avoid"\n"+4" = "Common"\n',
    }
    for k, text in maps.items():
        (tmp_path / f"{k}.toml").write_text(text)
    blocker = tmp_path / "file"
    blocker.write_text("")
    run = lambda nifti, lab=good_map, out=tmp_path / "out.nii.gz": (  # noqa: E731
        ["riskmap", "--nifti", nifti, "--labels", lab, "--out", out])
    return {
        "not nifti": (run(tmp_path / "png.nii.gz"), "not a readable NIfTI file"),
        "missing": (run(tmp_path / "none.nii.gz"), "label volume not found"),
        "4-D": (run(files["4d"]), "expected a 3-D volume, got shape (4, 4, 4, 3)"),
        "singular affine": (run(files["singular"]), "not invertible"),
        "non-integer": (run(files["floats"]), "not whole numbers"),
        "unmapped": (run(files["unmapped"]), "331 labels have no level in the label map and it sets no default: "
                                             "1, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, ..."),
        "level name": (run(good, tmp_path / "level.toml"), "unknown level name 'Forbidden'"),
        "malformed toml": (run(good, tmp_path / "malformed.toml"), "malformed TOML"),
        "wrong schema": (run(good, tmp_path / "schema.toml"), "schema must be 'sting-labels/1'"),
        "non-integer key": (run(good, tmp_path / "key.toml"), "label 'ventricle' in [labels] is not an integer"),
        "huge key": (run(good, tmp_path / "huge key.toml"), "is not an integer of at most 19 digits"),
        "unicode key": (run(good, tmp_path / "unicode key.toml"), "is not an integer"),
        "label twice": (run(good, tmp_path / "twice.toml"), "label 4 appears twice"),
        "unwritable out": (run(good, out=blocker / "out.nii.gz"), "is a file, not a folder"),
        "out suffix": (run(good, out=tmp_path / "out.png"), "--out must name a .nii or .nii.gz file"),
        "no labels": (["riskmap", "--nifti", good, "--out", tmp_path / "out.nii.gz"], "--nifti needs --labels"),
        "volume and nifti": (["riskmap", "--volume", "--nifti", good, "--out", tmp_path / "o.nii"], "not allowed with"),
        "volume and mni-y": (["riskmap", "--volume", "--mni-y", "-8", "--out", tmp_path / "o.nii"], "not allowed with"),
        "labels alone": (["riskmap", "--mni-y", "-8", "--labels", good_map, "--out", tmp_path / "o.png"],
                         "--labels goes with --nifti"),
        "volume and labels": (["riskmap", "--volume", "--labels", good_map, "--out", tmp_path / "o.nii"],
                              "--labels goes with --nifti"),
        "mgh": (run(files["mgh"]), "not a NIfTI file (nibabel reads it as MGHImage)"),
    }


CASES = ["not nifti", "missing", "4-D", "singular affine", "non-integer", "unmapped", "level name", "malformed toml",
         "wrong schema", "non-integer key", "huge key", "unicode key",
         "label twice", "unwritable out", "out suffix", "no labels", "volume and nifti",
         "volume and mni-y", "labels alone", "volume and labels", "mgh"]


@pytest.mark.parametrize("case", CASES)
def test_bad_input_gives_one_line_exit_2_and_no_file(cli, tmp_path, case):
    argv, words = bad_inputs(tmp_path)[case]
    before = set(tmp_path.rglob("*"))
    assert_one_line_error(cli(*argv), words)
    assert set(tmp_path.rglob("*")) == before


# --- the label volume reader: dimensions, orientation and label range, in-process ------------

def run_main(capsys, *argv):
    """(exit code, stdout, stderr) of `sting-sim ARGV` run in this process; any warning fails."""
    from sting_sim.cli import main

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_refused(capsys, tmp_path, argv, words):
    """Exit 2, one stderr line `sting-sim: error: ...` holding `words`, and no file written."""
    before = set(tmp_path.rglob("*"))
    code, _, err = run_main(capsys, *argv)
    assert code == 2 and err.startswith("sting-sim: error: ") and err.count("\n") == 1, err
    assert words in err, err
    assert set(tmp_path.rglob("*")) == before


def patched_header(source, name: str, fmt: str, offset: int, *values):
    """A copy `name` of `source` (an uncompressed .nii) with struct `fmt` at byte `offset` set to `values`."""
    data = bytearray(source.read_bytes())
    struct.pack_into(fmt, data, offset, *values)
    (source.parent / name).write_bytes(bytes(data))
    return source.parent / name


def hostile_volumes(tmp_path):
    """name -> (label volume, words of its one-line refusal)."""
    small4d = write_nifti(tmp_path / "ho.nii", np.zeros((4, 4, 4, 3), np.uint8), np.eye(4))
    nifti2 = tmp_path / "n2.nii"
    nib.save(nib.Nifti2Image(np.zeros((3, 3, 3), np.int16), np.eye(4)), nifti2)
    u64 = nib.Nifti1Image(np.array([[[0, 2**63]]], np.uint64), np.eye(4), dtype=np.uint64)
    nib.save(u64, tmp_path / "u64.nii")
    slope = nib.Nifti1Image(np.ones((3, 3, 3), np.int16), np.eye(4))
    nib.save(slope, tmp_path / "slope.nii")
    no_frame = nib.Nifti1Image(aseg(), None)
    nib.save(no_frame, tmp_path / "noframe.nii")
    return {
        # Harvard-Oxford's probabilistic atlas: 151 x 194 x 159 x 113 (526 M voxels, 4-D, not "too big")
        "4-D atlas": (patched_header(small4d, "ho4d.nii", "<4h", 42, 151, 194, 159, 113),
                      "got shape (151, 194, 159, 113) (4-D)"),
        "NIfTI-2 dims beyond int64": (patched_header(nifti2, "huge.nii", "<4q", 16, 3, 2**32, 2**32, 2**32),
                                      "79228162514264337593543950336 voxels"),
        "NIfTI-2 dims whose int64 product is 0": (patched_header(nifti2, "wrap.nii", "<4q", 16, 3, 2**62, 4, 1),
                                                  "18446744073709551616 voxels"),
        "negative dims": (patched_header(nifti2, "neg.nii", "<4q", 16, 3, -3, 3, 3), "not all positive"),
        "uint64 beyond int64": (tmp_path / "u64.nii", "1 voxels hold labels beyond int64 (2^63 - 1), "
                                                      "e.g. 9223372036854775808 at voxel (0, 0, 1)"),
        "float beyond int64": (write_nifti(tmp_path / "big.nii", np.full((3, 3, 3), 1e30, np.float32), np.eye(4)),
                               "27 voxels are beyond the range of int64 labels, e.g. 1.00000002e+30"),
        "float at 2^63": (write_nifti(tmp_path / "edge.nii", np.full((3, 3, 3), 2.0**63), np.eye(4)),
                          "beyond the range of int64"),
        "scl_slope to 3e38": (patched_header(tmp_path / "slope.nii", "slope3e38.nii", "<f", 112, 3e38),
                              "beyond the range of int64"),
        "NaN": (write_nifti(tmp_path / "nan.nii", np.full((3, 3, 3), np.nan, np.float32), np.eye(4)),
                "27 voxels are not whole numbers, e.g. nan at voxel (0, 0, 0)"),
        "no orientation": (tmp_path / "noframe.nii", "no valid qform_code or sform_code above 0"),
        # nibabel "fixes" an invalid code to 0, and says so on stderr
        "invalid sform code": (patched_header(tmp_path / "noframe.nii", "sform9.nii", "<h", 254, 9),
                               "no valid qform_code or sform_code above 0"),
        "dim[0] beyond 7": (patched_header(small4d, "dim8.nii", "<h", 40, 8), "not a readable NIfTI file"),
    }


@pytest.mark.parametrize("case", ["4-D atlas", "NIfTI-2 dims beyond int64", "NIfTI-2 dims whose int64 product is 0",
                                  "negative dims", "uint64 beyond int64", "float beyond int64", "float at 2^63",
                                  "scl_slope to 3e38", "NaN", "no orientation", "invalid sform code",
                                  "dim[0] beyond 7"])
def test_a_hostile_label_volume_is_refused_in_one_line_without_warnings(capsys, tmp_path, case):
    (tmp_path / "map.toml").write_text('schema = "sting-labels/1"\ndefault = "Common"\n[labels]\n')
    volume, words = hostile_volumes(tmp_path)[case]
    nibabel_says = logging.handlers.BufferingHandler(100)  # nibabel's logger writes to the stderr it saw at import
    logging.getLogger("nibabel.global").addHandler(nibabel_says)
    try:
        assert_refused(capsys, tmp_path, ["riskmap", "--nifti", volume, "--labels", tmp_path / "map.toml",
                                          "--out", tmp_path / "out" / "r.nii"], words)
    finally:
        logging.getLogger("nibabel.global").removeHandler(nibabel_says)
    assert [r.getMessage() for r in nibabel_says.buffer] == []


def test_uint64_labels_up_to_int64_max_are_labels(capsys, tmp_path):
    labels = np.array([[[0, 2**63 - 1]]], np.uint64)
    nib.save(nib.Nifti1Image(labels, np.eye(4), dtype=np.uint64), tmp_path / "u64.nii")
    (tmp_path / "map.toml").write_text(f'schema = "sting-labels/1"\n[labels]\n0 = "Common"\n{2**63 - 1} = "Avoid"\n')
    code, _, err = run_main(capsys, "riskmap", "--nifti", tmp_path / "u64.nii", "--labels", tmp_path / "map.toml",
                            "--out", tmp_path / "r.nii")
    assert code == 0, err
    assert load_risk_volume(tmp_path / "r.nii").levels.ravel().tolist() == [51, 255]

"""`sting-sim spiral` and `riskmap` as a user runs them; bad input gives one line and exit 2."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import ROOT, assert_one_line_error


def test_import_planner_does_not_import_drake():
    code = "import sys, planner, planner.spiral, planner.cspace, sting_sim.cli; print('pydrake' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0 and out.stdout.strip() == "False"


def test_spiral_json_meets_the_goal(cli):
    out = cli("spiral", "--start", "60,60,0.7853981633974483,0.008", "--goal", "130,160,0.4,0.008", "--json")
    assert out.returncode == 0, out.stderr
    rec = json.loads(out.stdout)
    assert rec["success"] and rec["iterations"] <= 10
    assert max(abs(v) for v in rec["residual"][:2]) <= 1e-9
    assert rec["max_abs_kappa"] >= 0.008 and len(rec["coeffs"]) == 4


def test_spiral_text_output_names_units(cli):
    out = cli("spiral", "--start=-10,0,0,0", "--goal", "90,20,0,0")
    assert out.returncode == 0, out.stderr
    assert "length S" in out.stdout and "mm" in out.stdout and "/mm^2" in out.stdout


def test_batch_keeps_order_and_isolates_bad_entries(cli, tmp_path):
    entries = [
        {"start": [60, 60, 0.785, 0.008], "goal": [130, 160, 0.2, 0.008]},
        {"start": [60, 60, 0.785], "goal": [130, 160, 0.2, 0.008]},
        {"start": [60, 60, 0.785, 0.008], "goal": [60, 60, 0.2, 0.008]},
        "nonsense",
        {"start": [0, 0, 0, 0], "goal": [100, 10, 0, 0]},
    ]
    (tmp_path / "in.json").write_text(json.dumps(entries))
    out = cli("spiral", "--batch", tmp_path / "in.json", "--out", tmp_path / "out.json")
    assert out.returncode == 0, out.stderr
    recs = json.loads((tmp_path / "out.json").read_text())
    assert [r["success"] for r in recs] == [True, False, False, False, True]
    assert "entry 1" in recs[1]["message"] and "coincide" in recs[2]["message"]
    assert recs[4]["length"] == pytest.approx(np.hypot(100, 10), rel=0.05)


@pytest.mark.parametrize("args, words", [
    (["spiral", "--start", "1,2,3", "--goal", "1,2,3,4"], "--start needs 4"),
    (["spiral", "--start", "1,2,x,0", "--goal", "1,2,3,4"], "not a number"),
    (["spiral", "--start", "nan,2,3,0", "--goal", "1,2,3,4"], "NaN"),
    (["spiral", "--start", "0,0,0,0", "--goal", "0,0,1,0"], "coincide"),
    (["spiral", "--batch", "/nonexistent.json"], "not found"),
    (["spiral", "--frobnicate"], "unrecognized"),
    (["riskmap", "--mni-y", "500", "--out", "/tmp/x.png"], "outside the template"),
])
def test_bad_input_gives_one_line_and_exit_2(cli, args, words):
    out = cli(*args)
    assert_one_line_error(out, words)


def test_malformed_batch_json_writes_nothing(cli, tmp_path):
    (tmp_path / "in.json").write_text("[{")
    out = cli("spiral", "--batch", tmp_path / "in.json", "--out", tmp_path / "out.json")
    assert_one_line_error(out, "malformed JSON")
    assert not (tmp_path / "out.json").exists()


def test_committed_default_map_is_what_riskmap_builds(cli, tmp_path):
    pytest.importorskip("nilearn", reason="nilearn is part of the test extra")
    from planner.riskmap import load_riskmap
    from planner.bundled import DEFAULT_MAP

    out = cli("riskmap", "--mni-y", "-8", "--out", tmp_path / "y-8.png")
    assert out.returncode == 0, out.stderr
    assert np.array_equal(load_riskmap(tmp_path / "y-8.png").levels, load_riskmap(DEFAULT_MAP).levels)


def test_batch_records_are_the_single_records_of_the_same_solves():
    from planner.spiral import solve_cubic_arrays
    from sting_sim.cli.spiral import batch_records, records_json, result_record

    starts = np.tile([60.0, 60.0, 0.785, 0.008], (4, 1))
    goals = np.array([[130, 160, 0.2, 0.008], [60, 60, 0.2, 0.008], [0, 0, 0, 0], [130, 160, 0.9, 0.008]])
    batch = solve_cubic_arrays(starts, goals)
    records = batch_records(batch)
    assert records == [result_record(r) for r in batch.results()]
    assert [r["success"] for r in records] == [True, False, False, True]
    assert records[1]["residual"] == [None] * 4 and records[1]["max_abs_kappa"] is None
    assert json.loads(records_json(records)) == records


def test_an_import_failed_by_ctrl_c_counts_as_interrupted_and_no_other_does():
    # pybind11 turns a Ctrl-C during a module's initialisation into "ImportError: initialization
    # failed" caused by the KeyboardInterrupt; that is an interruption (exit 130), anything else is not
    from sting_sim.cli import caused_by_ctrl_c

    def raised(inner):
        try:
            try:
                raise inner
            except BaseException as exc:
                raise ImportError("initialization failed") from exc
        except ImportError as exc:
            return exc

    assert caused_by_ctrl_c(raised(KeyboardInterrupt()))
    assert not caused_by_ctrl_c(raised(ValueError("bad")))
    assert not caused_by_ctrl_c(ImportError("no module named x"))

"""`sting-sim demo3d` and `sting-sim simulate3d`: the 3-D plan followed in the Drake loop, its
files, and the curvature bound on the logged samples under disturbances."""

import json

import numpy as np
import pytest

from sting_sim.cli import main


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo3d")
    assert main(["demo3d", "--out", str(out)]) == 0
    return out


def test_demo3d_writes_six_files_and_follows_the_plan_to_its_target(demo):
    for name in ("plan3d.json", "plan3d.png", "plan3d.html", "sim3d.json", "tracking3d.png", "recording3d.html"):
        assert (demo / name).stat().st_size > 10_000, name
    sim = json.loads((demo / "sim3d.json").read_text())
    assert sim["schema"] == "sting-sim3d/1"
    assert set(sim["log"]) >= {"t", "p", "quaternion", "offset1", "offset2", "offset_rate1", "offset_rate2",
                                "kappa1", "kappa2"}
    m = sim["metrics"]
    assert m["passed"] and m["final_position_error_mm"] <= 0.1 and m["max_tracking_error_mm"] <= 0.1
    q = np.array(sim["log"]["quaternion"])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    assert sim["params"]["speed"] > 0


def test_simulate3d_under_disturbances_keeps_every_logged_curvature_within_the_bound(demo, tmp_path):
    out = tmp_path / "disturbed"
    code = main(["simulate3d", "--plan", str(demo / "plan3d.json"), "--out", str(out), "--gain-error", "0.2",
                 "--kappa-disturbance", "0,0", "--noise-mm", "0.5", "--noise-deg", "1", "--delay", "0.2",
                 "--registration", "0.5,-0.5,0.3,0.02,-0.02,0.01", "--seed", "4"])
    sim = json.loads((out / "sim3d.json").read_text())
    kappa = np.hypot(sim["log"]["kappa1"], sim["log"]["kappa2"])
    assert kappa.max() <= sim["params"]["kappa_max"] * (1 + 1e-12)
    assert sim["metrics"]["bound_violations"] == 0
    assert code == 0 and sim["metrics"]["final_position_error_mm"] <= 2.0


@pytest.mark.parametrize("option, message", [
    (["--gain-error", "1.5"], "gain-error"),
    (["--kappa-disturbance", "1,nan"], "NaN"),
    (["--registration", "1,2"], "6 comma-separated"),
])
def test_simulate3d_refuses_bad_disturbances_in_one_line(demo, tmp_path, capsys, option, message):
    assert main(["simulate3d", "--plan", str(demo / "plan3d.json"), "--out", str(tmp_path)] + option) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "sim3d.json").exists()


def test_montecarlo_accepts_a_3d_scenario_with_paired_draws_and_no_bound_violation(tmp_path):
    import csv

    out = tmp_path / "mc3d"
    assert main(["montecarlo", "--scenario", "default3d", "--runs", "3", "--jobs", "1", "--controller", "chained",
                 "--controller", "pi", "--quiet", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert len(rows) == 6 and all(r["bound_violations"] == "0" for r in rows)
    by_arm = {arm: [r for r in rows if r["arm"] == arm] for arm in ("chained", "pi")}
    for a, b in zip(*by_arm.values()):  # every controller on the same draws
        assert a["registration_dz_mm"] == b["registration_dz_mm"] and a["kappa_disturbance2"] == b["kappa_disturbance2"]
    assert float(rows[0]["registration_dx_mm"]) != 0.0  # default3d's spreads are drawn
    summary = json.loads((out / "summary.json").read_text())
    assert summary["per_controller"]["chained"]["runs"] == 3
    assert main(["montecarlo", "--scenario", "default3d", "--runs", "2", "--oracle-preop", "--out", str(out)]) == 2


@pytest.mark.parametrize("option, message", [
    (["--delay", "nan"], "--delay must be finite"),
    (["--registration", "0,0,0,0,0,1e308"], "rotation 1e+308 rad is beyond"),
    (["--kappa-disturbance="], "2 comma-separated"),
])
def test_simulate3d_names_the_option_and_its_value_in_one_line(demo, tmp_path, capsys, option, message):
    assert main(["simulate3d", "--plan", str(demo / "plan3d.json"), "--out", str(tmp_path / "o")] + option) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def _translate(record, offset):
    """Move a plan3d record's start and target together by `offset` [mm] (its path still ends at the target)."""
    for key in ("start", "target"):
        record[key]["p"] = [a + b for a, b in zip(record[key]["p"], offset)]


@pytest.mark.parametrize("edit, message", [
    (lambda r: _translate(r, [500.0, 0.0, 0.0]), "start.p .* is outside the volume"),  # the whole plan moved
    (lambda r: _translate(r, [50.0, 0.0, 0.0]), "target.p .* is outside the volume"),
    (lambda r: r["constraints"].__setitem__("kappa_max", -1.0), "constraints.kappa_max must be positive"),
    (lambda r: r.__setitem__("volume", "x.nii.gz"), "'volume' must be an object, got 'x.nii.gz'"),
    (lambda r: r.__setitem__("volume", ["x.nii.gz"]), "'volume' must be an object"),
    (lambda r: r.__setitem__("volume", {"file": 5}), "volume.file must be a string, got 5"),
])
def test_a_hand_edited_plan3d_outside_the_volume_or_with_negative_limits_is_refused(demo, tmp_path, capsys,
                                                                                   edit, message):
    import re

    record = json.loads((demo / "plan3d.json").read_text())
    edit(record)
    plan = tmp_path / "edited.json"
    plan.write_text(json.dumps(record))
    assert main(["simulate3d", "--plan", str(plan), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_a_probe_bending_tighter_than_1_mm_is_refused_before_it_overflows_the_figures(demo, tmp_path, capsys):
    from planner.bundled import DEFAULT_PROBE

    probe = tmp_path / "probe.toml"
    probe.write_text(DEFAULT_PROBE.read_text().replace("kappa_max_per_mm = 0.01", "kappa_max_per_mm = 1e308"))
    assert main(["simulate3d", "--plan", str(demo / "plan3d.json"), "--probe", str(probe),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "kappa_max_per_mm 1e+308 /mm is beyond the limit of 1.0 /mm" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_ctrl_c_during_a_long_3d_run_exits_130_at_once_and_writes_nothing(demo, tmp_path):
    """At 0.013 mm/s the 85 mm path takes ~50 s of wall time; the Ctrl-C ends it at the next step."""
    from tests.test_hostile_input import interrupt_during_run

    code, latency, stderr = interrupt_during_run(["simulate3d", "--plan", demo / "plan3d.json", "--speed", "0.013",
                                                  "--out", tmp_path / "o"], settle_s=5.0)
    assert code == 130 and stderr.strip() == "sting-sim: interrupted", stderr
    assert latency < 5.0 and not (tmp_path / "o").exists()


def _edited_plan3d(demo, tmp_path, path, value):
    """demo's plan3d.json with the field at `path` (keys and indices; "selected" for the selected
    candidate's index, "other" for another's) set to `value` (... deletes it)."""
    record = json.loads((demo / "plan3d.json").read_text())
    other = next(i for i in range(len(record["candidates"])) if i != record["selected"])
    path = [{"selected": record["selected"], "other": other}.get(p, p) if i else p for i, p in enumerate(path)]
    node = record
    for key in path[:-1]:
        node = node[key]
    if value is ...:
        del node[path[-1]]
    else:
        node[path[-1]] = value(node[path[-1]]) if callable(value) else value
    (tmp_path / "edited.json").write_text(json.dumps(record))
    return tmp_path / "edited.json"


@pytest.mark.parametrize("path, value, words", [
    (["volume", "file"], ..., "volume.file must be present"),
    (["volume", "sha256"], None, "volume.sha256 must be a string"),
    (["start"], None, "'start' must be an object"),
    (["start", "p"], [1.0, 2.0], "start.p must be a list of 3 numbers"),
    (["start", "p", 0], "1", "start.p must be a finite number"),
    (["target", "p", 1], 1e300, "target.p must be within 1e.06 mm of the origin"),  # its end error overflowed
    (["start", "R"], [[1.0, 0.0, 0.0]], "start.R must be 3 rows of 3 numbers"),
    (["start", "R", 0, 0], 2.0, "start.R: start frame R0 must be orthonormal"),
    (["start", "kappa"], "x", "start.kappa must be a list of 2 numbers"),
    (["target", "p"], None, "target.p must be a list of 3 numbers"),
    (["target", "kappa"], [float("nan"), 0.0], "target.kappa must be a finite number"),
    (["constraints", "dkappa_max"], float("inf"), "constraints.dkappa_max must be a finite number"),
    (["constraints", "clearance_mm"], 0.0, "constraints.clearance_mm must be positive"),
    (["weights"], [0.4, 0.4, 0.2], "'weights' must be an object"),
    (["method"], "paper", "method must be one of sting, cubic"),
    (["frame"], None, "frame must be a string"),
    (["selected"], True, "'selected' must be a candidate index"),
    (["selected"], 10**6, "'selected' must be a candidate index"),
    (["candidates"], {}, "'candidates' must be a non-empty list"),
    (["candidates", "other", "status"], "bogus", "candidates.*status must be one of"),
    (["candidates", "selected", "coeffs1"], None, "coeffs1 must be a list of 1 to 10 numbers"),
    (["candidates", "selected", "coeffs2"], [0.0], "coeffs2 must be a list of 8 numbers"),
    (["candidates", "selected", "coeffs1", 2], "x", "coeffs1 must be a finite number"),
    (["candidates", "selected", "length"], 1e6, "the path length limit"),
    (["candidates", "selected", "coeffs1", -1], 1e10, "bends beyond the plan's constraints: max .kappa. \\S+e\\+23"),
    (["candidates", "selected", "coeffs2", -1], 1e300, "bends beyond the plan's constraints: max .kappa. (inf|nan)"),
    (["candidates", "selected", "coeffs1", 0], 1e-3, "starts with curvature .0.001, 0.0. /mm, not the recorded"),
    (["target", "p", 0], lambda x: x + 0.01, "ends 0.01 mm from the recorded target"),
])
def test_every_field_of_a_hand_edited_plan3d_is_checked_in_one_line(demo, tmp_path, path, value, words):
    """The 2-D reader's rules (planner.planfile_common), the selected path's exact bounds, start
    curvature and end included: a 1e10 high-order term was simulated, a volume that was not an
    object was a traceback."""
    import warnings

    from planner.errors import InputError
    from planner.planfile3d import read_plan3d

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InputError, match=words) as info:
            read_plan3d(_edited_plan3d(demo, tmp_path, path, value))
    assert "\n" not in str(info.value)


def test_simulate3d_refuses_a_plan_beyond_the_probe_that_follows_it(demo, tmp_path, capsys):
    from planner.bundled import DEFAULT_PROBE

    probe = tmp_path / "probe.toml"
    probe.write_text(DEFAULT_PROBE.read_text().replace("kappa_max_per_mm = 0.01", "kappa_max_per_mm = 0.005"))
    assert main(["simulate3d", "--plan", str(demo / "plan3d.json"), "--probe", str(probe),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "the selected path bends beyond the limits of the probe 'STING 4 mm': max |kappa| 0.0064" in err
    assert err.count("\n") == 1 and not (tmp_path / "o").exists()

"""Hostile input: every bad file, value or output folder gives one line and exit 2 (or an
InputError naming it), nothing half-written is left, and a study keeps what it finished."""

import fcntl
import json
import os
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from planner.errors import InputError
from planner.io import check_output_dir, check_output_file, finite_float, output_batch, read_json, read_toml
from tests.conftest import ROOT, assert_one_line_error, run_cli

SCENARIO = ROOT / "data" / "scenarios" / "default.toml"
MAP = ROOT / "data" / "maps" / "mni_coronal_y-8.png"


@pytest.fixture(scope="module")
def small_plan(tmp_path_factory):
    """A 4-candidate plan of the default scenario: 3 feasible, 1 colliding."""
    out = tmp_path_factory.mktemp("small_plan")
    proc = run_cli("plan", "--scenario", SCENARIO, "--theta-range=-1.63:-1.57:4", "--out", out)
    assert proc.returncode == 0, proc.stderr
    return out / "plan.json"


# --- parsers: numbers beyond a float, deep nesting, odd files --------------------------------

@pytest.mark.parametrize("text, words", [
    ('{"x": 1' + "0" * 400 + "}", "beyond the range of a float"),
    ('{"x": 1' + "0" * 5000 + "}", "malformed JSON"),
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ("", "malformed JSON"),
    ("\xff\xfe binary", "not a UTF-8 text file"),
])
def test_read_json_turns_every_parse_failure_into_one_line(tmp_path, text, words):
    path = tmp_path / "f.json"
    path.write_bytes(text.encode("latin-1") if text.startswith("\xff") else text.encode())
    with pytest.raises(InputError, match=words) as info:
        read_json(path, "test file")
    assert str(path) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("text, words", [
    ("x = 1" + "0" * 400, "beyond the range of a float"),
    ("x = " + "[" * 100_000 + "]" * 100_000, "malformed TOML"),
    ("x = 1\x00", "malformed TOML"),
])
def test_read_toml_turns_every_parse_failure_into_one_line(tmp_path, text, words):
    path = tmp_path / "f.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=words):
        read_toml(path, "test file")


def test_an_input_file_beyond_the_size_limit_is_refused_before_reading(tmp_path):
    from planner.limits import MAX_INPUT_FILE_BYTES

    with open(tmp_path / "big.json", "wb") as f:
        f.truncate(MAX_INPUT_FILE_BYTES + 1)  # sparse: nothing is written
    with pytest.raises(InputError, match="larger than the limit"):
        read_json(tmp_path / "big.json", "plan")


def test_a_folder_or_device_where_a_file_is_expected(tmp_path):
    with pytest.raises(InputError, match="is a folder, not a file"):
        read_json(tmp_path, "plan")
    with pytest.raises(InputError, match="not a regular file"):
        read_toml("/dev/null", "scenario")


@pytest.mark.parametrize("value", [10**400, float("nan"), float("inf"), "1", True, None])
def test_finite_float_rejects_what_is_not_a_finite_number(value):
    with pytest.raises(InputError, match="must be a"):
        finite_float(value, "x")


# --- resource limits ------------------------------------------------------------------------

def _png_header_only(path, width, height):
    """A PNG of width x height black pixels, streamed so that the test never holds the image."""
    raw = zlib.compressobj(9)
    row = b"\x00" * (width + 1)
    body = b"".join(raw.compress(row) for _ in range(height)) + raw.flush()

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", body) + chunk(b"IEND", b""))


def test_a_map_beyond_the_size_limit_is_refused_before_decoding(tmp_path):
    from planner.riskmap import load_riskmap

    _png_header_only(tmp_path / "big.png", 5000, 300)
    with pytest.raises(InputError, match="5000 x 300 px is outside the map size limits"):
        load_riskmap(tmp_path / "big.png")


def test_a_jpeg_is_not_a_risk_map(tmp_path):
    from planner.riskmap import load_riskmap

    cv2.imwrite(str(tmp_path / "m.jpg"), np.zeros((10, 10), np.uint8))
    with pytest.raises(InputError, match="not a PNG"):
        load_riskmap(tmp_path / "m.jpg")


@pytest.mark.parametrize("sidecar, words", [
    ("mm_per_px = 0.0001", r"in \[0.05, 10\] mm"),
    ("mm_per_px = 1e300", r"in \[0.05, 10\] mm"),
    ("mm_per_px = 1" + "0" * 400, "beyond the range of a float"),
])
def test_sidecar_pixel_size_limits(tmp_path, sidecar, words):
    from planner.riskmap import load_riskmap

    cv2.imwrite(str(tmp_path / "m.png"), np.zeros((10, 10), np.uint8))
    (tmp_path / "m.toml").write_text(sidecar + "\n")
    with pytest.raises(InputError, match=words):
        load_riskmap(tmp_path / "m.png")


@pytest.mark.parametrize("key, value, words", [
    ("outer_diameter_mm", "1e5", "beyond the limit of 20"),
    ("control_error_mm", "1e5", "beyond the limit of 20"),
    ("speed_mm_s", "1" + "0" * 400, "beyond the range of a float"),
    ("gain_uncertainty", "1.0", "below 1"),
])
def test_probe_limits(tmp_path, key, value, words):
    from planner.probe import load_probe

    text = (ROOT / "models" / "sting_4mm.toml").read_text()
    lines = [f"{key} = {value}" if line.startswith(f"{key} =") else line for line in text.splitlines()]
    (tmp_path / "p.toml").write_text("\n".join(lines))
    with pytest.raises(InputError, match=words):
        load_probe(tmp_path / "p.toml")


def test_clearance_must_be_smaller_than_the_map():
    from planner.cspace import build_clearance_field
    from planner.riskmap import RiskMap

    with pytest.raises(InputError, match="not smaller than the map"):
        build_clearance_field(RiskMap(np.zeros((20, 30), np.uint8)), 25.0)
    with pytest.raises(InputError, match="600 px at 0.05 mm/px, beyond the limit of 128 px"):
        build_clearance_field(RiskMap(np.zeros((2000, 2000), np.uint8), mm_per_px=0.05), 30.0)


@pytest.mark.parametrize("args, words", [
    (["--speed", "1e-6"], "the speed must be at least"),
    (["--speed", "1e300"], "beyond the limit of 20 mm/s"),
    (["--delay", "1e6"], "--delay 1e+06 s is beyond the limit of 5 s"),
    (["--noise-mm", "1e300"], "beyond the limit of 10 mm"),
    (["--omega", "1e300"], "--omega must be a bandwidth"),
    (["--omega", "1e-300"], "--omega must be a bandwidth"),
    (["--seed", "1" + "0" * 40], "--seed must lie in"),
    (["--kappa-disturbance", "1e300"], "|--kappa-disturbance| 1e+300 /mm is beyond the limit of 1 /mm"),
])
def test_simulate_limits_one_line_and_nothing_written(small_plan, tmp_path, args, words):
    proc = run_cli("simulate", "--plan", small_plan, "--out", tmp_path / "o", *args)
    assert_one_line_error(proc, words)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args, words", [
    (["--runs", "1e8"], "--runs 100000000 is beyond the limit of 100000"),
    (["--runs", "2", "--jobs", "100000"], "--jobs 100000 is beyond the limit of"),
    (["--runs", "2", "--delay-s", "1e6"], "montecarlo.delay_s 1e+06 s is beyond the limit"),
    (["--runs", "2", "--seed", "1e30"], "--seed must lie in"),
    (["--runs", "2", "--kappa-disturbance-std", "1e300"], "montecarlo.kappa_disturbance_std 1e+300 /mm"),
    (["--runs", "2", "--scheduler", " "], "--scheduler needs an address"),
    (["--runs", "2", "--scheduler", "ucx://x"], "--scheduler must be a tcp://HOST:PORT address"),
    (["--runs", "2", "--scheduler", "tls://127.0.0.1:9"], "--scheduler must be a tcp://HOST:PORT address"),
])
def test_montecarlo_limits_one_line(tmp_path, args, words):
    proc = run_cli("montecarlo", "--scenario", SCENARIO, "--quiet", "--out", tmp_path / "o", *args)
    assert_one_line_error(proc, words)
    assert not (tmp_path / "o").exists()


def test_spiral_beyond_a_kilometre_is_refused_without_warnings():
    proc = run_cli("spiral", "--start", "0,0,0,0", "--goal", "1e300,0,0,0")
    assert_one_line_error(proc, "within 1e+06 mm of the origin")


def cli_error(capsys, *args) -> str:
    """Run `sting-sim ARGS` in process: it must return 2 with one stderr line `sting-sim: error: ...`
    and no traceback; returns that line."""
    from sting_sim.cli import main

    code = main([str(a) for a in args])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("sting-sim: error: "), err
    return lines[0]


@pytest.mark.parametrize("args, words", [
    (["--observe-every", "1e-6"], "--observe-every 1e-06 mm is finer than the 0.05 mm inserted in one controller "
                                  "period (1 mm/s x 0.05 s)"),
    (["--observe-every", "1e-300"], "--observe-every 1e-300 mm is finer than the 0.05 mm"),
    (["--observe-every", "0.2", "--speed", "5"], "--observe-every 0.2 mm is finer than the 0.25 mm"),
    (["--replan-every", "5e-324"], "--replan-every 4.94066e-324 mm is finer than the 0.05 mm"),
    (["--target-sigma", "1e300"], "--target-sigma 1e+300 mm is beyond the limit of 10 mm"),
])
def test_imaging_or_replanning_finer_than_a_controller_period_is_refused(small_plan, tmp_path, capsys, args, words):
    """An image every 1e-6 mm meant 50 000 images a controller period, each O(images so far):
    the run never ended."""
    line = cli_error(capsys, "simulate", "--plan", small_plan, "--target-shift", "1,0", "--replan-every", "5", *args,
                     "--out", tmp_path / "o")
    assert words in line and not (tmp_path / "o").exists()


@pytest.mark.parametrize("args, words", [
    (["--observe-every", "1e-6", "--replan-every", "5"], "--observe-every 1e-06 mm is finer than the 0.05 mm"),
    (["--replan-every", "0", "--replan-every", "1e-300"], "--replan-every 1e-300 mm is finer than the 0.05 mm"),
    (["--target-sigma", "1e300"], "--target-sigma 1e+300 mm is beyond the limit of 10 mm"),
])
def test_a_study_refuses_imaging_finer_than_a_controller_period(tmp_path, capsys, args, words):
    line = cli_error(capsys, "montecarlo", "--scenario", SCENARIO, "--runs", 2, "--quiet", *args,
                     "--out", tmp_path / "o")
    assert words in line and not (tmp_path / "o").exists()


@pytest.mark.parametrize("args", [["--observe-every", "5"], ["--target-sigma", "0.3"], ["--replan-start", "tip"],
                                  ["--replan-every", "5"], ["--oracle-preop"]])
def test_a_3d_study_refuses_the_replanning_options_it_would_ignore(tmp_path, capsys, args):
    line = cli_error(capsys, "montecarlo", "--scenario", "default3d", "--runs", 2, "--quiet", *args,
                     "--out", tmp_path / "o")
    assert f"({args[0]}: on-line replanning is 2-D only)" in line and not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["spiral", "plan", "plan3d", "simulate3d", "demo3d", "simulate", "demo",
                                     "montecarlo", "riskmap"])
def test_every_usage_error_begins_as_every_other_error(capsys, command):
    from sting_sim.cli import main

    with pytest.raises(SystemExit) as info:
        main([command, "--no-such-option"])
    err = capsys.readouterr().err
    assert info.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith("sting-sim: error: ") and ("--no-such-option" in err or "required" in err), err


@pytest.mark.parametrize("scenario", ["default", "default3d"])
@pytest.mark.parametrize("option, words", [
    ("--registration-mm", "montecarlo.registration_mm 1e+308 mm is beyond the limit of 10 mm"),
    ("--registration-deg", "montecarlo.registration_deg 1e+308 deg is beyond the limit of 30 deg"),
    ("--target-shift-mm", "montecarlo.target_shift_mm 1e+308 mm is beyond the limit of 20 mm"),
    ("--gain-error-std", "montecarlo.gain_error_std 1e+308 is beyond the limit of 1"),
])
def test_every_study_spread_is_bounded_as_a_run_is(tmp_path, capsys, scenario, option, words):
    """At 1e308 the rows read 'error: ValueError', summary.json held NaN and Infinity, exit 0."""
    line = cli_error(capsys, "montecarlo", "--scenario", scenario, "--runs", 2, "--quiet", option, "1e308",
                     "--out", tmp_path / "o")
    assert words in line and not (tmp_path / "o").exists()


def test_a_scenarios_own_spreads_meet_the_same_bounds(tmp_path, capsys):
    text = SCENARIO.read_text().replace("registration_deg = 1.0", "registration_deg = 1e308")
    text = text.replace('"../maps/', f'"{ROOT}/data/maps/').replace('"../../models/', f'"{ROOT}/models/')
    (tmp_path / "s.toml").write_text(text)
    line = cli_error(capsys, "montecarlo", "--scenario", tmp_path / "s.toml", "--runs", 2, "--quiet",
                     "--out", tmp_path / "o")
    assert "montecarlo.registration_deg 1e+308 deg is beyond the limit of 30 deg" in line


@pytest.mark.parametrize("registration, words", [
    ("1e308,0,0,0,0,0", "--registration position 1e+308 mm is beyond the limit of 10 mm"),
    ("1e300,1e300,1e300,0,0,0", "--registration position 1.73205e+300 mm is beyond the limit of 10 mm"),
    ("0,0,0,1e308,1e308,0", "--registration rotation 1.41421e+308 rad is beyond the limit of 30 deg"),
    ("0,0,0,0,1,0", "--registration rotation 57.2958 deg is beyond the limit of 30 deg"),
])
def test_a_huge_registration_is_one_line_and_no_warning(tmp_path, capsys, registration, words):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's overflow warning in the norm reached stderr
        line = cli_error(capsys, "simulate3d", "--plan", tmp_path / "plan3d.json", "--registration", registration,
                         "--out", tmp_path / "o")
    assert words in line


def test_json_outputs_are_standard_json_or_nothing(tmp_path):
    from planner.io import atomic_write_json

    with pytest.raises(ValueError):
        atomic_write_json(tmp_path / "s.json", {"rate": float("nan")})
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("value", ["-inf", "-nan", "-Infinity"])
def test_a_negative_infinity_is_a_value_not_an_option(tmp_path, capsys, value):
    line = cli_error(capsys, "simulate", "--plan", tmp_path / "plan.json", "--speed", value, "--out", tmp_path / "o")
    assert "--speed must be a positive number of mm/s" in line


# --- plan.json as read by simulate -----------------------------------------------------------

def _edit(plan, path, value):
    """Set (or with value ... delete) the field at `path` (keys and indices) of a plan dict."""
    *head, last = path
    node = plan
    for key in head:
        node = node[key]
    if value is ...:
        del node[last]
    else:
        node[last] = value


def test_simulate_refuses_a_plan_whose_start_is_off_the_map(small_plan, tmp_path, capsys):
    plan = json.loads(small_plan.read_text())
    for key, v in (("start", -150.0), ("target", -150.0)):  # the whole plan moved: its path still ends at the target
        plan[key]["x"] += v
    (tmp_path / "p.json").write_text(json.dumps(plan))
    line = cli_error(capsys, "simulate", "--plan", tmp_path / "p.json", "--out", tmp_path / "o")
    assert "start (-40, 168) mm is off the map" in line and not (tmp_path / "o").exists()


def test_simulate_refuses_a_plan_beyond_the_probe_that_follows_it(small_plan, tmp_path, capsys):
    from planner.bundled import DEFAULT_PROBE

    probe = tmp_path / "probe.toml"
    probe.write_text(DEFAULT_PROBE.read_text().replace("dkappa_max_per_mm2 = 0.001", "dkappa_max_per_mm2 = 1e-5"))
    line = cli_error(capsys, "simulate", "--plan", small_plan, "--probe", probe, "--out", tmp_path / "o")
    assert "the selected path bends beyond the limits of the probe 'STING 4 mm': max |dkappa/ds|" in line


@pytest.mark.parametrize("args, words", [
    (["--observe-every", "2"], "--observe-every: only on-line replanning uses them; add --replan-every MM"),
    (["--target-sigma", "0.1", "--replan-start", "tip"], "--target-sigma, --replan-start: only on-line replanning"),
])
def test_imaging_options_without_replanning_are_refused_not_ignored(small_plan, tmp_path, capsys, args, words):
    line = cli_error(capsys, "simulate", "--plan", small_plan, *args, "--out", tmp_path / "o")
    assert words in line
    line = cli_error(capsys, "montecarlo", "--scenario", SCENARIO, "--runs", 2, *args, "--out", tmp_path / "o")
    assert "add an arm with --replan-every MM" in line


@pytest.mark.parametrize("start, words", [
    ("0,0,0,1e300", "curvatures must lie within +-1 /mm"),
    ("0,0,1e5,0", "headings must lie within +-100 rad"),
])
def test_a_spiral_posture_bending_or_turning_beyond_reason_is_refused_without_warnings(capsys, start, words):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # 1e300 /mm overflowed the solver
        assert words in cli_error(capsys, "spiral", "--start", start, "--goal", "100,10,0,0")


def test_spiral_out_without_batch_is_refused_not_ignored(tmp_path, capsys):
    line = cli_error(capsys, "spiral", "--start", "0,0,0,0", "--goal", "100,10,0,0", "--out", tmp_path / "s.json")
    assert "--out is for --batch" in line and not (tmp_path / "s.json").exists()


def _colliding_index(plan):
    return next(i for i, c in enumerate(plan["candidates"]) if c["status"] != "feasible")


@pytest.mark.parametrize("path, value, words", [
    (["selected"], -1, "'selected' must be a candidate index"),
    (["selected"], True, "'selected' must be a candidate index"),
    (["selected"], 1.0, "'selected' must be a candidate index"),
    (["selected"], 99, "'selected' must be a candidate index"),
    (["selected"], "colliding", "is not feasible"),
    (["start"], ..., "'start' must be an object"),
    (["start", "x"], None, "start.x must be a finite number"),
    (["target", "y"], "a", "target.y must be a finite number"),
    (["constraints", "kappa_max"], ..., "constraints.kappa_max"),
    (["map"], None, "'map' must be an object"),
    (["map", "sha256"], None, "map.sha256 must be a string"),
    (["map", "sidecar_sha256"], ..., "map.sidecar_sha256 must be present"),
    (["candidates"], [], "'candidates' must be a non-empty list"),
    (["candidates", "selected", "coeffs"], None, "has no path"),
    (["candidates", "selected", "coeffs"], [0.0, None], "coeffs must be a finite number"),
    (["candidates", "selected", "length"], 1e6, "the path length limit"),
    (["candidates", "selected", "length"], None, "length must be a finite number"),
    (["candidates", "selected", "theta_T"], None, "theta_T must be a finite number"),
    (["candidates", "colliding", "status"], "bogus", "status must be one of"),
    (["candidates"], [{"status": "collision", "coeffs": None}] * 10_001, "beyond the limit of 10000"),
    (["candidates", "colliding", "theta_T"], None, "theta_T must be a finite number"),  # replanning reads them all
    (["candidates", "colliding", "order"], 10**4, "order must be null or an integer from 1 to 9"),
    (["candidates", "colliding", "coeffs", -1], 1e300, "coeffs must be a polynomial whose curvature is finite"),
    (["weights"], "x", "'weights' must be an object"),
    (["weights", "alpha"], "x", "weights.alpha must be a finite number"),
    (["weights", "alpha"], 2.0, "weights must be >= 0 and sum to 1"),
    (["method"], "magic", "method must be one of sting, paper"),
    (["optimizer"], None, "optimizer must be one of batched, slsqp"),
    (["frame"], float("nan"), "frame must be a string"),  # sim.json copies it
    (["start", "theta"], 1e300, "start.theta must be a heading within"),
    (["start", "x"], 1e300, "start .x, y. must be within 1e.06 mm of the origin"),
    (["constraints", "kappa_max"], 1e300, "constraints.kappa_max must be positive, at most 1,"),
    (["constraints", "clearance_mm"], 1e300, "constraints.clearance_mm must be positive, at most 30"),
    (["candidates", "selected", "coeffs", -1], 1e10,
     "bends beyond the plan's constraints: max .kappa. \\S+ /mm > 0.0065 /mm .exact, from its coefficients"),
    (["candidates", "selected", "coeffs", -1], 1e300, "coeffs must be a polynomial whose curvature is finite"),
    (["target", "x"], 121.01, "ends 0.01 mm from the recorded target .more than 0.001 mm."),
    (["candidates", "selected", "coeffs", 0], 1e-3, "starts with curvature .0.001. /mm, not the recorded start's"),
    (["target", "x"], 130.0, "ends 9"),
    (["candidates", "selected", "theta_T"], 0.0, "arrives at heading"),
    (["candidates", "selected", "kappa_T"], 1e-3, "kappa_T 0.001 /mm; plan again"),
])
def test_hand_edited_plans_are_refused_in_one_line(small_plan, tmp_path, path, value, words):
    from planner.planfile import read_plan

    plan = json.loads(small_plan.read_text())
    index = {"selected": plan["selected"], "colliding": _colliding_index(plan)}
    path = [index.get(p, p) if i > 0 else p for i, p in enumerate(path)]
    _edit(plan, path, _colliding_index(plan) if value == "colliding" else value)
    (tmp_path / "p.json").write_text(json.dumps(plan))
    with pytest.raises(InputError, match=words) as info:
        read_plan(tmp_path / "p.json")
    assert "\n" not in str(info.value)


def test_simulate_refuses_a_plan_selecting_a_colliding_candidate_and_writes_nothing(small_plan, tmp_path):
    plan = json.loads(small_plan.read_text())
    plan["selected"] = _colliding_index(plan)
    (tmp_path / "p.json").write_text(json.dumps(plan))
    proc = run_cli("simulate", "--plan", tmp_path / "p.json", "--out", tmp_path / "o")
    assert_one_line_error(proc, "is not feasible")
    assert not (tmp_path / "o").exists()


def test_simulate_refuses_a_plan_whose_map_sidecar_changed(tmp_path):
    cv2.imwrite(str(tmp_path / "m.png"), cv2.imread(str(MAP), cv2.IMREAD_UNCHANGED))
    (tmp_path / "m.toml").write_text("mm_per_px = 1.0\n")
    proc = run_cli("plan", "--map", tmp_path / "m.png", "--start=110,168,-1.289,0", "--target", "121,85,0",
                   "--theta-range=-1.63:-1.57:4", "--kappa-max", "0.0065", "--out", tmp_path / "p")
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "p" / "plan.json").read_text())["map"]["sidecar_sha256"]
    (tmp_path / "m.toml").write_text("mm_per_px = 0.5\n")
    proc = run_cli("simulate", "--plan", tmp_path / "p" / "plan.json", "--out", tmp_path / "o")
    assert_one_line_error(proc, "sidecar has changed since it was planned on")
    assert not (tmp_path / "o").exists()


def test_a_plan_made_with_a_relative_map_path_can_be_followed_from_anywhere(tmp_path):
    proc = run_cli("plan", "--map", "data/maps/mni_coronal_y-8.png", "--start=110,168,-1.289,0",
                   "--target", "121,85,0", "--theta-range=-1.63:-1.57:4", "--kappa-max", "0.0065",
                   "--out", tmp_path / "p", cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert Path(json.loads((tmp_path / "p" / "plan.json").read_text())["map"]["file"]).is_absolute()


# --- output folders --------------------------------------------------------------------------

def test_output_checks(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="is a file, not a folder"):
        check_output_dir(tmp_path / "file")
    with pytest.raises(InputError, match="is a file, not a folder"):
        check_output_dir(tmp_path / "file" / "sub")
    with pytest.raises(InputError, match="cannot write in /proc"):
        check_output_dir("/proc/sting-sim-out")
    with pytest.raises(InputError, match="is a folder, not a file"):
        check_output_file(tmp_path)
    check_output_dir(tmp_path / "new" / "deeper")
    assert not (tmp_path / "new").exists() and sorted(tmp_path.iterdir()) == [tmp_path / "file"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_a_folder_without_write_permission_is_refused(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o555)
    with pytest.raises(InputError, match="cannot write in"):
        check_output_dir(locked / "out")


def test_a_failed_batch_leaves_nothing_and_a_good_one_moves_every_file(tmp_path):
    with pytest.raises(RuntimeError):
        with output_batch(tmp_path / "a" / "b") as batch:
            (batch.dir / "one.json").write_text("{}")
            raise RuntimeError("figure failed")
    assert not (tmp_path / "a").exists()
    with output_batch(tmp_path / "c") as batch:
        (batch.dir / "one.json").write_text("{}")
        (batch.dir / "two.png").write_text("png")
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == [".sting-sim.lock", "one.json", "two.png"]


@pytest.mark.parametrize("command", [
    ["plan", "--scenario", SCENARIO],
    ["simulate", "--plan", "{plan}"],
    ["demo"],
    ["montecarlo", "--scenario", SCENARIO, "--runs", "2", "--quiet"],
])
@pytest.mark.parametrize("where, words", [("file", "is a file, not a folder"),
                                          ("file/sub", "is a file, not a folder")])
def test_every_command_refuses_an_unusable_out_before_working(small_plan, tmp_path, command, where, words):
    (tmp_path / "file").write_text("keep")
    args = [str(small_plan) if a == "{plan}" else a for a in command]
    start = time.monotonic()
    proc = run_cli(*args, "--out", tmp_path / where)
    assert_one_line_error(proc, words)
    assert time.monotonic() - start < 10 and (tmp_path / "file").read_text() == "keep"


@pytest.mark.parametrize("args", [
    ["spiral", "--batch", "{batch}", "--out", "{dir}"],
    ["riskmap", "--mni-y", "0", "--out", "{file}/x.png"],
])
def test_file_outputs_refuse_a_folder_or_a_path_under_a_file(tmp_path, args):
    (tmp_path / "file").write_text("keep")
    (tmp_path / "b.json").write_text("[]")
    subs = {"{batch}": str(tmp_path / "b.json"), "{dir}": str(tmp_path), "{file}": str(tmp_path / "file")}
    args = [subs.get(a, a) for a in args]
    args = [a.replace("{file}", str(tmp_path / "file")) for a in args]
    proc = run_cli(*args)
    assert_one_line_error(proc, "is a f")


def test_two_plans_into_one_folder_never_mix_their_files(tmp_path):
    """Both commands wait on the folder's lock (held here) with their files ready; once it is
    released they move theirs in one after the other, so plan.json and plan.png always come from
    the same command (the run id in plan.json is the one in plan.png's PNG text)."""
    from PIL import Image

    out = tmp_path / "out"
    out.mkdir()
    with open(out / ".sting-sim.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        procs = [subprocess.Popen([sys.executable, "-m", "sting_sim.cli", "plan", "--scenario", str(SCENARIO),
                                   f"--theta-range={r}", "--out", str(out)], cwd=ROOT,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                 for r in ("-1.63:-1.57:4", "-1.65:-1.60:3")]
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            batches = [b for b in out.glob(".sting-sim-batch-*") if (b / "plan.json").exists()]
            if len(batches) == 2 or any(p.poll() is not None for p in procs):
                break
            time.sleep(0.1)
        time.sleep(0.3)
        assert not (out / "plan.json").exists() and not (out / "plan.png").exists()
    for p in procs:
        assert p.wait(timeout=120) in (0, 3), p.stderr.read()
    run_id = json.loads((out / "plan.json").read_text())["run_id"]
    assert Image.open(out / "plan.png").text["Description"] == f"sting-sim run {run_id}"
    assert not list(out.glob(".sting-sim-batch-*"))


def test_a_full_disk_at_write_time_is_one_line(tmp_path, monkeypatch):
    import errno
    import os

    from planner import io

    def full(src, dst):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(io.os, "replace", full)
    with pytest.raises(InputError, match="cannot write .*No space left on device"):
        io.atomic_write_json(tmp_path / "a.json", {})
    with pytest.raises(InputError, match="cannot write .*No space left on device"):
        with output_batch(tmp_path / "out") as batch:
            (batch.dir / "b.json").write_text("{}")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


# --- messages --------------------------------------------------------------------------------

def test_an_output_over_a_pipe_or_device_is_refused_and_leaves_it_in_place(tmp_path, capsys):
    """`spiral --batch B --out /dev/null` renamed a regular file over the device."""
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "in.json").write_text('[{"start": [0, 0, 0, 0], "goal": [100, 10, 0, 0]}]')
    line = cli_error(capsys, "spiral", "--batch", tmp_path / "in.json", "--out", tmp_path / "fifo")
    assert "not a regular file (a device, a pipe or a socket)" in line
    (tmp_path / "o").mkdir()
    os.mkfifo(tmp_path / "o" / "plan.png")
    line = cli_error(capsys, "plan", "--scenario", SCENARIO, "--theta-range=-1.63:-1.57:4", "--out", tmp_path / "o")
    assert "plan.png: not a regular file" in line
    assert (tmp_path / "fifo").is_fifo() and (tmp_path / "o" / "plan.png").is_fifo()
    assert [p.name for p in (tmp_path / "o").iterdir()] == ["plan.png"]  # plan.json not moved in either


def test_an_empty_file_name_is_refused(tmp_path):
    proc = run_cli("plan", "--scenario", SCENARIO, "--out", "")
    assert_one_line_error(proc, "invalid path value: ''")


def test_a_newline_in_a_file_name_stays_on_one_line(tmp_path):
    proc = run_cli("simulate", "--plan", tmp_path / "bad\nname.json", "--out", tmp_path / "o")
    assert_one_line_error(proc, "plan not found")
    assert "bad\\nname.json" in proc.stderr


def test_batch_entries_with_huge_numbers_fail_alone(tmp_path):
    (tmp_path / "in.json").write_text('[{"start": [0, 0, 0, 0], "goal": [1e300, 0, 0, 0]},'
                                      ' {"start": [0, 0, 0, 0], "goal": [100, 10, 0, 0]}]')
    proc = run_cli("spiral", "--batch", tmp_path / "in.json", "--out", tmp_path / "out.json")
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    recs = json.loads((tmp_path / "out.json").read_text())
    assert [r["success"] for r in recs] == [False, True] and "within" in recs[0]["message"]


def _wait_until_loaded(proc, library: str, timeout_s: float = 60.0) -> None:
    """Wait until the process has mapped a shared library whose path contains `library` (its
    command module is being imported, inside main), however loaded the machine is."""
    deadline = time.monotonic() + timeout_s
    while library not in Path(f"/proc/{proc.pid}/maps").read_text() and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(0.5)


def test_ctrl_c_while_planning_is_one_line_exit_130_and_writes_nothing(tmp_path):
    import signal

    # 10,000 cubic candidates plan for about a second and import nothing on the way (the batched
    # default fan now ends within the half second waited below). A Ctrl-C inside the import of a
    # compiled module such as scipy.optimize is caught all the same, but CPython run with -m then
    # ends by SIGINT (returncode -2; a shell shows 130 either way).
    proc = subprocess.Popen([sys.executable, "-m", "sting_sim.cli", "plan", "--scenario", str(SCENARIO),
                             "--theta-range=-1.85:-1.05:10000", "--method", "cubic", "--out", str(tmp_path / "o")],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_until_loaded(proc, "cv2")  # inside the command: planning is under way
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130 and stderr.strip() == "sting-sim: interrupted", stderr
    assert not (tmp_path / "o").exists()


def test_a_short_run_still_gets_its_recording(small_plan, tmp_path):
    """At 20 mm/s an 84 mm plan is 126 samples, fewer than the recording's 120 body segments
    need for two samples each."""
    proc = run_cli("simulate", "--plan", small_plan, "--speed", "20", "--out", tmp_path)
    assert proc.returncode in (0, 4) and proc.stderr == "", proc.stderr
    assert (tmp_path / "recording.html").stat().st_size > 10_000


def test_a_scenario_name_in_any_script_or_with_dollars_plans_silently(tmp_path):
    """The name titles plan.png: a glyph the font lacks made matplotlib warn on stderr, and
    '$\\frac$' was parsed as mathtext and raised."""
    text = SCENARIO.read_text().replace('"../maps/', f'"{ROOT}/data/maps/').replace('"../../models/', f'"{ROOT}/models/')
    text = text.replace('name = "default"', 'name = "d\\u00e9faut \\u4e2d\\u6587 $\\\\frac$ \\U0001F600"')
    (tmp_path / "s.toml").write_text(text)
    proc = run_cli("plan", "--scenario", tmp_path / "s.toml", "--theta-range=-1.63:-1.57:4", "--out", tmp_path / "o")
    assert proc.returncode == 0 and proc.stderr.startswith("sting-sim: note: planning at kappa_max"), proc.stderr
    assert len(proc.stderr.splitlines()) == 1, proc.stderr  # the bound's note, no warning
    assert json.loads((tmp_path / "o" / "plan.json").read_text())["scenario"].startswith("d\u00e9faut \u4e2d")


def test_ctrl_c_while_simulating_is_one_line_exit_130_and_writes_nothing(small_plan, tmp_path):
    """Ctrl-C is held back while Drake runs (raised inside a pydrake callback it would turn into
    a TypeError traceback) and honoured when the run is over."""
    import signal

    proc = subprocess.Popen([sys.executable, "-m", "sting_sim.cli", "simulate", "--plan", str(small_plan),
                             "--speed", "0.05", "--out", str(tmp_path / "o")], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_until_loaded(proc, "pydrake")
    time.sleep(2.0)  # Drake running or the outputs being written (the whole command takes ~3.5 s)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130 and stderr.strip() == "sting-sim: interrupted", stderr
    assert not (tmp_path / "o").exists()


def interrupt_during_run(args, cwd=ROOT, settle_s: float = 2.0):
    """Start `sting-sim ARGS`, Ctrl-C it `settle_s` after pydrake is loaded (its run under way);
    returns (exit code, seconds from the Ctrl-C to the exit, stderr)."""
    import signal

    proc = subprocess.Popen([sys.executable, "-m", "sting_sim.cli", *map(str, args)], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_until_loaded(proc, "pydrake")
    time.sleep(settle_s)
    proc.send_signal(signal.SIGINT)
    sent = time.monotonic()
    _, stderr = proc.communicate(timeout=300)
    return proc.returncode, time.monotonic() - sent, stderr


def test_a_nested_deferral_shares_the_flag_and_an_ignored_ctrl_c_stays_ignored():
    import signal

    from sting_sim.signals import sigint_deferred

    with sigint_deferred() as outer:
        with sigint_deferred() as inner:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)  # the handler runs between bytecodes
        assert inner is outer and outer.is_set()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as in a study's worker process
    try:
        with sigint_deferred() as stop:
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN and not stop.is_set()
    finally:
        signal.signal(signal.SIGINT, previous)


def test_ctrl_c_ends_a_long_run_at_once_not_when_drake_is_done(small_plan, tmp_path):
    """At 0.02 mm/s the run takes ~20 s of wall time; a Simulator monitor sees the Ctrl-C at the
    next step."""
    code, latency, stderr = interrupt_during_run(["simulate", "--plan", small_plan, "--speed", "0.02",
                                                  "--out", tmp_path / "o"])
    assert code == 130 and stderr.strip() == "sting-sim: interrupted", stderr
    assert latency < 5.0 and not (tmp_path / "o").exists()


def test_output_piped_into_head_is_no_traceback(tmp_path):
    entries = [{"start": [0, 0, 0, 0], "goal": [100, 10 + i % 7, 0, 0]} for i in range(3000)]
    (tmp_path / "in.json").write_text(json.dumps(entries))  # ~1 MB of answers, more than a pipe holds
    proc = subprocess.run(f"{sys.executable} -m sting_sim.cli spiral --batch {tmp_path / 'in.json'} | head -c 10",
                          shell=True, cwd=ROOT, capture_output=True, text=True)
    assert proc.stderr == "" and len(proc.stdout) == 10, proc.stderr

"""`sting-sim simulate` / `demo`: sim.json contract, the HTML recording, bad input."""

import json
import subprocess
import sys
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from tests.conftest import CHROMIUM, ROOT, assert_one_line_error, screenshot


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from tests.conftest import run_cli

    out = tmp_path_factory.mktemp("demo")
    return run_cli("demo", "--out", out), out


def test_demo_plans_simulates_and_passes(demo):
    proc, out = demo
    assert proc.returncode == 0, proc.stderr
    assert "PASSED" in proc.stdout
    assert proc.stderr.splitlines() == ["sting-sim: note: planning at kappa_max 0.0065 /mm, the probe's trackable "
                                        "bound (its limit is 0.01 /mm; --kappa-max sets another)"]  # and no warning
    for name in ("plan.json", "plan.png", "sim.json", "tracking.png", "recording.html"):
        assert (out / name).stat().st_size > 10_000


def test_sim_json_contract(demo):
    _, out = demo
    sim = json.loads((out / "sim.json").read_text())
    assert sim["schema"] == "sting-sim/1"
    assert set(sim["log"]) >= {"t", "x", "y", "theta", "offset", "offset_rate", "kappa"}
    m = sim["metrics"]
    for key in ("max_tracking_error_mm", "rms_tracking_error_mm", "final_position_error_mm",
                "final_heading_error_rad", "min_clearance_mm", "max_abs_kappa", "max_abs_dkappa_ds",
                "bound_violations", "reached_target", "passed"):
        assert key in m
    p = sim["params"]
    for key in ("speed", "k_offset", "offset_max", "offset_rate_max", "controller", "gains", "disturbances", "seed"):
        assert key in p
    assert m["passed"] and m["bound_violations"] == 0
    assert np.abs(sim["log"]["kappa"]).max() <= p["kappa_max"]
    assert "[t[i], t[i+1])" in sim["conventions"]["offset_rate"] and p["outside_design_range"] is False
    assert m["max_tracking_error_mm"] <= 0.1 and m["final_position_error_mm"] <= 0.1


def test_simulate_with_noise_logs_the_measured_pose(cli, demo, tmp_path):
    _, out = demo
    proc = cli("simulate", "--plan", out / "plan.json", "--controller", "pi", "--noise-mm", "0.5",
               "--noise-deg", "1", "--gain-error", "0.2", "--seed", "3", "--out", tmp_path)
    assert proc.returncode in (0, 4), proc.stderr
    sim = json.loads((tmp_path / "sim.json").read_text())
    assert set(sim["log"]["measured"]) == {"x", "y", "theta"}
    assert sim["params"]["disturbances"]["noise_mm"] == 0.5 and sim["params"]["seed"] == 3
    assert sim["metrics"]["bound_violations"] == 0


@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (installed by .ci/run)")
@pytest.mark.parametrize("width, height", [(1200, 900), (900, 1200)])
def test_recording_html_draws_the_scene_offline(demo, tmp_path, width, height):
    from planner.frame import Grid
    from sting_sim.cli.simulate import _window

    _, out = demo
    html = (out / "recording.html").read_text()
    assert "<script" in html and 'src="http' not in html  # self-contained
    shot = tmp_path / "shot.png"
    screenshot(out / "recording.html", shot, width, height)
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (height, width)
    grey = img[:, :, 0].astype(int)
    is_grey = (np.abs(img[:, :, 0].astype(int) - img[:, :, 1]) <= 1) & (np.abs(img[:, :, 1].astype(int) - img[:, :, 2]) <= 1)
    for level in (0, 51, 102, 153, 204, 255):  # the map in its true grey levels, untone-mapped
        assert np.mean(is_grey & (grey == level)) > 0.005, level
    b, g, r = (img[:, :, i].astype(int) for i in range(3))
    teal = (r < 50) & (g > r + 30) & (b > r + 30)  # the selected path (lit cyan), never a map grey
    assert teal.sum() > 200

    # Meshcat's background here is white like the map's 255 level, so the framing is checked on the
    # selected path instead: with the window (the whole map and the paths) fitted whole and centred
    # in the pane, the path's bounding box lands where that fit puts it (give or take the tip sphere
    # and the ribbon width).
    plan, log = json.loads((out / "plan.json").read_text()), json.loads((out / "sim.json").read_text())["log"]
    path_xy = (np.array(plan["path"]["x"]), np.array(plan["path"]["y"]))
    grid = Grid(tuple(plan["map"]["shape"]), plan["map"]["mm_per_px"])
    x0, x1, y0, y1 = _window(path_xy, SimpleNamespace(x=np.array(log["x"]), y=np.array(log["y"])), grid)
    assert x0 < 0 < grid.width_mm < x1 and y0 < 0 < grid.height_mm < y1  # the whole map in view
    px_per_mm = min(width / (x1 - x0), height / (y1 - y0))  # the window just fits
    px, py = np.array(plan["path"]["x"]), np.array(plan["path"]["y"])
    expected = np.array([width / 2 + (px.min() - (x0 + x1) / 2) * px_per_mm,  # left, right, top, bottom [px]
                         width / 2 + (px.max() - (x0 + x1) / 2) * px_per_mm,
                         height / 2 - (py.max() - (y0 + y1) / 2) * px_per_mm,
                         height / 2 - (py.min() - (y0 + y1) / 2) * px_per_mm])
    rows, cols = np.nonzero(teal)
    seen = np.array([cols.min(), cols.max(), rows.min(), rows.max()])
    assert np.all(np.abs(seen - expected) < 0.025 * min(width, height)), (seen, expected.round())


@pytest.mark.parametrize("args, words", [
    (["--plan", "/nonexistent/plan.json"], "plan not found"),
    (["--plan", "{bad}"], "malformed JSON"),
    (["--plan", "{schema}"], "not a sting-plan/1 plan"),
    (["--plan", "{none}"], "no selected path"),
    (["--plan", "{good}", "--controller", "magic"], "invalid choice"),
    (["--plan", "{good}", "--speed=-1"], "--speed must be a positive"),
    (["--plan", "{good}", "--noise-mm=-0.5"], "--noise-mm must be >= 0"),
    (["--plan", "{good}", "--delay=-1"], "--delay must be >= 0"),
    (["--plan", "{good}", "--gain-error", "nan"], "must be finite"),
])
def test_bad_simulate_input_one_line_exit_2_nothing_written(cli, demo, tmp_path, args, words):
    _, out = demo
    files = {"{bad}": "{not json", "{schema}": json.dumps({"schema": "other/9"}),
             "{none}": json.dumps({**json.loads((out / "plan.json").read_text()), "selected": None})}
    args = list(args)
    for i, a in enumerate(args):
        if a in files:
            (tmp_path / "p.json").write_text(files[a])
            args[i] = str(tmp_path / "p.json")
        elif a == "{good}":
            args[i] = str(out / "plan.json")
    target = tmp_path / "out"
    proc = cli("simulate", *args, "--out", target)
    assert_one_line_error(proc, words)
    assert not target.exists()


def test_a_plan_beyond_the_robust_curvature_gets_one_note(cli, tmp_path):
    plan_dir = tmp_path / "plan"
    proc = cli("plan", "--scenario", ROOT / "data/scenarios/default.toml", "--kappa-max", "0.01",
               "--theta-range=-1.72:-1.70:3", "--out", plan_dir)
    assert proc.returncode == 0, proc.stderr
    proc = cli("simulate", "--plan", plan_dir / "plan.json", "--out", tmp_path / "sim")
    assert proc.returncode in (0, 4)
    notes = proc.stderr.strip().splitlines()
    assert len(notes) == 1 and "exceeds 0.0067 /mm" in notes[0] and "the trackable bound (0.0065 /mm" in notes[0]


def test_changed_map_is_refused(cli, demo, tmp_path):
    _, out = demo
    plan = json.loads((out / "plan.json").read_text())
    plan["map"]["sha256"] = "0" * 64
    (tmp_path / "p.json").write_text(json.dumps(plan))
    proc = cli("simulate", "--plan", tmp_path / "p.json", "--out", tmp_path / "o")
    assert_one_line_error(proc, "changed since it was planned")


def test_simulate_does_not_import_drake_for_planning_commands():
    code = "import sys, sting_sim.cli, sting_sim.cli.plan, sting_sim.cli.spiral, sting_sim.cli.montecarlo; print('pydrake' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.stdout.strip() == "False"

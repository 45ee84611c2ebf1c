"""`sting-sim plan` and scenario validation: the bundled scenarios, plan.json, bad input."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from planner.errors import InputError
from planner.scenario import load_scenario
from tests.conftest import ROOT, assert_one_line_error

SCENARIOS = ROOT / "data" / "scenarios"


@pytest.fixture(scope="module")
def default_plan(tmp_path_factory):
    from tests.conftest import run_cli

    out = tmp_path_factory.mktemp("plan")
    proc = run_cli("plan", "--scenario", SCENARIOS / "default.toml", "--out", out)
    return proc, out


def test_default_scenario_selects_a_feasible_path_some_only_through_the_obstacle_cost(default_plan):
    proc, out = default_plan
    assert proc.returncode == 0, proc.stderr
    plan = json.loads((out / "plan.json").read_text())
    assert plan["schema"] == "sting-plan/1"
    cands = plan["candidates"]
    feasible = [c for c in cands if c["status"] == "feasible"]
    assert len(feasible) >= 5
    assert any(c["stage"] != "cubic" for c in feasible)
    chosen = cands[plan["selected"]]
    assert chosen["status"] == "feasible"
    assert chosen["max_abs_kappa"] <= plan["constraints"]["kappa_max"]
    assert chosen["min_clearance_mm"] >= plan["constraints"]["clearance_mm"]
    assert chosen["cost"] == min(c["cost"] for c in feasible)
    # the straight line from entry to target crosses Avoid (what makes the scenario interesting)
    from planner.riskmap import load_riskmap

    m = load_riskmap(plan["map"]["file"])
    s, t = plan["start"], plan["target"]
    xs, ys = np.linspace(s["x"], t["x"], 500), np.linspace(s["y"], t["y"], 500)
    r, c = m.grid.pixel_index(xs, ys)
    assert (m.levels[r, c] == 255).any()


def test_plan_json_contract_fields_and_sampled_path(default_plan):
    _, out = default_plan
    plan = json.loads((out / "plan.json").read_text())
    for key in ("schema", "units", "frame", "map", "constraints", "start", "target", "weights",
                "candidates", "selected", "path"):
        assert key in plan
    assert set(plan["map"]) >= {"file", "sha256", "mm_per_px", "shape"}
    assert set(plan["constraints"]) >= {"kappa_max", "dkappa_max", "clearance_mm", "probe_diameter_mm",
                                        "control_error_mm"}
    for c in plan["candidates"]:
        assert set(c) >= {"theta_T", "order", "coeffs", "length", "status", "min_clearance_mm", "risk",
                          "max_abs_kappa", "max_abs_dkappa", "cost"}
    path = plan["path"]
    assert np.diff(path["s"]).max() <= 0.5 + 1e-12
    assert math.hypot(path["x"][-1] - plan["target"]["x"], path["y"][-1] - plan["target"]["y"]) <= 1e-9
    chosen = plan["candidates"][plan["selected"]]
    assert abs(path["theta"][-1] - chosen["theta_T"]) <= 1e-9
    assert (out / "plan.png").stat().st_size > 20_000


def test_plan_png_shows_the_selected_path_and_records_the_run(default_plan):
    from PIL import Image

    proc, out = default_plan
    plan = json.loads((out / "plan.json").read_text())
    png = Image.open(out / "plan.png")
    assert png.size == (1430, 660) and png.mode == "RGB"
    assert png.info["Description"] == f"sting-sim run {plan['run_id']}"
    assert png.info["dpi"] == pytest.approx((110, 110), abs=0.01)
    rgb = np.asarray(png)
    cyan = np.all(rgb == (0, 229, 255), axis=2)  # figures.SELECTED_COLOUR, drawn opaque
    assert cyan[:, : rgb.shape[1] // 2].sum() > 300  # along the selected path on the map
    assert cyan[:, rgb.shape[1] // 2 :].sum() == 0  # the curvature panel draws it in black


def test_plan_png_pixels_are_matplotlibs_savefig(tmp_path):
    """figures.save_figure encodes the Agg canvas itself (RGB, OpenCV): the same pixels as
    matplotlib's own savefig at the same dpi."""
    import io

    from PIL import Image

    from planner.workspace import Workspace, plan
    from sting_sim import figures

    ws = Workspace.from_scenario("default")
    result = plan(ws.query(thetas=(-1.62, -1.60, -1.58)), ws)

    def drawn():
        fig, ax = figures.new_figure(1, 1, (5, 4), dict(left=0.12, right=0.97, bottom=0.12, top=0.92))
        figures.draw_map(ax, ws.riskmap, ws.field, figures._window(result))
        figures.draw_candidates(ax, result)
        figures._legend(ax, result)
        return fig

    figures.save_figure(drawn(), tmp_path / "ours.png", run_id="r1")
    buf = io.BytesIO()
    drawn().savefig(buf, format="png", dpi=figures.PNG_DPI)
    ours, theirs = Image.open(tmp_path / "ours.png"), Image.open(buf)
    assert ours.size == theirs.size == (550, 440)
    assert np.array_equal(np.asarray(ours), np.asarray(theirs.convert("RGB")))
    assert ours.info["Description"] == "sting-sim run r1" and ours.info["dpi"] == pytest.approx(theirs.info["dpi"])


@pytest.mark.parametrize("optimizer, loads_optimize", [(None, False), ("slsqp", True)])
def test_plan_command_loads_only_what_it_needs(tmp_path, optimizer, loads_optimize):
    """The 2-D plan needs neither scipy.ndimage (OpenCV's EDT, numpy sampling) nor pyplot, and
    scipy.optimize only for the SLSQP reference: each costs 0.1-0.3 s of the command's start."""
    import subprocess
    import sys

    argv = ["plan", "--scenario", "default", "--out", str(tmp_path / "o")]
    argv += ["--optimizer", optimizer] if optimizer else []
    code = ("import sys\nfrom sting_sim.cli import main\nassert main(%r) == 0\n"
            "print(sorted(m for m in ('scipy.ndimage', 'scipy.optimize', 'matplotlib.pyplot', 'pydrake') "
            "if m in sys.modules))" % (argv,))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == str(["scipy.optimize"] if loads_optimize else [])


def test_paper_query_reports_why_nothing_is_feasible_with_exit_3(cli, tmp_path):
    proc = cli("plan", "--scenario", SCENARIOS / "paper.toml", "--out", tmp_path)
    assert proc.returncode == 3
    assert "no feasible candidate" in proc.stderr and "collision" in proc.stderr
    assert json.loads((tmp_path / "plan.json").read_text())["selected"] is None


def test_map_start_target_without_a_scenario(cli, tmp_path):
    proc = cli("plan", "--map", ROOT / "data/maps/mni_coronal_y-8.png", "--start=110,168,-1.289,0",
               "--target", "121,85,0", "--theta-range=-1.75:-1.6:5", "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert len(plan["candidates"]) == 5 and plan["weights"]["alpha"] == pytest.approx(1 / 3)


@pytest.mark.parametrize("extra, words", [
    (["--weights", "0.5,0.6,0.1"], "sum to 1"),
    (["--weights=-0.2,0.6,0.6"], "sum to 1"),
    (["--target="], "--target needs 3"),  # an empty value is refused, not replaced by the scenario's
    (["--theta-range="], "--theta-range needs A:B:N"),
    (["--theta-range=-1:-2:5"], "empty or reversed"),
    (["--theta-range=-1:1:0"], "at least 1"),
    (["--theta-range=-1.8:-1.7:10000000"], "heading count 10000000 is beyond the limit of 10000"),
    (["--target", "110,120,0"], "inside an obstacle"),
    (["--start=110,171,-1.3,0"], "too close to Avoid"),
    (["--start=250,10,0,0"], "outside the map"),
    (["--target", "121,85,0.5"], "exceeds kappa_max"),
    (["--start", "nan,1,1,0"], "NaN"),
    (["--theta-range", "1e300:1e301:2"], "headings must lie within +-100 rad"),
    (["--start", "121,85,0,0"], "start and target are the same point"),
    (["--map", "/nonexistent.png"], "not found"),
    (["--kappa-max", "0.02"], "exceeds the probe's limit 0.01 /mm"),
    (["--scenario", "nosuch"], "bundled scenarios: default, default3d, left, paper"),
])
def test_bad_plan_input_one_line_exit_2_and_no_files(cli, tmp_path, extra, words):
    out = tmp_path / "out"
    proc = cli("plan", "--scenario", SCENARIOS / "default.toml", "--out", out, *extra)
    assert_one_line_error(proc, words)
    assert not out.exists()


def write_scenario(tmp_path, text):
    path = tmp_path / "s.toml"
    base = (SCENARIOS / "default.toml").read_text().replace("../maps/", str(SCENARIOS.parent / "maps") + "/")
    base = base.replace("../../models/", str(ROOT / "models") + "/")
    path.write_text(text(base))
    return path


@pytest.mark.parametrize("edit, words", [
    (lambda b: "extra = 1\n" + b, "unknown key"),
    (lambda b: b.replace("count = 61", "count = 61\nbogus = 2"), "unknown key"),
    (lambda b: b.replace("count = 61", 'count = "61"'), "must be an integer"),
    (lambda b: b.replace("x = 110.0", 'x = "a"'), "must be a number"),
    (lambda b: b.replace("[fan]", "[fan]\narrival_kappas = []"), "empty"),
    (lambda b: b.replace('schema = "sting-scenario/1"', 'schema = "other/2"'), "schema"),
    (lambda b: b.replace("theta_min = -1.85", ""), "missing"),
    (lambda b: b + "[[", "malformed TOML"),
])
def test_scenario_files_with_unknown_keys_or_wrong_types_are_rejected(tmp_path, edit, words):
    with pytest.raises(InputError, match=words):
        load_scenario(write_scenario(tmp_path, edit))


def test_bundled_scenarios_load():
    for name in ("default", "paper"):
        s = load_scenario(SCENARIOS / f"{name}.toml")
        assert Path(s.map_path).is_file() and len(s.thetas) == 61 and sum(s.weights) == pytest.approx(1)

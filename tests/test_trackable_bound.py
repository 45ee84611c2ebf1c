"""A default plan is one the probe can follow: plans use the probe's trackable bound
kappa_max (1 - u) / (1 + u) (1 - margin) unless asked otherwise, and such an ad-hoc plan tracks
to within 0.01 mm in nominal tissue, in 2-D and 3-D, where one at the probe's limit does not."""

import json

import numpy as np
import pytest

from planner import Workspace, Workspace3D, plan
from planner.bundled import DEFAULT_MAP, DEFAULT_PROBE, MNI_RISK_VOLUME
from planner.errors import InputError
from planner.probe import load_probe
from sting_sim.cli import main
from sting_sim.diagram import Disturbances, Disturbances3D
from sting_sim.run import RunConfig, simulate
from sting_sim.run3d import follow_path3d
from sting_sim.scoring import lateral_errors, reference_segments
from controllers.reference import PathReference

START_2D, TARGET_2D = (110.0, 168.0, -1.289, 0.0), (121.0, 85.0, 0.0)  # the default scenario's, ad hoc
START_3D, TARGET_3D = (13.0, -55.0, 71.0), (28.0, -8.0, 2.0)
DIRECTION_3D = (0.3019, 0.5367, -0.7879)
CLIP = 0.01 / 1.2  # the controller's command clip kappa_max / (1 + u) [1/mm]


def test_the_trackable_bound_is_what_the_clip_reaches_in_the_softest_tissue_less_the_margin():
    probe = load_probe(DEFAULT_PROBE)
    u, m = probe.gain_uncertainty, probe.feedback_margin
    assert probe.trackable_kappa_per_mm == pytest.approx(probe.kappa_max_per_mm * (1 - u) / (1 + u) * (1 - m), rel=1e-12)
    assert probe.trackable_kappa_per_mm == 0.0065 < probe.kappa_max_per_mm == 0.01
    assert [probe.kappa_bound_name(k) for k in (0.0065, 0.01, 0.008)] == ["trackable", "probe limit", "custom"]


@pytest.mark.parametrize("line, words", [("feedback_margin = 1.5", "between 0 and 1"),
                                         ("feedback_margin = 0", "between 0 and 1"),
                                         ("feedback_margin = nan", "feedback_margin")])
def test_a_bad_feedback_margin_is_refused(tmp_path, line, words):
    probe = tmp_path / "probe.toml"
    text = DEFAULT_PROBE.read_text().replace("feedback_margin = 0.025", line)
    probe.write_text(text)
    with pytest.raises(InputError, match=words):
        load_probe(probe)


def test_a_probe_file_without_a_feedback_margin_keeps_the_bundled_one(tmp_path):
    probe = tmp_path / "probe.toml"
    probe.write_text("\n".join(line for line in DEFAULT_PROBE.read_text().splitlines()
                               if not line.startswith("feedback_margin")))
    assert load_probe(probe).trackable_kappa_per_mm == 0.0065


def max_lateral_2d(path, ws):
    log = simulate(path, ws.probe, ws.riskmap.grid, RunConfig(), Disturbances())
    return float(lateral_errors(log, reference_segments(PathReference(path))).max())


def test_an_ad_hoc_2d_plan_uses_the_trackable_bound_and_tracks_within_a_hundredth_of_a_mm():
    ws = Workspace.from_files(DEFAULT_MAP)
    default = plan(ws.query(start=START_2D, target=TARGET_2D), ws)
    assert default.query.kappa_max == ws.probe.trackable_kappa_per_mm
    chosen = default.selected_candidate
    assert chosen.max_abs_kappa <= 0.0065
    assert max_lateral_2d(chosen.path, ws) <= 0.01
    at_limit = plan(ws.query(start=START_2D, target=TARGET_2D, kappa_max=0.01), ws).selected_candidate
    assert at_limit.max_abs_kappa > CLIP  # what the default used to be: clipped even in nominal tissue
    assert max_lateral_2d(at_limit.path, ws) > 0.01


@pytest.fixture(scope="module")
def ws3d():
    return Workspace3D.from_files(MNI_RISK_VOLUME)


def max_lateral_3d(candidate, ws):
    _, _, metrics = follow_path3d(candidate.path, ws.volume, ws.field, ws.probe, RunConfig(), Disturbances3D(),
                                  np.array(TARGET_3D))
    return metrics["max_tracking_error_mm"]


def test_an_ad_hoc_3d_plan_uses_the_trackable_bound_and_tracks_within_a_hundredth_of_a_mm(ws3d):
    query = ws3d.query(start_p=START_3D, start_direction=DIRECTION_3D, target_p=TARGET_3D)
    assert query.kappa_max == ws3d.probe.trackable_kappa_per_mm
    chosen = plan(query, ws3d).selected_candidate
    assert chosen.max_abs_kappa <= 0.0065
    assert max_lateral_3d(chosen, ws3d) <= 0.01


def test_the_plan_files_record_which_bound_was_used(tmp_path, capsys):
    assert main(["plan", "--scenario", "default", "--out", str(tmp_path / "a")]) == 0
    assert "planning at kappa_max 0.0065 /mm, the probe's trackable bound" in capsys.readouterr().err
    constraints = json.loads((tmp_path / "a" / "plan.json").read_text())["constraints"]
    assert constraints["kappa_max"] == 0.0065 and constraints["kappa_bound"] == "trackable"
    assert constraints["kappa_probe_limit"] == 0.01 and constraints["kappa_trackable"] == 0.0065
    assert main(["plan", "--scenario", "default", "--kappa-max", "0.01", "--out", str(tmp_path / "b")]) == 0
    assert "above the probe's trackable bound 0.0065 /mm" in capsys.readouterr().err
    assert json.loads((tmp_path / "b" / "plan.json").read_text())["constraints"]["kappa_bound"] == "probe limit"


def test_plan3d_records_the_bound_and_simulate3d_notes_an_untrackable_plan(tmp_path, capsys):
    out = tmp_path / "p"
    assert main(["plan3d", "--scenario", "default3d", "--kappa-max", "0.01", "--count", "31", "--out", str(out)]) == 0
    assert "above the probe's trackable bound" in capsys.readouterr().err
    record = json.loads((out / "plan3d.json").read_text())
    assert record["constraints"]["kappa_bound"] == "probe limit"
    peak = record["candidates"][record["selected"]]["max_abs_kappa"]
    main(["simulate3d", "--plan", str(out / "plan3d.json"), "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert (f"the plan's peak curvature {peak:.4f} /mm exceeds 0.0067 /mm" in err) == (peak > 0.01 * 0.8 / 1.2)

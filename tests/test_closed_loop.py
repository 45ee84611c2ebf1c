"""Closed-loop runs: curvature and offset-rate bounds hold in every logged sample, tracking is
accurate, and the executed path keeps its clearance (issue: curvature bounds during execution)."""

import numpy as np
import pytest

from controllers.reference import PathReference
from planner import Workspace, load_probe, plan
from sting_sim.diagram import Disturbances
from planner.bundled import DEFAULT_PROBE
from sting_sim.run import RunConfig, simulate
from sting_sim.scoring import score

PROBE = load_probe(DEFAULT_PROBE)
DISTURBED = {
    "gain+20%": Disturbances(gain_error=0.2),
    "gain-20%": Disturbances(gain_error=-0.2),
    "noise": Disturbances(noise_mm=0.5, noise_deg=1.0, seed=7),
    "delay": Disturbances(delay_s=0.2),
    "all": Disturbances(gain_error=-0.2, noise_mm=0.5, noise_deg=1.0, delay_s=0.2, seed=11),
}


@pytest.fixture(scope="module", params=["default", "left"])
def scenario(request):
    ws = Workspace.from_scenario(request.param)
    query = ws.query()
    chosen = plan(query, ws).selected_candidate
    return chosen.path, ws.riskmap, ws.field, query, chosen.theta_T


def run(scenario, controller, dist):
    path, riskmap, field_, query, theta_T = scenario
    ref = PathReference(path)
    log = simulate(path, PROBE, riskmap.grid, RunConfig(controller=controller), dist, ref)
    return log, score(log, ref, field_, PROBE, query.target[:2], theta_T, PROBE.speed_mm_s)


def assert_bounds(log, metrics):
    assert np.abs(log.kappa).max() <= PROBE.kappa_max_per_mm
    assert np.abs(log.offset_rate).max() <= PROBE.offset_rate_max_mm_s
    assert np.abs(log.offset).max() <= PROBE.offset_max_mm
    assert metrics["bound_violations"] == 0
    assert metrics["min_clearance_mm"] >= PROBE.outer_diameter_mm / 2


@pytest.mark.parametrize("controller", ["feedforward", "pi", "chained"])
def test_nominal_model_tracks_within_a_tenth_of_a_millimetre(scenario, controller):
    log, m = run(scenario, controller, Disturbances())
    assert_bounds(log, m)
    assert m["max_tracking_error_mm"] <= 0.1  # the requirement
    assert m["max_tracking_error_mm"] <= 2e-3  # what the loop achieves: catches accuracy regressions
    assert m["final_position_error_mm"] <= 0.1 and m["reached_target"] and m["passed"]


@pytest.mark.parametrize("controller", ["feedforward", "pi", "chained"])
@pytest.mark.parametrize("case", list(DISTURBED))
def test_every_logged_sample_obeys_the_bounds_under_disturbances(scenario, controller, case):
    log, m = run(scenario, controller, DISTURBED[case])
    assert_bounds(log, m)
    if controller != "feedforward":
        assert m["max_tracking_error_mm"] <= 2.0
        assert m["final_position_error_mm"] <= 2.0


def test_feedback_beats_feedforward_when_the_tissue_is_stiffer(scenario):
    _, ff = run(scenario, "feedforward", DISTURBED["gain+20%"])
    _, fb = run(scenario, "chained", DISTURBED["gain+20%"])
    assert fb["max_tracking_error_mm"] < 0.2 * ff["max_tracking_error_mm"]


def test_same_seed_same_run(scenario):
    a, _ = run(scenario, "pi", DISTURBED["noise"])
    b, _ = run(scenario, "pi", DISTURBED["noise"])
    c, _ = run(scenario, "pi", Disturbances(noise_mm=0.5, noise_deg=1.0, seed=8))
    assert np.array_equal(a.x, b.x) and not np.array_equal(a.x, c.x)

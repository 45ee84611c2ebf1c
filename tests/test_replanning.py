"""On-line replanning inside the closed loop (issue 10): a target that moves during insertion
(brain shift) is reached by replanning from the tracked tip; the curvature bound still holds;
each replan starts at the tip with its curvature; bad input is refused before the run."""

import json
from functools import lru_cache

import numpy as np
import pytest

from controllers.reference import PathReference
from planner import Workspace, plan
from planner.curvature_path import CurvaturePath, polyval, shifted_coeffs
from planner.batch_optimize import optimize_batch
from planner.optimize import polish_batch
from planner.replan import (ReplanSettings, ReplanWorld, TargetImaging, TargetMotion, predict_target, replan,
                            replan_reason, smooth_polish)
from sting_sim.diagram import Disturbances
from controllers.systems import read_history
from controllers.tissue_gain import TissueFit
from sting_sim.replanning import Replanner, make_setup
from sting_sim.run import RunConfig, actuator_model, simulate
from sting_sim.scoring import score
from tests.conftest import ROOT, assert_one_line_error

SHIFT = (2.1, -2.1)  # 3 mm, mostly across the arrival direction
NOISY = Disturbances(noise_mm=0.5, noise_deg=1.0, seed=4)


@lru_cache(maxsize=1)
def planned():
    ws = Workspace.from_scenario("default")
    query = ws.query()
    return ws, query, plan(query, ws).selected_candidate


def run(every, dist=Disturbances(), shift=SHIFT, sigma=0.3, controller="chained", start="reference", observe=5.0):
    ws, query, chosen = planned()
    probe = ws.probe
    setup = make_setup(query, ws.riskmap, ws.field, probe, chosen.path, chosen.theta_T, shift, every, observe, sigma,
                       dist.seed, start)
    ref = PathReference(chosen.path)
    log = simulate(chosen.path, probe, ws.riskmap.grid, RunConfig(controller=controller), dist, ref, setup)
    theta_T = next((r["theta_T"] for r in reversed(log.replans) if r["status"] == "replanned"), chosen.theta_T)
    return log, score(log, ref, ws.field, probe, setup.motion.final, theta_T, probe.speed_mm_s), setup


# --- plain code --------------------------------------------------------------------------------

def test_the_target_moves_linearly_with_depth_and_then_stays():
    m = TargetMotion((10.0, 20.0), (2.0, -1.0), 80.0)
    assert np.allclose(m.position(0.0), [10, 20]) and np.allclose(m.position(40.0), [11, 19.5])
    assert np.allclose(m.position(200.0), [12, 19]) and np.allclose(m.final, [12, 19])


def test_imaging_is_seeded_and_noisy_with_the_given_sigma():
    m = TargetMotion((0.0, 0.0), (0.0, 0.0), 80.0)
    a, b = TargetImaging(5.0, 0.3, 1), TargetImaging(5.0, 0.3, 2)
    assert np.array_equal(a.observe(3, m)[1], a.observe(3, m)[1]) and not np.array_equal(a.observe(3, m)[1],
                                                                                           b.observe(3, m)[1])
    errors = np.array([a.observe(k, m)[1] for k in range(2000)])
    assert errors.std() == pytest.approx(0.3, rel=0.05) and a.observe(3, m)[0] == 15.0


def test_the_target_prediction_fits_the_shift_rate_and_trusts_few_images_little():
    obs = [(d, 1.0 + 0.02 * d, 2.0 - 0.01 * d) for d in np.arange(0.0, 85.0, 5.0)]
    many = predict_target(obs, 80.0, (1.0, 2.0), 80.0, sigma_mm=0.01)
    assert np.allclose(many, [2.6, 1.2], atol=1e-3)  # exact data: the line
    few = predict_target(obs[:3], 80.0, (1.0, 2.0), 80.0, sigma_mm=0.3)
    assert 1.0 < few[0] < 1.0 + 0.5 * 1.6  # three images over 10 mm: shrunk towards the plan


def test_the_running_fit_of_many_images_is_the_batch_regression_over_them():
    from planner.replan import ShiftFit

    rng = np.random.default_rng(4)
    d = np.arange(0.0, 80.0, 0.05)  # an image every 0.05 mm: 1600
    obs = np.column_stack([d, 1.0 + 0.02 * d + rng.normal(0, 0.3, len(d)), 2.0 + rng.normal(0, 0.3, len(d))])
    fit = ShiftFit((1.0, 2.0))
    for d, x, y in obs:
        fit = fit.add(d, (x, y))
    d, dev = obs[:, 0], obs[:, 1:] - [1.0, 2.0]
    b = (d[:, None] * dev).sum(axis=0) / (d @ d + (0.3 * 80.0 / 2.0) ** 2)
    assert np.allclose(fit.predict(80.0, 80.0), [1.0, 2.0] + 80.0 * b, rtol=0, atol=1e-12)


def test_replans_are_due_every_distance_or_on_a_large_predicted_error_but_never_near_the_end():
    s = ReplanSettings(every_mm=5.0, budget_mm=2.0)
    assert replan_reason(s, 5.0, 5.0, 40.0, 0.5, False) == "scheduled"
    assert replan_reason(s, 5.0, 5.0, 40.0, 0.05, False) is None  # the path already ends at the estimate
    assert replan_reason(s, 6.0, 10.0, 40.0, 2.5, True) == "predicted end error"
    assert replan_reason(s, 6.0, 10.0, 40.0, 2.5, False) is None  # no new estimate, nothing new to plan for
    assert replan_reason(s, 10.0, 10.0, 4.9, 9.0, True) is None  # 4.9 mm left cannot turn
    assert replan_reason(ReplanSettings(every_mm=0.0), 10.0, 0.0, 40.0, 9.0, True) is None


def test_the_shifted_polynomial_is_the_remainder_of_the_path():
    c = np.array([0.001, 2e-4, -3e-6, 1e-8, -2e-11])
    sigma = np.linspace(0, 30, 7)
    assert np.allclose(polyval(shifted_coeffs(c, 12.5), sigma), polyval(c, 12.5 + sigma), rtol=0, atol=1e-15)


def branch(s0):
    """The bundled plan, its remainder's start state at progress s0 [mm] and a replanning world."""
    ws, query, chosen = planned()
    path = chosen.path
    head = CurvaturePath(path.start, path.coeffs, s0).end_state()
    world = ReplanWorld(query, ws.riskmap, ws.field, ws.probe.outer_diameter_mm / 2,
                        actuator_model(ws.probe, ws.probe.speed_mm_s).kappa_command_max)
    return world, chosen, (*head[:3], float(path.kappa(s0)))


def test_the_smooth_re_aim_spreads_a_correction_that_the_minimum_norm_step_piles_up():
    """The bundled plan bends at 99.97 % of kappa_max: aiming its remainder 0.5 mm short."""
    world, chosen, tip = branch(10.0)
    path, k_max = chosen.path, world.query.kappa_max
    starts = np.array([tip])
    goals = np.array([[world.query.target[0], world.query.target[1] + 0.5, chosen.theta_T, 0.0]])
    init = np.array([shifted_coeffs(path.coeffs, 10.0)]), np.array([path.length - 10.0])
    results = [polish_batch(starts, goals, *init), smooth_polish(starts, goals, *init, kappa_scale=k_max)]
    (c_mn, S_mn, ok_mn), (c_sm, S_sm, ok_sm) = results
    assert ok_mn[0] and ok_sm[0]
    assert CurvaturePath(tip[:3], c_mn[0], S_mn[0]).curvature_bounds()[0] > 1.5 * k_max
    assert CurvaturePath(tip[:3], c_sm[0], S_sm[0]).curvature_bounds()[0] <= k_max


def test_a_shift_beyond_the_bent_remainder_is_reached_with_the_bounds_active():
    world, chosen, tip = branch(10.0)
    target = np.array(world.query.target[:2]) + (-0.5, 0.0)
    out = replan(world, ReplanSettings(every_mm=5.0), tip, target, chosen.path, 10.0, chosen.theta_T)
    assert out.status == "replanned" and out.stage == "re-aimed within the bounds" and out.fraction == 1.0
    assert np.hypot(*(out.path.end_state()[:2] - target)) <= 1e-6
    k, dk = out.path.curvature_bounds()
    assert k <= world.query.kappa_max and dk <= world.query.dkappa_max
    samples = out.path.sample(0.25)
    assert world.field.distance_at(samples.x, samples.y).min() >= world.query.clearance_mm


def test_an_estimate_out_of_reach_is_approached_as_far_as_the_bounds_allow():
    world, chosen, tip = branch(10.0)
    target = np.array(world.query.target[:2]) + (-2.0, 0.0)  # no plan reaches it even from the entry
    out = replan(world, ReplanSettings(every_mm=5.0), tip, target, chosen.path, 10.0, chosen.theta_T)
    assert out.status == "replanned" and 0 < out.fraction < 1 and "of the way" in out.stage
    before, after = (np.hypot(*(p.end_state()[:2] - target)) for p in (chosen.path, out.path))
    assert after <= before - 0.5
    assert out.path.curvature_bounds()[0] <= world.query.kappa_max
    none = replan(world, ReplanSettings(every_mm=5.0, partial_fractions=()), tip, target, chosen.path, 10.0,
                  chosen.theta_T)
    assert none.path is None and none.status.startswith("kept: ")


# --- the closed loop -----------------------------------------------------------------------------

@pytest.mark.parametrize("dx", [-0.5, -1.0, -2.0])
def test_the_bounded_re_aim_stops_at_its_first_answer_for_the_nearest_aim(monkeypatch, dx):
    """The bounded re-aim deforms rows aimed at the estimate and at points short of it; only the
    nearest aim reached is taken, so rows stop once a row of their aim or a nearer one is
    accepted: the same aim as deforming every row to the end, feasible, in fewer iterations."""
    import planner.replan as replanning

    world, chosen, tip = branch(10.0)
    target = np.array(world.query.target[:2]) + (dx, 0.0)
    iterations = {}

    def counted(key, keep_rank):
        def optimize(*args):
            outcome = optimize_batch(*args[:-1], args[-1] if keep_rank else None)
            iterations[key] = int(outcome.nit.sum())
            return outcome
        return optimize

    outcomes = {}
    for key, keep_rank in (("first answer", True), ("to the end", False)):
        monkeypatch.setattr(replanning, "optimize_batch", counted(key, keep_rank))
        outcomes[key] = replan(world, ReplanSettings(every_mm=5.0), tip, target, chosen.path, 10.0, chosen.theta_T)
    first, full = outcomes.values()
    assert first.status == full.status == "replanned" and first.fraction == full.fraction
    assert first.stage == full.stage and first.stage.startswith("re-aimed within the bounds")
    assert iterations["first answer"] <= 0.9 * iterations["to the end"]
    aim = np.array(chosen.path.end_state()[:2]) + first.fraction * (target - chosen.path.end_state()[:2])
    assert np.hypot(*(first.path.end_state()[:2] - aim)) <= 1e-6
    k, dk = first.path.curvature_bounds()
    assert k <= world.query.kappa_max and dk <= world.query.dkappa_max
    samples = first.path.sample(0.25)
    assert world.field.distance_at(samples.x, samples.y).min() >= first.clearance_mm


def test_a_3mm_brain_shift_is_reached_within_1mm_with_replanning_and_missed_without():
    _, pre, _ = run(0.0)
    log, on, _ = run(5.0)
    assert pre["final_position_error_mm"] > 2.0 and not pre["passed"]
    assert on["final_position_error_mm"] <= 1.0 and on["passed"] and on["replans"] >= 3
    assert on["bound_violations"] == 0 and on["max_tracking_error_mm"] <= 0.1


def test_with_tracker_and_imaging_noise_the_moved_target_is_reached_within_2mm():
    log, m, _ = run(5.0, NOISY)
    assert m["final_position_error_mm"] <= 2.0 and m["passed"] and m["replans"] >= 1


def test_replanning_without_a_shift_still_reaches_the_planned_target():
    """Replanning chases the imaging noise (0.3 mm): 0.63 mm here, where the kept plan has 0."""
    log, m, _ = run(5.0, shift=(0.0, 0.0))
    assert m["final_position_error_mm"] <= 1.0 and m["passed"]


def test_each_replan_starts_at_the_recorded_tip_with_its_curvature_and_no_jump_in_curvature():
    ws, _, _ = planned()
    act = actuator_model(ws.probe, ws.probe.speed_mm_s)
    for dist in (Disturbances(), NOISY):
        log, _, _ = run(5.0, dist, start="tip")
        done = [r for r in log.replans if r["status"] == "replanned"]
        assert done and all(r["status"].startswith("kept: ") for r in log.replans if r not in done)
        for r in done:
            path = CurvaturePath(tuple(r["tip"][:3]), np.array(r["coeffs"]), r["length"])
            assert path.coeffs[0] == pytest.approx(r["tip"][3], abs=1e-12)
            k = int(np.argmin(np.abs(log.t - r["t"])))
            assert log.t[k] == pytest.approx(r["t"], abs=1e-9)
            # the tip's nominal curvature from the encoder offset at that sample: continuous
            assert r["tip"][3] == pytest.approx(act.k_offset * log.offset[k], abs=1e-12)
            # the tip pose: the tracker's samples on the path averaged over the last 1 mm (the
            # lateral error changes over centimetres: the average lags it by micrometres)
            truth = np.array([log.x[k], log.y[k], log.theta[k]])
            tol = (0.3, 0.3, np.deg2rad(1.0)) if dist.noisy else (1e-4, 1e-4, 1e-5)
            assert np.all(np.abs(np.array(r["tip"][:3]) - truth) <= tol)
            assert np.hypot(*(path.end_state()[:2] - r["aimed_at"])) <= 1e-6
            if r["aim_fraction"] == 1.0:
                assert np.hypot(*np.subtract(r["aimed_at"], r["target_estimate"])) <= 1e-6
            assert r["plan_time_s"] > 0 and r["inserted_mm"] == pytest.approx(r["t"] * ws.probe.speed_mm_s)


def test_each_replan_from_the_reference_branches_off_the_path_followed_with_its_curvature():
    ws, _, chosen = planned()
    log, _, _ = run(5.0, NOISY)
    previous = chosen.path
    done = [r for r in log.replans if r["status"] == "replanned"]
    assert len(done) >= 3 and all(r["start_from"] == "reference" for r in done)
    for r in done:
        samples = previous.sample(0.02)
        k = int(np.argmin(np.hypot(samples.x - r["tip"][0], samples.y - r["tip"][1])))
        assert np.hypot(samples.x[k] - r["tip"][0], samples.y[k] - r["tip"][1]) <= 0.02
        assert abs(samples.kappa[k] - r["tip"][3]) <= 0.02 * 1e-3 + 1e-9  # dkappa_max x the sampling step
        previous = CurvaturePath(tuple(r["tip"][:3]), np.array(r["coeffs"]), r["length"])
        # the plan's kappa_max, or the reach the tissue fit allows (controllers.tissue_gain), never the probe's limit
        bound = ws.query().kappa_max if r["kappa_bound"] is None else max(r["kappa_bound"], abs(r["tip"][3]))
        assert previous.coeffs[0] == r["tip"][3] and previous.curvature_bounds()[0] <= bound * (1 + 1e-9)
        assert previous.curvature_bounds()[0] < ws.probe.kappa_max_per_mm


class _CheckedReplanner(Replanner):
    """A Replanner that also keeps the tissue fit and the error window itself, from every sample
    (as it did before the controller kept them), and counts where they differ from the
    controller's history at its events."""

    def __init__(self, *args):
        super().__init__(*args)
        self.own = (TissueFit(), ())
        self.events = self.mismatches = 0

    def _update(self, context, state):
        old = context.get_abstract_state(int(self._state)).get_value()
        x, y, theta = self._pose.Eval(context).tolist()
        offset = float(self._offset.Eval(context)[0])
        fit, window = self.own
        if self.due(old, context.get_time()):
            self.events += 1
            self.mismatches += read_history(self._history.Eval(context)) != (fit, window)
        err = old.current.reference.errors(x, y, theta, float(self._progress.Eval(context)[0]))
        window = (window + ((err.s, err.e_y, err.e_theta),))[-self.setup.settings.pose_window:]
        fit = fit.add(theta, offset, self._speed * self._period, self._k_offset)
        status = super()._update(context, state)
        new = state.get_abstract_state(int(self._state)).get_value()
        self.own = (fit, () if new.current.version != old.current.version else window)
        return status


def test_the_history_the_replanner_reads_from_the_controller_is_every_sample_it_would_have_kept(monkeypatch):
    """The replanner acts only on due periods; the tissue fit and the errors of the last samples
    on the current path, which need every sample, come from the controller's state: at every
    event they equal (to the bit) what the replanner would have folded from every sample itself.
    Images every 0.3 mm bring events within a window's length (20 samples, 1 mm) of a replan."""
    made = []
    monkeypatch.setattr("sting_sim.replanning.Replanner", lambda *a: made.append(_CheckedReplanner(*a)) or made[-1])
    dist = Disturbances(gain_error=-0.15, noise_mm=0.5, noise_deg=1.0, delay_s=0.1, seed=3)
    log, m, _ = run(5.0, dist, observe=0.3)
    checked = made[0]
    assert checked.events >= 250 and checked.mismatches == 0 and m["replans"] >= 5


@pytest.mark.parametrize("gain", [-0.2, 0.2])
def test_the_curvature_bound_holds_in_every_sample_with_replanning_under_gain_error_and_delay(gain):
    ws, _, _ = planned()
    act = actuator_model(ws.probe, ws.probe.speed_mm_s)
    dist = Disturbances(gain_error=gain, noise_mm=0.5, noise_deg=1.0, delay_s=0.2, seed=9)
    log, m, _ = run(5.0, dist)
    clip = act.kappa_command_max / act.k_offset
    assert np.abs(log.kappa).max() <= ws.probe.kappa_max_per_mm * (1 + 1e-12)
    assert np.abs(log.offset).max() <= clip * (1 + 1e-12)
    assert m["bound_violations"] == 0 and m["replans"] >= 1


def test_in_soft_tissue_a_registration_error_is_corrected_without_a_saturated_overshoot():
    """Run 760 of the 1000-run study: a 1.1 mm registration error, tissue 17 % softer than nominal.
    With the integral winding up on the full error (no controllers.laws.INTEGRAL_BAND_MM) the law
    overshot to a 3.9 deg heading error on the way into the plan's hardest bend, which the clip
    then took 40 mm to remove, and the tip ended 2.0 mm off the moved target here (0.61 mm now)."""
    dist = Disturbances(gain_error=-0.17, noise_mm=0.5, noise_deg=1.0, delay_s=0.1,
                        initial_error=(-1.14, 0.08, 0.005), seed=2086745235)
    log, m, _ = run(5.0, dist, shift=(1.27, 0.07))
    assert m["final_position_error_mm"] <= 0.8 and m["passed"] and m["bound_violations"] == 0


# --- the command line ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def plan_json(tmp_path_factory):
    from tests.conftest import run_cli

    out = tmp_path_factory.mktemp("plan")
    proc = run_cli("plan", "--scenario", ROOT / "data" / "scenarios" / "default.toml", "--out", out)
    assert proc.returncode == 0, proc.stderr
    return out / "plan.json"


def test_simulate_replans_and_records_each_replan(cli, plan_json, tmp_path):
    proc = cli("simulate", "--plan", plan_json, "--target-shift", "2.1,-2.1", "--replan-every", "5", "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    sim = json.loads((tmp_path / "sim.json").read_text())
    assert sim["replans"] and sim["metrics"]["final_position_error_mm"] <= 1.0
    for key in ("t", "inserted_mm", "tip", "target_estimate", "plan_time_s", "status"):
        assert key in sim["replans"][0]
    assert {"coeffs", "length"} <= set(next(r for r in sim["replans"] if r["status"] == "replanned"))
    assert sim["target"]["true"] == pytest.approx([sim["target"]["planned"][0] + 2.1, sim["target"]["planned"][1] - 2.1])
    assert sim["params"]["replanning"]["every_mm"] == 5.0


def test_replanning_without_a_shift_is_fine(cli, plan_json, tmp_path):
    proc = cli("simulate", "--plan", plan_json, "--replan-every", "10", "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "sim.json").read_text())["replans"]


@pytest.mark.parametrize("extra, words", [
    (("--replan-every", "-1"), "--replan-every must be a finite number >= 0"),
    (("--replan-every", "nan"), "--replan-every must be a finite number >= 0"),
    (("--observe-every", "-5"), "--observe-every must be a finite number >= 0"),
    (("--observe-every", "0"), "--observe-every must be > 0"),
    (("--target-sigma", "nan"), "--target-sigma must be a finite number >= 0"),
    (("--target-sigma", "-0.1"), "--target-sigma must be a finite number >= 0"),
    (("--target-shift", "nan,0"), "--target-shift: NaN"),
    (("--target-shift", "1"), "--target-shift needs 2"),
    (("--target-shift", "9,-9"), "inside Avoid"),
    (("--target-shift", "500,0"), "outside the map"),
])
def test_bad_replanning_input_is_one_line_and_writes_nothing(cli, plan_json, tmp_path, extra, words):
    out = tmp_path / "out"
    proc = cli("simulate", "--plan", plan_json, "--replan-every", "5", *extra, "--out", out)
    assert_one_line_error(proc, words)
    assert not (out / "sim.json").exists()


# --- Monte Carlo arms ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from tests.conftest import run_cli

    out = tmp_path_factory.mktemp("mc")
    proc = run_cli("montecarlo", "--scenario", ROOT / "data" / "scenarios" / "default.toml", "--runs", 3, "--seed", 2,
                   "--replan-every", 0, "--replan-every", 5, "--oracle-preop", "--quiet", "--jobs", 2, "--out", out)
    assert proc.returncode == 0, proc.stderr
    return out


def test_every_replanning_arm_sees_the_same_draws_and_is_summarised(study):
    import csv

    rows = list(csv.DictReader(open(study / "runs.csv")))
    arms = {"chained", "chained+replan5mm", "chained+oracle-preop"}
    assert {r["arm"] for r in rows} == arms and len(rows) == 9
    for key in ("replan_every_mm", "replans", "max_replan_time_s", "oracle_preop"):
        assert key in rows[0]
    by = {(r["arm"], r["run"]): r for r in rows}
    for i in map(str, range(3)):
        assert len({by[(a, i)]["target_shift_dx_mm"] for a in arms}) == 1
        assert len({by[(a, i)]["gain_error"] for a in arms}) == 1
    assert all(int(by[("chained+replan5mm", i)]["replans"]) >= 1 for i in map(str, range(3)))
    summary = json.loads((study / "summary.json").read_text())
    assert set(summary["per_controller"]) == arms and summary["replan_every_mm"] == [0.0, 5.0]
    times = summary["per_controller"]["chained+replan5mm"]["replan_time_s"]
    assert 0 < times["p50"] <= times["p95"] <= times["max"]
    assert summary["per_controller"]["chained"]["replan_time_s"] is None


def test_the_old_replan_option_names_its_successor(cli, tmp_path):
    proc = cli("montecarlo", "--scenario", ROOT / "data" / "scenarios" / "default.toml", "--runs", 2, "--replan",
               "--out", tmp_path)
    assert_one_line_error(proc, "--replan is now --oracle-preop")


@pytest.mark.parametrize("extra, words", [(("--replan-every", "-5"), "--replan-every must be"),
                                          (("--replan-every", "nan"), "--replan-every must be"),
                                          (("--observe-every", "0"), "--observe-every must be > 0"),
                                          (("--target-sigma", "-1"), "--target-sigma must be")])
def test_bad_montecarlo_replanning_input(cli, tmp_path, extra, words):
    proc = cli("montecarlo", "--scenario", ROOT / "data" / "scenarios" / "default.toml", "--runs", 2, *extra,
               "--out", tmp_path)
    assert_one_line_error(proc, words)
    assert not (tmp_path / "summary.json").exists()

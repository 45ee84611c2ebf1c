"""The on-line tissue fit (controllers.tissue_gain) and its two uses in replanning: the curvature
bound of a replanned path and the governor's clip tightened for tissue stiffer than the design
range (controllers.governor.tightened, never looser than the design's)."""

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np
from hypothesis import given, settings, strategies as st

from controllers.governor import governed_rate, offset_clip, tightened
from controllers.reference import PathReference
from controllers.tissue_gain import (TissueEstimate, TissueFit, covering_gain_uncertainty, reachable_kappa,
                                     REACH_MARGIN)
from planner import Workspace, load_probe, plan
from planner.bundled import DEFAULT_PROBE
from sting_sim.diagram import Disturbances
from sting_sim.replanning import make_setup
from sting_sim.run import DEFAULT_PERIOD_S, RunConfig, actuator_model, simulate
from sting_sim.scoring import score

PROBE = load_probe(DEFAULT_PROBE)
ACT = actuator_model(PROBE, PROBE.speed_mm_s)
K = PROBE.k_offset_per_mm2
KMAX = PROBE.kappa_max_per_mm
DS = PROBE.speed_mm_s * DEFAULT_PERIOD_S


@lru_cache(maxsize=1)
def planned():
    ws = Workspace.from_scenario("default")
    query = ws.query()
    return ws, query, plan(query, ws).selected_candidate


def simulate_run(dist, shift=(0.0, 0.0), every=0.0, tissue_estimate=True, prior_shift_mm=None, omega=None):
    ws, query, chosen = planned()
    setup = None
    if every > 0:
        setup = make_setup(query, ws.riskmap, ws.field, PROBE, chosen.path, chosen.theta_T, shift, every, 5.0, 0.3,
                           dist.seed, prior_shift_mm=prior_shift_mm)
        setup = replace(setup, settings=replace(setup.settings, tissue_estimate=tissue_estimate))
    ref = PathReference(chosen.path)
    log = simulate(chosen.path, PROBE, ws.riskmap.grid, RunConfig(controller="chained", omega=omega), dist, ref, setup)
    target = np.asarray(query.target[:2]) + shift
    theta_T = next((r["theta_T"] for r in reversed(log.replans) if r["status"] == "replanned"), chosen.theta_T)
    return log, score(log, ref, ws.field, PROBE, target, theta_T, PROBE.speed_mm_s)


def fitted(log) -> TissueFit:
    fit = TissueFit()
    for i in range(len(log.t)):
        fit = fit.add(float(log.measured[i, 2]), float(log.offset[i]), DS if i else 0.0, K)
    return fit


# --- the fit ---------------------------------------------------------------------------------

def test_noiseless_headings_give_the_gain_and_the_additive_curvature_exactly():
    s = np.arange(0, 60.0, DS)
    offset = 6.0 * np.sin(s / 15.0)
    phi = np.concatenate([[0.0], np.cumsum(K * 0.5 * (offset[1:] + offset[:-1]) * DS)])
    theta = -1.3 + 0.75 * phi + 2e-4 * s
    fit = TissueFit()
    for i, (t, o) in enumerate(zip(theta, offset)):
        fit = fit.add(float(t), float(o), DS if i else 0.0, K)
    est = fit.estimate()
    assert abs(est.gain - 0.75) < 1e-8 and abs(est.kappa_d - 2e-4) < 1e-9
    assert est.cov[0][0] < 1e-12  # no residual, no uncertainty


def test_a_heading_that_crosses_pi_is_unwrapped():
    s = np.arange(0, 40.0, DS)
    offset = 5.0 + 3.0 * np.sin(s / 8.0)
    phi = np.concatenate([[0.0], np.cumsum(K * 0.5 * (offset[1:] + offset[:-1]) * DS)])
    theta = np.pi - 0.05 + 1.1 * phi  # crosses +pi after about 9 mm; the tracker reports it wrapped
    fit = TissueFit()
    for i, (t, o) in enumerate(zip(np.angle(np.exp(1j * theta)), offset)):
        fit = fit.add(float(t), float(o), DS if i else 0.0, K)
    est = fit.estimate()
    assert abs(est.gain - 1.1) < 1e-8 and abs(est.kappa_d) < 1e-9


def test_no_estimate_before_the_offset_has_moved_for_20mm():
    fit = TissueFit()
    for i in range(int(19.0 / DS)):
        fit = fit.add(-1.3, 0.0, DS if i else 0.0, K)
    assert fit.estimate() is None


def test_from_the_noisy_tracker_the_fit_finds_the_drawn_tissue_within_its_uncertainty():
    """Tracker noise 0.5 mm, 1 deg every 0.05 mm, a 0.1 s delay and a registration error; the
    tissue 30 % softer than nominal with an additive 1e-4 /mm: beyond the design range."""
    dist = Disturbances(gain_error=-0.3, kappa_disturbance=1e-4, noise_mm=0.5, noise_deg=1.0, delay_s=0.1,
                        initial_error=(0.4, -0.3, 0.01), seed=3)
    log, _ = simulate_run(dist)
    est = fitted(log).estimate()
    sd_g, sd_d = math.sqrt(est.cov[0][0]), math.sqrt(est.cov[1][1])
    assert abs(est.gain - 0.7) < 0.03 and abs(est.gain - 0.7) < 3 * sd_g
    assert abs(est.kappa_d - 1e-4) < 3 * sd_d and sd_d < 2e-4
    mean, std = est.reach(ACT.kappa_command_max, -1.0)  # what the clip gives, bending as the plan does
    assert abs(mean - (0.7 * ACT.kappa_command_max - 1e-4)) < 3 * std and std < 2e-4


# --- its uses --------------------------------------------------------------------------------

def _estimate(gain, kappa_d, sd_g=0.01, sd_d=2e-5):
    return TissueEstimate(gain, kappa_d, ((sd_g**2, 0.0), (0.0, sd_d**2)), 60.0)


def test_the_replan_bound_is_the_reach_at_the_clip_less_the_uncertainty_and_the_feedback_margin():
    kc = ACT.kappa_command_max
    bound = reachable_kappa(_estimate(0.9, 1e-4), kc, KMAX, -1.0)
    reach_sd = math.hypot(kc * 0.01, 2e-5)
    assert math.isclose(bound, (0.9 * kc - 1e-4 - 2 * reach_sd) * (1 - REACH_MARGIN), rel_tol=1e-12)
    assert reachable_kappa(_estimate(1.4, 0.0), kc, KMAX, -1.0) == KMAX * (1 - REACH_MARGIN)  # never beyond kappa_max
    assert reachable_kappa(_estimate(0.9, 0.0, sd_g=0.1), kc, KMAX, -1.0) is None  # too uncertain: the plan's bound
    assert reachable_kappa(None, kc, KMAX, -1.0) is None


def test_the_clip_tightens_only_for_tissue_the_design_clip_does_not_cover():
    u = PROBE.gain_uncertainty
    assert covering_gain_uncertainty(_estimate(1.1, 1e-4), KMAX, u) is None
    assert covering_gain_uncertainty(_estimate(1.3, 0.0, sd_g=0.2), KMAX, u) is None  # too uncertain
    est = _estimate(1.3, -2e-4)
    u2 = covering_gain_uncertainty(est, KMAX, u)
    assert u2 > u
    clip = offset_clip(tightened(ACT, u2))
    worst = (1.3 + 2 * 0.01) * K * clip + 2e-4 + 2 * 2e-5  # the estimate's upper bounds at the tightened clip
    assert worst <= KMAX * (1 + 1e-12)


@settings(max_examples=200, deadline=None)
@given(asked=st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)),
       offset=st.floats(-12.0, 12.0), in_flight=st.lists(st.floats(-2.0, 2.0), max_size=4),
       rate=st.floats(-5.0, 5.0))
def test_whatever_the_fit_asks_the_governors_clip_is_never_looser_than_the_design(asked, offset, in_flight, rate):
    """The curvature guarantee of the design range survives any gain uncertainty a tissue fit
    could ask for (None, NaN, negative, infinite): the tightened clip is within the design's, and
    a governed command starting inside it ends inside it."""
    act = tightened(ACT, asked)
    assert act.kappa_command_max <= ACT.kappa_command_max
    assert offset_clip(act) <= offset_clip(ACT)
    ahead = offset + DEFAULT_PERIOD_S * sum(in_flight)
    if abs(ahead) <= offset_clip(act) - DEFAULT_PERIOD_S * ACT.offset_rate_max:  # the ball is reachable
        u = governed_rate(rate, offset, in_flight, DEFAULT_PERIOD_S, act)
        assert abs(ahead + DEFAULT_PERIOD_S * u) <= offset_clip(act) * (1 + 1e-12)


def test_tissue_stiffer_than_the_design_range_no_longer_bends_the_probe_past_kappa_max():
    """Tissue 35 % stiffer than nominal with -2e-4 /mm, a noisy tracker (1 mm, 2 deg), a 0.2 s
    delay and omega 0.1, following a 3 mm shift: with the design's clip the probe bends past
    kappa_max, with the clip tightened from the fit it does not. (The fit needs 20 mm of
    insertion and a settled estimate: a violation before that, as with seeds 0 and 2 of this
    case, it cannot prevent; outside the design range the fit only helps.)"""
    dist = Disturbances(gain_error=0.35, kappa_disturbance=-2e-4, noise_mm=1.0, noise_deg=2.0, delay_s=0.2, seed=1)
    log_off, m_off = simulate_run(dist, (2.1, -2.1), 5.0, tissue_estimate=False, omega=0.1)
    log_on, m_on = simulate_run(dist, (2.1, -2.1), 5.0, omega=0.1)
    assert np.abs(log_off.kappa).max() > KMAX
    assert np.abs(log_on.kappa).max() <= KMAX and m_on["bound_violations"] == 0 and m_on["passed"]
    tightened_to = [r["gain_uncertainty"] for r in log_on.replans if r["gain_uncertainty"] is not None]
    assert tightened_to and min(tightened_to) > PROBE.gain_uncertainty
    assert np.abs(log_on.offset).max() < 0.95 * offset_clip(ACT)  # the clip the fit asked for, not the design's


def test_in_tissue_30_percent_softer_replans_are_bounded_by_the_reach_and_the_target_is_reached():
    dist = Disturbances(gain_error=-0.3, kappa_disturbance=1e-4, noise_mm=0.5, noise_deg=1.0, delay_s=0.1, seed=9)
    log, m = simulate_run(dist, (0.5, 0.5), 5.0)
    bounds = [r["kappa_bound"] for r in log.replans if r["kappa_bound"] is not None]
    assert bounds and max(bounds) < 0.7 * ACT.kappa_command_max  # below what the plan assumed (0.0065)
    assert m["passed"] and m["final_position_error_mm"] <= 1.0


# --- the end of an insertion under tracker noise (controllers.systems.PROGRESS_GAIN) -------------

def test_with_tracker_noise_the_insertion_ends_at_the_paths_end_not_at_the_first_noisy_sample_past_it():
    """Ending at the first sample whose projection passed the end stopped noisy insertions 0.5-1 mm
    short (the tracker's 0.5 mm noise along the path); the filtered progress ends them within 0.2 mm."""
    ws, _, chosen = planned()
    ref = PathReference(chosen.path)
    short = []
    for seed in range(3):
        dist = Disturbances(noise_mm=0.5, noise_deg=1.0, seed=seed)
        log, m = simulate_run(dist)
        assert m["reached_target"]
        e = ref.errors(float(log.x[-1]), float(log.y[-1]), float(log.theta[-1]), chosen.path.length - 1.0)
        short.append(chosen.path.length - e.s)
    assert max(abs(v) for v in short) <= 0.2, short

"""The 3-D closed loop (issue 12) on a genuinely 3-D path (both curvatures vary, torsion
present): nominal tracking within 0.1 mm, within 2 mm under disturbances with feedback, the
curvature-vector bound |kappa| <= kappa_max and the offset clip in every logged sample whatever
the tissue in the design range, a kinematically consistent log, reproducible runs; the 3-D laws
and the vector governor on their own."""

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings, strategies as st

import controllers.systems
from controllers.governor import governed_rate, governed_rates, latency_periods, offset_clip, predicted_offsets
from controllers.laws import ChainedForm, LawState
from controllers.laws3d import LAWS3D, ChainedForm3D, LawState3D, clip_norm
from controllers.reference import FrenetError
from controllers.reference3d import PathReference3D, RMFError
from controllers.so3 import (exp_so3, log_so3, matrix_to_quat, quat_exp, quat_multiply, quat_to_matrix,
                             quats_to_matrices, rmf_rate, rmf_step)
from planner import load_probe
from planner.bundled import DEFAULT_PROBE
from planner.errors import InputError
from sting_sim.diagram import Disturbances3D
from sting_sim.run import DEFAULT_PERIOD_S, RunConfig, actuator_model
from sting_sim.run3d import simulate3d
from sting_sim.scoring import score3d
from tests.rmf_paths import TWISTED, rmf_reference, rmf_samples

PROBE = load_probe(DEFAULT_PROBE)
ACT = actuator_model(PROBE, PROBE.speed_mm_s)
U = PROBE.gain_uncertainty
H = DEFAULT_PERIOD_S
FLOAT_SLACK = 1e-12
REF = rmf_reference(**TWISTED)
# A tight 3-D path beyond the tracking margin: its plan alone asks for |kappa| up to 0.0069 /mm, so
# feedback against a stiff tissue, noise and delay drives the governor to the clip.
TIGHT = rmf_reference((0.0045, 2.4e-4, -6e-6), (0.0035, -3.0e-4, 6e-6), 40.0, p0=(10.0, 10.0, 10.0))
DISTURBED = Disturbances3D(gain_error=-0.2, kappa_disturbance=(3e-4, -2e-4), noise_mm=0.5, noise_deg=1.0,
                           delay_s=0.2, initial_error=(0.5, -0.5, 0.3, 0.02, -0.02, 0.05), seed=3)


def run(reference, controller, dist, omega=None, speed=2.0):
    log = simulate3d(reference, PROBE, RunConfig(controller=controller, omega=omega, speed=speed), dist)
    end_p, end_R = reference.p[-1], reference.R[-1]
    return log, score3d(log, reference, PROBE, end_p, end_R[:, 0], speed)


def assert_within_the_clip(log, metrics):
    clip = ACT.kappa_command_max / ACT.k_offset
    assert log.kappa_norm.max() <= PROBE.kappa_max_per_mm * (1 + FLOAT_SLACK)
    assert log.offset_norm.max() <= clip * (1 + FLOAT_SLACK)
    assert metrics["kappa_violations"] == 0 and metrics["offset_rate_violations"] == 0


# --- the test path is genuinely 3-D ----------------------------------------------------------

def test_the_reference_path_twists_out_of_every_plane():
    k1, k2 = REF.kappa.T
    torsion = (k1 * REF.dkappa[:, 1] - k2 * REF.dkappa[:, 0]) / np.maximum(k1**2 + k2**2, 1e-12)
    assert np.abs(k2).max() > 3e-3 and np.abs(torsion).max() > 0.02
    _, _, vt = np.linalg.svd(REF.p - REF.p.mean(axis=0))
    assert np.abs((REF.p - REF.p.mean(axis=0)) @ vt[2]).max() > 0.4  # 4x the nominal tolerance out of plane


def test_the_reference_projects_a_displaced_point_to_its_lateral_errors():
    rng = np.random.default_rng(0)
    for s in rng.uniform(1.0, 79.0, 20):
        i = int(round(s / 0.5))
        e = rng.uniform(-1.5, 1.5, 2)
        x = REF.p[i] + e[0] * REF.R[i][:, 1] + e[1] * REF.R[i][:, 2]
        err = REF.errors(x, REF.R[i], s + rng.uniform(-3, 3))
        assert err.s == pytest.approx(REF.s[i], abs=1e-6)
        assert np.allclose(err.e, e, atol=1e-6) and np.allclose(err.Q, np.eye(3), atol=1e-6)
        assert REF.lateral_errors(x[None])[0] == pytest.approx(np.hypot(*e), abs=1e-5)
    # between samples, against the ODE sampled finely
    s, p, R, *_ = rmf_samples(**TWISTED, ds_mm=0.05)
    for j in (13, 371, 777):
        assert np.linalg.norm(REF.local(*REF.locate(p[j], s[j]))[0] - p[j]) < 1e-6


def test_bad_path_samples_are_one_line_errors():
    s, p, R, k1, k2 = rmf_samples(**TWISTED)
    with pytest.raises(InputError, match="at most 0.5 mm"):
        PathReference3D(s * 2, p, R, k1, k2)
    with pytest.raises(InputError, match="rotations"):
        PathReference3D(s, p, R * 1.01, k1, k2)
    with pytest.raises(InputError, match="rotations"):
        PathReference3D(s, p, R * [1.0, 1.0, -1.0], k1, k2)  # a left-handed frame
    with pytest.raises(InputError, match="needs s"):
        PathReference3D(s, p[:, :2], R, k1, k2)


@settings(max_examples=200, deadline=None)
@given(w=st.tuples(*[st.floats(-3, 3)] * 3), v=st.tuples(*[st.floats(-3, 3)] * 3))
def test_rotations_round_trip(w, v):
    R = exp_so3(w)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-12)
    assert np.allclose(quat_to_matrix(quat_exp(w)), R, atol=1e-12)
    assert np.allclose(quats_to_matrices(np.array([matrix_to_quat(R)]))[0], R, atol=1e-12)
    assert np.allclose(quat_to_matrix(quat_multiply(quat_exp(w), quat_exp(v))), R @ exp_so3(v), atol=1e-12)
    assert np.allclose(rmf_step(w[0] * 1e-3, w[1] * 1e-3), exp_so3(np.array(rmf_rate(w[0], w[1])) * 1e-3), atol=1e-15)
    if np.linalg.norm(w) < 3.1:
        assert np.allclose(log_so3(R), w, atol=1e-8)


# --- the vector governor -------------------------------------------------------------------

def scalar_governor(rate, offset, in_flight):
    """The governor of issue 8 as it was written for one offset."""
    ahead = offset
    for r in in_flight:
        ahead += r * H
    clip, rmax = offset_clip(ACT), ACT.offset_rate_max
    hi = min(max((clip - ahead) / H, -rmax), rmax)
    lo = min(max((-clip - ahead) / H, -rmax), rmax)
    return min(max(rate, lo), hi)


@settings(max_examples=300, deadline=None)
@given(rate=st.floats(-9, 9), offset=st.floats(-11, 11), in_flight=st.lists(st.floats(-2, 2), max_size=6))
def test_the_vector_governor_for_one_offset_is_the_scalar_governor(rate, offset, in_flight):
    assert governed_rate(rate, offset, in_flight, H, ACT) == scalar_governor(rate, offset, in_flight)


@settings(max_examples=400, deadline=None)
@given(rates=st.tuples(st.floats(-9, 9), st.floats(-9, 9)), radius=st.floats(0, 1), angle=st.floats(0, 2 * math.pi),
       in_flight=st.lists(st.tuples(st.floats(-2, 2), st.floats(-2, 2)), max_size=6))
def test_the_vector_governor_keeps_the_offset_vector_in_the_ball(rates, radius, angle, in_flight):
    """From any offset vector whose predicted value is in the ball (the governor's invariant),
    the governed rates stay in the rate box and end the period in the ball; rates that already
    do are not changed."""
    clip = offset_clip(ACT)
    offsets = (radius * clip * math.cos(angle), radius * clip * math.sin(angle))
    ahead = np.array(predicted_offsets(offsets, in_flight, H))
    assume(np.hypot(*ahead) <= clip)
    out = governed_rates(rates, offsets, in_flight, H, ACT)
    assert max(map(abs, out)) <= ACT.offset_rate_max
    assert np.hypot(*(ahead + np.multiply(out, H))) <= clip * (1 + FLOAT_SLACK)
    wanted = [min(max(r, -2.0), 2.0) for r in rates]
    if np.hypot(*(ahead + np.multiply(wanted, H))) <= clip:  # on the sphere the governor's norm may
        assert np.allclose(out, wanted, rtol=0.0, atol=1e-12)  # round the other way: 1e-15 mm/s


@pytest.mark.parametrize("start", [(9.0, 4.0), (-6.5, -6.5), (0.0, 9.9)])
@pytest.mark.parametrize("latency", [0, 1, 5])
def test_from_beyond_the_clip_the_offset_vector_is_driven_inward_and_stays(start, latency):
    clip = offset_clip(ACT)
    offsets, in_flight = np.array(start), [(0.0, 0.0)] * latency
    trace = [np.hypot(*offsets)]
    outward = 9.0 * offsets / np.hypot(*offsets)
    for _ in range(200):
        u = governed_rates(tuple(outward + [3.0, -3.0]), tuple(offsets), in_flight if latency else [], H, ACT)
        in_flight.append(tuple(u))
        offsets = offsets + np.multiply(in_flight.pop(0), H)
        trace.append(np.hypot(*offsets))
    trace = np.array(trace)
    back = int(np.argmax(trace <= clip))
    assert back > 0 and trace[back:].max() <= clip * (1 + FLOAT_SLACK)
    assert np.all(np.diff(trace[latency:back + 1]) < 0)


# --- the 3-D laws --------------------------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(e_y=st.floats(-3, 3), e_theta=st.floats(-0.6, 0.6), kr=st.floats(-0.01, 0.01), dkr=st.floats(-1e-3, 1e-3),
       integral=st.floats(-50, 50))
def test_in_a_plane_the_3d_chained_form_is_the_2d_one(e_y, e_theta, kr, dkr, integral):
    law2, law3 = ChainedForm(0.1), ChainedForm3D(0.1)
    k2d = law2.curvature(FrenetError(5.0, e_y, e_theta, kr, dkr), LawState(5.0, integral), 0.0, ACT)
    Q = exp_so3([0.0, 0.0, e_theta])  # the tip turned by e_theta about N2, in the (T, N1) plane
    err = RMFError(5.0, np.array([e_y, 0.0]), Q, np.array([kr, 0.0]), np.array([dkr, 0.0]))
    k3d = law3.curvature(err, LawState3D(5.0, np.array([integral, 0.0])), 0.0, ACT)
    assert k3d[0] == pytest.approx(k2d, rel=1e-9, abs=1e-15) and abs(k3d[1]) < 1e-15


def tip_motion(x, R, kappa, sigma):
    """Exact motion of a tip with constant body curvature kappa over arc length sigma."""
    w = np.array(rmf_rate(*kappa))
    k = np.linalg.norm(kappa)
    T, K = R[:, 0], R @ np.array([0.0, *kappa])
    dx = T * np.sin(k * sigma) / k + K * (1 - np.cos(k * sigma)) / k**2
    return x + dx, R @ exp_so3(w * sigma)


@pytest.mark.parametrize("case", range(6))
def test_the_3d_chained_form_makes_each_lateral_error_a_double_integrator_at_any_curvature(case):
    """d2 e_i / ds2 = w_i (the pole-placement input) exactly, with large errors, a rolled tip and
    the path's own curvature: measured by central differences along the closed-loop motion."""
    rng = np.random.default_rng(case)
    law, g = ChainedForm3D(0.2), ChainedForm(0.2).gains()
    s0 = rng.uniform(10, 70)
    i = int(round(s0 / 0.5))
    e = rng.uniform(-3, 3, 2)
    x = REF.p[i] + e[0] * REF.R[i][:, 1] + e[1] * REF.R[i][:, 2]
    R_tip = REF.R[i] @ exp_so3(rng.uniform(-0.4, 0.4, 3))
    err = REF.errors(x, R_tip, s0)
    kappa = law.curvature(err, LawState3D(err.s, np.zeros(2)), 0.0, ACT)

    def z(sigma):
        xs, Rs = tip_motion(x, R_tip, kappa, sigma)
        er = REF.errors(xs, Rs, s0)
        c, a = er.Q[0, 0], er.Q[1:, 0]
        return er.s, er.e, (1 - er.kappa_ref @ er.e) * a / c

    d = 0.02
    (sm, em, zm), (s_, _, z_), (sp, ep, zp) = z(-d), z(0.0), z(d)
    dz3 = ((zp - z_) / (sp - s_) * (s_ - sm) + (z_ - zm) / (s_ - sm) * (sp - s_)) / (sp - sm)
    wanted = clip_norm(-g["k2"] * err.e / g["k3"], math.tan(law.heading_cap_rad))  # the z3 steered to
    w = -g["k3"] * (z_ - wanted)
    assert np.allclose((ep - em) / (sp - sm), z_, atol=1e-6)  # dz2/ds = z3
    assert np.allclose(dz3, w, rtol=2e-3, atol=2e-7), (dz3, w)


# --- the closed loop ------------------------------------------------------------------------

@pytest.mark.parametrize("controller", ["chained", "pi"])
def test_nominal_tracking_of_a_3d_path_is_within_a_tenth_of_a_millimetre(controller):
    log, m = run(REF, controller, Disturbances3D(), speed=1.0)
    assert m["reached_target"] and m["max_tracking_error_mm"] <= 0.1 and m["final_position_error_mm"] <= 0.1
    assert m["bound_violations"] == 0 and m["passed"]


@pytest.mark.parametrize("controller", ["chained", "pi"])
def test_with_feedback_disturbed_tracking_stays_within_two_millimetres(controller):
    log, m = run(REF, controller, DISTURBED)
    ff, m_ff = run(REF, "feedforward", DISTURBED)
    assert m["reached_target"] and m["max_tracking_error_mm"] <= 2.0 and m["final_position_error_mm"] <= 1.0
    assert m_ff["final_position_error_mm"] > 2.0  # the disturbances matter: open loop misses


def test_the_log_is_kinematically_consistent():
    log, _ = run(REF, "chained", DISTURBED, speed=2.0)
    v, dt = 2.0, np.diff(log.t)
    R = quats_to_matrices(log.quaternion)
    assert np.abs(np.linalg.norm(log.quaternion, axis=1) - 1).max() < 1e-12
    T_mid = (R[:-1, :, 0] + R[1:, :, 0]) / 2
    assert np.abs(np.diff(log.p, axis=0) - v * dt[:, None] * T_mid).max() < 1e-7
    kappa = np.column_stack([log.kappa1, log.kappa2])
    for j in range(len(dt)):
        # Within a period kappa is linear in t, so the frame's step is, to third order (Magnus),
        # exp(hat(W_mid + W0 x W1 / 12)): the mean body rate, plus an axial twist of ~1e-10 rad
        # that is the finite step's (the rate itself has no axial component); RK3 errs by ~1e-13
        W0, W1 = (v * dt[j] * np.array(rmf_rate(*kappa[k])) for k in (j, j + 1))
        step = log_so3(R[j].T @ R[j + 1])
        expected = (W0 + W1) / 2 + np.cross(W0, W1) / 12
        assert np.allclose(step, expected, rtol=0, atol=2e-12) and abs(step[0] - expected[0]) < 1e-15
    for offset, rate in ((log.offset1, log.offset_rate1), (log.offset2, log.offset_rate2)):
        assert np.abs(np.diff(offset) - rate[:-1] * dt).max() <= 1e-9
    gain = PROBE.k_offset_per_mm2 * (1 + DISTURBED.gain_error)
    assert np.allclose(log.kappa1, gain * log.offset1 + 3e-4, atol=1e-15)
    assert np.allclose(log.kappa2, gain * log.offset2 - 2e-4, atol=1e-15)


def test_the_same_seed_gives_the_same_run_and_another_seed_another():
    a, _ = run(TIGHT, "chained", DISTURBED)
    b, _ = run(TIGHT, "chained", DISTURBED)
    c, _ = run(TIGHT, "chained", Disturbances3D(**{**DISTURBED.__dict__, "seed": 4}))
    assert json.dumps(a.as_dict()) == json.dumps(b.as_dict())
    assert not np.array_equal(a.p, c.p)


def test_a_plan_starting_beyond_the_guaranteed_curvature_is_refused():
    ref = rmf_reference((0.007,), (0.005,), 20.0)
    with pytest.raises(InputError, match=r"start curvature \|kappa\| 0\.00860 /mm is beyond 0\.00833 /mm"):
        simulate3d(ref, PROBE)


@pytest.mark.parametrize("delay_s, noise", [(0.0, 0.0), (0.2, 0.0), (0.5, 1.0)])
def test_the_governors_prediction_is_the_realised_offset_vector_and_it_holds_the_clip(monkeypatch, delay_s, noise):
    predictions, bound = [], []

    def spy(rates, offsets, in_flight, period_s, act):
        predictions.append(predicted_offsets(offsets, in_flight, period_s))
        governed = governed_rates(rates, offsets, in_flight, period_s, act)
        bound.append(governed != [min(max(r, -act.offset_rate_max), act.offset_rate_max) for r in rates])
        return governed

    monkeypatch.setattr(controllers.systems, "governed_rates", spy)
    dist = Disturbances3D(gain_error=-U, noise_mm=noise, noise_deg=2 * noise, delay_s=delay_s,
                          initial_error=(0.3, -0.3, 0.2, 0.05, 0.06, -0.06), seed=5)  # headings that reach the clip
    log, m = run(TIGHT, "chained", dist, omega=0.3)
    lag = latency_periods(round(delay_s / H))
    n = len(log.t) - lag
    realised = np.column_stack([log.offset1, log.offset2])[lag:]
    assert np.abs(np.array(predictions[:n]) - realised).max() <= 1e-9
    assert any(bound) and log.offset_norm.max() >= 0.999 * offset_clip(ACT)  # the governor was at work
    assert_within_the_clip(log, m)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(controller=st.sampled_from(sorted(LAWS3D)), gain=st.floats(-U, U), noise_mm=st.floats(0.0, 2.0),
       noise_deg=st.floats(0.0, 4.0), delay_s=st.floats(0.0, 0.5), omega=st.floats(0.01, 0.3),
       speed=st.floats(1.0, 3.0), roll=st.floats(-0.3, 0.3), seed=st.integers(0, 2**31 - 1))
def test_no_tissue_in_the_design_range_bends_the_3d_probe_past_kappa_max(controller, gain, noise_mm, noise_deg,
                                                                         delay_s, omega, speed, roll, seed):
    dist = Disturbances3D(gain_error=gain, noise_mm=noise_mm, noise_deg=noise_deg, delay_s=delay_s,
                          initial_error=(0.5, 0.5, -0.5, roll, 0.03, -0.03), seed=seed)
    log, m = run(TIGHT, controller, dist, omega=omega, speed=speed)
    assert_within_the_clip(log, m)

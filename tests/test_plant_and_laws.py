"""The probe-tip plant and each control law on their own (no closed loop)."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from controllers.laws import (HEADING_CAP_RAD, INTEGRAL_BAND_MM, ActuatorModel, ChainedForm, Feedforward, FrenetPI,
                              LawState, offset_rate_command)
from controllers.reference import FrenetError, PathReference
from planner.curvature_path import CurvaturePath
from sting_sim.plant import ProbeTip, TipParams

PARAMS = TipParams(speed=1.0, k_offset=0.001, offset_max=10.0, offset_rate_max=2.0)
ACT = ActuatorModel(k_offset=0.001, offset_max=10.0, offset_rate_max=2.0, speed=1.0, kappa_max=0.01,
                    gain_uncertainty=0.2)


def test_derivatives_are_the_unicycle_with_curvature_from_the_offset():
    plant = ProbeTip(TipParams(speed=2.0, k_offset=0.001, offset_max=10.0, offset_rate_max=2.0,
                               gain_error=0.1, kappa_disturbance=0.0002))
    ctx = plant.CreateDefaultContext()
    plant.set_state(ctx, 10.0, 20.0, 0.3, 4.0)
    plant.get_input_port(0).FixValue(ctx, [0.7])
    d = plant.EvalTimeDerivatives(ctx).CopyToVector()
    kappa = 0.001 * 1.1 * 4.0 + 0.0002
    assert np.allclose(d, [2 * np.cos(0.3), 2 * np.sin(0.3), 2 * kappa, 0.7], rtol=1e-15)
    assert plant.GetOutputPort("curvature").Eval(ctx)[0] == pytest.approx(kappa)


@pytest.mark.parametrize("command, applied", [(5.0, 2.0), (-3.0, -2.0), (1.5, 1.5)])
def test_offset_rate_saturates_at_its_limit(command, applied):
    plant = ProbeTip(PARAMS)
    ctx = plant.CreateDefaultContext()
    plant.get_input_port(0).FixValue(ctx, [command])
    assert plant.GetOutputPort("offset_rate").Eval(ctx)[0] == applied


def test_the_dynamics_hold_the_offset_at_its_bound():
    plant = ProbeTip(PARAMS)
    sim = Simulator(plant)
    ctx = sim.get_mutable_context()
    plant.set_state(ctx, 0.0, 0.0, 0.0, 9.0)
    plant.get_input_port(0).FixValue(ctx, [2.0])
    peak = 0.0
    for t in np.linspace(0.05, 3.0, 60):  # 9 mm + 2 mm/s for 3 s would be 15 mm
        sim.AdvanceTo(t)
        peak = max(peak, ctx.get_continuous_state_vector()[3])
    assert peak <= 10.0
    assert ctx.get_continuous_state_vector()[3] == pytest.approx(10.0, abs=1e-9)
    assert abs(plant.GetOutputPort("offset_rate").Eval(ctx)[0]) <= 1e-7
    assert plant.GetOutputPort("curvature").Eval(ctx)[0] <= 0.01 + 1e-12


def err(e_y=0.0, e_theta=0.0, kappa_ref=0.005, dkappa=0.0):
    return FrenetError(s=10.0, e_y=e_y, e_theta=e_theta, kappa_ref=kappa_ref, dkappa_ref=dkappa)


@pytest.mark.parametrize("law", [Feedforward(), FrenetPI(), ChainedForm()])
def test_on_the_path_every_law_commands_the_planned_curvature(law):
    assert law.curvature(err(), LawState(), 0.05, ACT) == pytest.approx(0.005, abs=1e-15)


@pytest.mark.parametrize("law", [FrenetPI(), ChainedForm()])
def test_feedback_steers_back_towards_the_path(law):
    left = law.curvature(err(e_y=0.5), LawState(), 0.05, ACT)  # left of the path: turn right
    nose_left = law.curvature(err(e_theta=0.02), LawState(), 0.05, ACT)
    assert left < 0.005 and nose_left < 0.005
    assert law.curvature(err(e_y=-0.5), LawState(), 0.05, ACT) > 0.005


def test_chained_form_matches_the_linear_law_for_small_errors():
    a = ChainedForm(omega=0.05).curvature(err(e_y=1e-3, e_theta=1e-4, kappa_ref=0.0), LawState(), 0.05, ACT)
    b = FrenetPI(omega=0.05).curvature(err(e_y=1e-3, e_theta=1e-4, kappa_ref=0.0), LawState(), 0.05, ACT)
    assert a == pytest.approx(b, rel=1e-6)


def test_integral_stops_while_the_command_is_clipped():
    state = LawState(integral=0.0)
    kappa = FrenetPI().curvature(err(e_y=-50.0), state, 0.05, ACT)  # far off: saturated
    assert abs(kappa) > ACT.kappa_command_max and state.integral == 0.0
    FrenetPI().curvature(err(e_y=-0.01, kappa_ref=0.0), state, 0.05, ACT)
    assert state.integral == pytest.approx(-0.01 * 0.05)


@pytest.mark.parametrize("law", [FrenetPI(), ChainedForm()])
def test_a_registration_sized_error_is_integrated_no_faster_than_the_band(law):
    state = LawState(integral=0.0)
    kappa = law.curvature(err(e_y=-1.0, kappa_ref=0.0), state, 0.05, ACT)  # 1 mm off, within the clip
    assert abs(kappa) < ACT.kappa_command_max and INTEGRAL_BAND_MM <= 0.1
    assert state.integral == pytest.approx(-INTEGRAL_BAND_MM * 0.05)
    law.curvature(err(e_y=0.5 * INTEGRAL_BAND_MM, kappa_ref=0.0), state, 0.05, ACT)  # within the band: all of it
    assert state.integral == pytest.approx(-0.5 * INTEGRAL_BAND_MM * 0.05)


@pytest.mark.parametrize("law", [FrenetPI(), ChainedForm()])
def test_a_large_lateral_error_is_closed_at_no_more_than_the_heading_cap(law):
    at_cap = law.curvature(err(e_y=-1.0, e_theta=HEADING_CAP_RAD, kappa_ref=0.0), LawState(), 0.05, ACT)
    assert at_cap == pytest.approx(0.0, abs=1e-15)  # already heading back at the cap: no more turning
    below = law.curvature(err(e_y=-1.0, e_theta=0.5 * HEADING_CAP_RAD, kappa_ref=0.0), LawState(), 0.05, ACT)
    beyond = law.curvature(err(e_y=-1.0, e_theta=1.5 * HEADING_CAP_RAD, kappa_ref=0.0), LawState(), 0.05, ACT)
    assert below > 0.0 > beyond and HEADING_CAP_RAD <= math.radians(2.0)


def test_offset_rate_command_respects_both_limits():
    assert ACT.kappa_command_max == pytest.approx(0.01 / 1.2)
    rate = offset_rate_command(1.0, 0.0, 0.0, ACT)  # absurd curvature request
    assert rate == ACT.offset_rate_max
    settled = offset_rate_command(0.02, 0.0, ACT.kappa_command_max / ACT.k_offset, ACT)
    assert settled == pytest.approx(0.0, abs=1e-12)  # already at the clipped offset: stay


def test_projection_finds_progress_and_signed_lateral_error():
    path = CurvaturePath((0.0, 0.0, 0.0), np.array([0.0]), 100.0)  # straight along +x
    ref = PathReference(path)
    e = ref.errors(37.3, 0.8, 0.1, s_hint=35.0)
    assert e.s == pytest.approx(37.3, abs=1e-9) and e.e_y == pytest.approx(0.8) and e.e_theta == pytest.approx(0.1)
    assert ref.errors(60.0, -1.0, 0.0, s_hint=58.0).e_y == pytest.approx(-1.0)


def test_lateral_error_is_the_normal_offset_even_past_the_ends():
    path = CurvaturePath((0.0, 0.0, 0.3), np.array([0.002, -1e-5]), 100.0)
    ref = PathReference(path)
    smp = path.sample(0.5)
    offset = np.random.default_rng(0).normal(0.0, 0.7, len(smp.s))
    x, y = smp.x - np.sin(smp.theta) * offset, smp.y + np.cos(smp.theta) * offset
    assert np.allclose(ref.lateral_errors(x, y), np.abs(offset), atol=1e-6)
    end = path.sample(100.0)
    beyond_x = end.x[-1] + 0.05 * np.cos(end.theta[-1]) - 0.2 * np.sin(end.theta[-1])
    beyond_y = end.y[-1] + 0.05 * np.sin(end.theta[-1]) + 0.2 * np.cos(end.theta[-1])
    # the last 0.05 mm segment's chord stands in for the end tangent: kappa h / 2 of angle, 1e-6 mm here
    assert ref.lateral_errors(np.array([beyond_x]), np.array([beyond_y]))[0] == pytest.approx(0.2, abs=1e-5)

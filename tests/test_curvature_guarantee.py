"""The execution curvature bound by construction (issue 8): with |gain error| <= gain_uncertainty
and no additive curvature disturbance, no logged sample has |kappa| > kappa_max nor |offset|
beyond the clip kappa_max / ((1 + u) k_offset), for every controller, bandwidth, noise, delay and
insertion speed; the governor's prediction of the offset is exact; the logged offset rate is the
rate applied from each sample on."""

from functools import lru_cache

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import DiscreteTimeDelay, LogVectorOutput

import controllers.systems
from controllers.governor import governed_rate, latency_periods, offset_clip, predicted_offset
from controllers.laws import LAWS
from controllers.reference import PathReference
from planner import Workspace, load_probe, plan
from planner.bundled import DEFAULT_PROBE
from planner.curvature_path import CurvaturePath
from planner.errors import InputError
from sting_sim.diagram import Disturbances
from sting_sim.run import DEFAULT_PERIOD_S, RunConfig, actuator_model, simulate
from sting_sim.scoring import score

PROBE = load_probe(DEFAULT_PROBE)
ACT = actuator_model(PROBE, PROBE.speed_mm_s)
U = PROBE.gain_uncertainty
H = DEFAULT_PERIOD_S
FLOAT_SLACK = 1e-12  # relative: the most a logged sample may pass a bound by rounding


@lru_cache(maxsize=2)
def planned(name: str):
    """(path, reference, grid, field, query, theta_T) of a bundled scenario's selected plan."""
    ws = Workspace.from_scenario(name)
    query = ws.query()
    chosen = plan(query, ws).selected_candidate
    return chosen.path, PathReference(chosen.path), ws.riskmap.grid, ws.field, query, chosen.theta_T


def run(name, controller, dist, omega=None, speed=None):
    path, ref, grid, field_, query, theta_T = planned(name)
    speed = speed or PROBE.speed_mm_s
    log = simulate(path, PROBE, grid, RunConfig(controller=controller, omega=omega, speed=speed), dist, ref)
    return log, score(log, ref, field_, PROBE, query.target[:2], theta_T, speed)


def assert_within_the_clip(log, metrics):
    clip = ACT.kappa_command_max / ACT.k_offset
    assert np.abs(log.kappa).max() <= PROBE.kappa_max_per_mm * (1 + FLOAT_SLACK)
    assert np.abs(log.offset).max() <= clip * (1 + FLOAT_SLACK)
    assert metrics["kappa_violations"] == 0 and metrics["offset_rate_violations"] == 0


# --- Drake's timing, found empirically ------------------------------------------------------

class _Counter(LeafSystem):
    """Issues command k + 1 at t_k (periodic discrete update), held until the next sample."""

    def __init__(self):
        super().__init__()
        self._k = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(H, 0.0, self._issue)
        self.DeclareVectorOutputPort("command", 1, self._out, prerequisites_of_calc={self.xd_ticket()})

    def _issue(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._k).SetAtIndex(0, round(context.get_time() / H) + 1)

    def _out(self, context, output: BasicVector):
        output.SetAtIndex(0, context.get_discrete_state(self._k).get_value()[0])


class _Integrator(LeafSystem):
    """d offset/dt = command: a plant whose offset records which command it saw when."""

    def __init__(self):
        super().__init__()
        self.DeclareContinuousState(1)
        self._u = self.DeclareVectorInputPort("command", 1)
        self.DeclareVectorOutputPort("offset", 1, lambda c, o: o.SetAtIndex(0, c.get_continuous_state_vector()[0]),
                                     prerequisites_of_calc={self.xc_ticket()})

    def DoCalcTimeDerivatives(self, context, derivatives):
        derivatives.get_mutable_vector().SetAtIndex(0, self._u.Eval(context)[0])


@pytest.mark.parametrize("steps", [0, 1, 2, 4])
def test_drake_applies_a_command_through_a_delay_line_one_period_later_than_its_length(steps):
    builder = DiagramBuilder()
    source, plant = builder.AddSystem(_Counter()), builder.AddSystem(_Integrator())
    port = source.get_output_port()
    if steps:
        delay = builder.AddSystem(DiscreteTimeDelay(H, steps, 1))
        builder.Connect(port, delay.get_input_port())
        port = delay.get_output_port()
    builder.Connect(port, plant.get_input_port())
    logger = LogVectorOutput(plant.get_output_port(), builder, H)
    simulator = Simulator(builder.Build())
    simulator.get_mutable_integrator().set_maximum_step_size(H)
    simulator.get_mutable_integrator().set_fixed_step_mode(True)
    simulator.AdvanceTo(20 * H)
    applied = np.diff(logger.FindLog(simulator.get_context()).data()[0]) / H  # over [t_k, t_k+1)
    lag = latency_periods(steps)
    issued_at = np.arange(len(applied)) - lag  # the command issued at t_j is j + 1; none before t_0
    assert np.allclose(applied, np.where(issued_at >= 0, issued_at + 1, 0.0), atol=1e-12)
    assert lag == (0 if steps == 0 else steps + 1)


# --- the governor on its own ----------------------------------------------------------------

def test_inside_the_clip_with_room_to_spare_the_governor_changes_nothing():
    assert governed_rate(1.3, 2.0, [0.5, -0.2], H, ACT) == 1.3
    assert governed_rate(5.0, 2.0, [], H, ACT) == ACT.offset_rate_max


def test_the_governor_stops_at_the_clip_counting_the_commands_in_flight():
    clip = offset_clip(ACT)
    in_flight = [2.0] * 5
    start = clip - 0.45  # 0.5 mm will already be travelled by the in-flight commands
    rate = governed_rate(2.0, start, in_flight, H, ACT)
    assert predicted_offset(start, in_flight, H) + rate * H == pytest.approx(clip, abs=1e-12)
    assert rate == pytest.approx(-1.0)


@pytest.mark.parametrize("latency", [0, 1, 5, 11])
@pytest.mark.parametrize("start", [9.9, -9.6, 8.3])
def test_from_beyond_the_clip_the_offset_is_driven_inward_and_stays(latency, start):
    """A plain discrete loop: a law that always asks for the full outward rate."""
    clip = offset_clip(ACT)
    offset, in_flight = start, [0.0] * latency
    trace = [offset]
    for _ in range(200):
        u = governed_rate(np.sign(start) * 9.0, offset, in_flight, H, ACT)
        in_flight.append(u)
        offset += in_flight.pop(0) * H
        trace.append(offset)
    trace = np.abs(trace)
    back = int(np.argmax(trace <= clip))
    assert trace[back:].max() <= clip * (1 + FLOAT_SLACK)
    assert np.all(np.diff(trace[latency:back + 1]) < 0)  # once the in-flight commands are through
    assert trace[-1] == pytest.approx(clip, abs=1e-9)


def test_a_plan_starting_beyond_the_guaranteed_curvature_is_refused():
    _, _, grid, *_ = planned("default")
    path = CurvaturePath((60.0, 60.0, 0.8), np.array([0.009]), 40.0)
    with pytest.raises(InputError, match=r"start curvature 0\.00900 /mm is beyond 0\.00833 /mm"):
        simulate(path, PROBE, grid)


# --- the closed loop ------------------------------------------------------------------------

STRESS = Disturbances(gain_error=U, noise_mm=1.0, noise_deg=2.0, delay_s=0.2, seed=7)


@pytest.mark.parametrize("delay_s", [0.0, 0.05, 0.2, 0.5])
def test_the_governors_prediction_is_the_realised_offset(monkeypatch, delay_s):
    predictions, bound = [], []

    def spy(rate, offset, in_flight, period_s, act):
        predictions.append(predicted_offset(offset, in_flight, period_s))
        governed = governed_rate(rate, offset, in_flight, period_s, act)
        bound.append(governed != min(max(rate, -act.offset_rate_max), act.offset_rate_max))
        return governed

    monkeypatch.setattr(controllers.systems, "governed_rate", spy)
    # omega 0.3 and a 3.4 deg registration error: they drive the offset into the clip at every delay
    # (with the progress filtered, controllers.systems.PROGRESS_GAIN, omega 0.1 no longer does
    # without a delay; with the law's heading cap, controllers.laws.HEADING_CAP_RAD, the noise alone
    # no longer does)
    dist = Disturbances(gain_error=U, noise_mm=1.0, noise_deg=2.0, delay_s=delay_s, initial_error=(0.0, 0.0, -0.06),
                        seed=2)
    log, m = run("default", "chained", dist, omega=0.3)
    lag = latency_periods(round(delay_s / H))
    n = len(log.offset) - lag
    assert np.abs(np.array(predictions[:n]) - log.offset[lag:]).max() <= 1e-9
    assert any(bound) and np.abs(log.offset).max() >= 0.999 * offset_clip(ACT)  # the governor was at work
    assert_within_the_clip(log, m)


@pytest.mark.parametrize("dist", [Disturbances(), STRESS], ids=["nominal", "stress"])
@pytest.mark.parametrize("time_margin", [None, 0.5, 0.50003], ids=["reached", "time-limit", "time-limit-off-sample"])
def test_the_logged_rate_is_the_one_applied_from_each_sample_on(monkeypatch, dist, time_margin):
    if time_margin is not None:  # the run stops half way, on a sample or between two
        monkeypatch.setattr("sting_sim.run.TIME_MARGIN", time_margin)
    log, _ = run("default", "pi", dist)
    assert (log.reason == "time limit reached") == (time_margin is not None)
    assert len(log.offset_rate) == len(log.t)
    assert np.abs(np.diff(log.offset) - log.offset_rate[:-1] * np.diff(log.t)).max() <= 1e-9
    if dist.delay_s == 0:
        assert log.offset_rate[0] != 0.0  # the first command acts at once (it was logged as 0)


@pytest.mark.parametrize("seed", range(8))
def test_the_issue_command_no_longer_bends_the_probe_past_kappa_max(seed):
    """`simulate --controller chained --gain-error 0.2 --noise-mm 1 --noise-deg 2 --delay 0.2
    --omega 0.1 --seed N` on the demo plan: seed 7 reached |kappa| 0.010112 (28 samples over),
    six of seeds 0-7 violated."""
    log, m = run("default", "chained", Disturbances(gain_error=U, noise_mm=1.0, noise_deg=2.0, delay_s=0.2, seed=seed),
                 omega=0.1)
    assert_within_the_clip(log, m)
    assert m["bound_violations"] == 0


@pytest.mark.parametrize("name, controller, gain", [("left", "feedforward", U), ("left", "pi", -U),
                                                    ("default", "pi", U)])
def test_slow_and_fast_insertion_with_a_long_delay_stay_in_the_clip(name, controller, gain):
    for speed in (0.5, 3.0):
        log, m = run(name, controller, Disturbances(gain_error=gain, noise_mm=2.0, noise_deg=4.0, delay_s=0.5,
                                                     seed=3), omega=0.3, speed=speed)
        assert_within_the_clip(log, m)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(["default", "left"]), controller=st.sampled_from(sorted(LAWS)),
       gain=st.floats(-U, U), noise_mm=st.floats(0.0, 2.0), noise_deg=st.floats(0.0, 4.0),
       delay_s=st.floats(0.0, 0.5), omega=st.floats(0.01, 0.3), speed=st.floats(0.5, 3.0),
       seed=st.integers(0, 2**31 - 1))
def test_no_tissue_in_the_design_range_bends_the_probe_past_kappa_max(name, controller, gain, noise_mm, noise_deg,
                                                                      delay_s, omega, speed, seed):
    dist = Disturbances(gain_error=gain, noise_mm=noise_mm, noise_deg=noise_deg, delay_s=delay_s, seed=seed)
    log, m = run(name, controller, dist, omega=omega, speed=speed)
    assert_within_the_clip(log, m)


@pytest.mark.parametrize("seed", range(4))
def test_replanning_on_line_keeps_every_sample_within_the_clip(seed):
    """New references mid-run (a 3 mm brain shift, replanning every 5 mm from the noisy tracker)
    do not break the governor's bound: it bounds the offset whatever the reference."""
    from sting_sim.replanning import make_setup

    path, ref, grid, field_, query, theta_T = planned("default")
    ws = Workspace.from_scenario("default")
    dist = Disturbances(gain_error=U if seed % 2 else -U, noise_mm=1.0, noise_deg=2.0, delay_s=0.2, seed=seed)
    setup = make_setup(query, ws.riskmap, field_, PROBE, path, theta_T, (2.1, -2.1), 5.0, 5.0, 0.3, seed)
    log = simulate(path, PROBE, grid, RunConfig(controller="chained", omega=0.1), dist, ref, setup)
    m = score(log, ref, field_, PROBE, setup.motion.final, theta_T, PROBE.speed_mm_s)
    assert sum(r["status"] == "replanned" for r in log.replans) >= 1
    assert_within_the_clip(log, m)

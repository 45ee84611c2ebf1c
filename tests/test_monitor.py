"""Curvature checks during execution (issue 19, section 4): the runtime monitor stops a run at the
first sample beyond the probe's limits, the very sample scoring counts first, and names it; on a
user's own diagram it fails AdvanceTo; `simulate --fail-fast` and `simulate3d --fail-fast` keep
the run up to the stop, and a run that stays within the limits is the same run with or without."""

import dataclasses
import json
import re
from functools import lru_cache

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import ConstantVectorSource

from planner.bundled import DEFAULT_PROBE
from planner.planfile import read_plan
from planner.probe import load_probe
from sting_sim.bounds import Violation, first_violation, violations_in_log
from sting_sim.cli import main
from sting_sim.diagram import Disturbances
from sting_sim.monitor import LimitMonitor, all_checks
from sting_sim.plant import ProbeTip, TipParams
from sting_sim.plant3d import ProbeTip3D, TipParams3D
from sting_sim.run import RunConfig, simulate

PROBE = load_probe(DEFAULT_PROBE)
H = 0.05  # [s] the step of the hand-made diagrams below
OUTSIDE = ["--controller", "feedforward", "--gain-error", "0.5", "--speed", "5"]  # beyond the 20 % design range


def _run(plan_path, fail_fast: bool, dist: Disturbances, controller="feedforward", speed=5.0):
    from planner.riskmap import load_riskmap

    plan = read_plan(plan_path)
    grid = load_riskmap(plan.map_file).grid
    return simulate(plan.path, PROBE, grid, RunConfig(controller=controller, speed=speed, fail_fast=fail_fast), dist)


def _same_run(a, b) -> None:
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if field.name != "wall_s":
            assert np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y, field.name


def test_the_monitor_stops_at_the_first_sample_scoring_counts_and_keeps_the_run_before_it(limit_plans):
    full = _run(limit_plans[0], False, Disturbances(gain_error=0.5))
    first, count = violations_in_log(full, PROBE)
    assert first is not None and count > 1 and 0 < first.sample < len(full.t) - 1  # a violation halfway
    stopped = _run(limit_plans[0], True, Disturbances(gain_error=0.5))
    assert stopped.stopped_at == first and len(stopped.t) == first.sample + 1
    for name in ("t", "x", "y", "theta", "offset", "kappa"):
        assert np.array_equal(getattr(stopped, name), getattr(full, name)[: first.sample + 1]), name
    assert np.array_equal(stopped.offset_rate[:-1], full.offset_rate[: first.sample])
    assert stopped.reason == f"stopped beyond the probe's limits: {first.message}"
    assert first.quantity == "|kappa|" and first.value > PROBE.kappa_max_per_mm == first.bound
    assert violations_in_log(stopped, PROBE) == (first, 1)


def test_a_run_within_the_limits_is_the_same_run_with_the_monitor(limit_plans):
    dist = Disturbances(gain_error=-0.2, noise_mm=0.5, noise_deg=1.0, delay_s=0.1, seed=5)
    a = _run(limit_plans[0], False, dist, controller="chained")
    b = _run(limit_plans[0], True, dist, controller="chained")
    assert b.stopped_at is None and b.reason.startswith("reached")
    _same_run(a, b)


def _constant_rate_diagram(plant, rate):
    builder = DiagramBuilder()
    builder.AddSystem(plant)
    source = builder.AddSystem(ConstantVectorSource(np.asarray(rate, float)))
    builder.Connect(source.get_output_port(), plant.GetInputPort("offset_rate_command"))
    return builder.Build()


def _simulator(diagram):
    simulator = Simulator(diagram)
    integrator = simulator.get_mutable_integrator()
    integrator.set_maximum_step_size(H)
    integrator.set_fixed_step_mode(True)
    return simulator


def test_on_a_users_own_diagram_advance_fails_naming_the_time_the_step_and_the_bound():
    """In tissue 50 % stiffer the offset, growing at 1 mm/s from 0, gives kappa = 1.5 k_offset t,
    beyond kappa_max from t* = kappa_max / (1.5 k_offset): the monitor fails at the first step after t*."""
    rate, gain = 1.0, 1.5
    plant = ProbeTip(TipParams(speed=1.0, k_offset=PROBE.k_offset_per_mm2, offset_max=PROBE.offset_max_mm,
                               offset_rate_max=PROBE.offset_rate_max_mm_s, gain_error=gain - 1))
    simulator = _simulator(_constant_rate_diagram(plant, [rate]))
    monitor = LimitMonitor.for_plant(plant, PROBE)
    simulator.set_monitor(monitor)
    t_star = PROBE.kappa_max_per_mm / (gain * PROBE.k_offset_per_mm2 * rate)
    assert t_star < PROBE.offset_max_mm / rate  # reached before the end stop
    with pytest.raises(RuntimeError) as failure:
        simulator.AdvanceTo(2 * t_star)
    step = int(np.floor(t_star / H + 1e-9)) + 1
    v = monitor.violation
    assert v.sample == step and v.t == pytest.approx(step * H) and v.quantity == "|kappa|"
    assert v.value == pytest.approx(gain * PROBE.k_offset_per_mm2 * rate * step * H, rel=1e-9)
    assert re.search(rf"\|kappa\| \S+ /mm > kappa_max 0.01 /mm at sample {step}, t = {step * H:.6g} s",
                     str(failure.value)), failure.value


def test_a_stopping_monitor_ends_the_run_as_a_termination_and_counts_afresh_after_a_restart():
    params = TipParams3D(speed=1.0, k_offset=PROBE.k_offset_per_mm2, offset_max=PROBE.offset_max_mm,
                         offset_rate_max=PROBE.offset_rate_max_mm_s, gain_error=0.5)
    plant = ProbeTip3D(params)
    simulator = _simulator(_constant_rate_diagram(plant, [0.6, 0.8]))  # |offset| grows at 1 mm/s
    monitor = LimitMonitor.for_plant(plant, PROBE, stop=True)
    simulator.set_monitor(monitor)
    runs = []
    for _ in range(2):
        context = simulator.get_mutable_context()
        context.SetTime(0.0)
        plant.set_state(plant.GetMyMutableContextFromRoot(context), np.zeros(3), np.array([1.0, 0, 0, 0]),
                        np.zeros(2))
        simulator.Initialize()
        status = simulator.AdvanceTo(60.0)
        runs.append((status.message(), monitor.violation))
    (message, v), again = runs
    assert again == runs[0]  # the same run, counted from its start both times
    assert message.startswith("stopped beyond the probe's limits: |kappa|") and v.message in message
    assert v.t < 60 and v.value > PROBE.kappa_max_per_mm and v.sample == round(v.t / H)


def test_a_monitor_of_a_port_that_is_no_curvature_is_refused():
    from pydrake.systems.primitives import ConstantVectorSource as Source

    three, one = Source(np.zeros(3)), Source(np.zeros(1))
    with pytest.raises(ValueError, match="has 3 entries; it takes kappa"):
        LimitMonitor(PROBE, three.get_output_port(), one.get_output_port())


def test_all_checks_runs_every_check_and_the_most_severe_decides():
    seen = []

    def check(status):
        return lambda context: seen.append(status) or status

    monitor = all_checks(check(None), check(EventStatus.ReachedTermination(None, "first end")),
                         check(EventStatus.ReachedTermination(None, "second end")),
                         check(EventStatus.DidNothing()))
    status = monitor(None)
    assert len(seen) == 4 and status.message() == "first end"
    failed = all_checks(check(EventStatus.ReachedTermination(None, "end")), check(EventStatus.Failed(None, "bad")))
    assert failed(None).message() == "bad"
    assert all_checks(check(None))(None).severity() == EventStatus.Severity.kDidNothing


def test_the_first_violation_is_the_earliest_sample_its_curvature_first_and_told_apart_from_its_bound():
    t = np.arange(4) * 0.1
    kappa = np.array([0.0, 0.0, 0.02, 0.03])
    rates = {"|offset rate|": np.array([0.0, 3.0, 3.0, 0.0])}
    v = first_violation(t, kappa, rates, PROBE)
    assert (v.sample, v.quantity, v.bound_name, v.unit) == (1, "|offset rate|", "offset_rate_max", "mm/s")
    rates["|offset rate|"][1] = PROBE.offset_rate_max_mm_s + 1e-10  # within the rounding allowance
    assert first_violation(t, kappa, rates, PROBE).quantity == "|kappa|"
    rates["|offset rate|"][2] = 3.0
    assert first_violation(t, kappa, rates, PROBE, first_sample=10).sample == 12  # curvature first on a tie
    close = Violation(0.1, 1, "|kappa|", 0.01 + 1e-12, 0.01, "kappa_max", "/mm")
    assert "|kappa| 0.010000000001 /mm > kappa_max 0.01 /mm" in close.message


@pytest.mark.parametrize("dim", ["2d", "3d"])
def test_fail_fast_stops_writes_the_run_up_to_the_stop_and_exits_not_passed(limit_plans, tmp_path, capsys, dim):
    command, plan, sim_json = {"2d": ("simulate", limit_plans[0], "sim.json"),
                               "3d": ("simulate3d", limit_plans[1], "sim3d.json")}[dim]
    out = tmp_path / "o"
    assert main([command, "--plan", str(plan), "--out", str(out), "--fail-fast", *OUTSIDE]) == 4
    err = [line for line in capsys.readouterr().err.splitlines() if "fail-fast" in line]
    sim = json.loads((out / sim_json).read_text())
    stop = sim["stopped_at"]
    assert len(err) == 1 and stop["message"] in err[0]
    assert re.search(r"\|kappa\| \S+ /mm > kappa_max 0.01 /mm at sample \d+, t = \S+ s", err[0]), err[0]
    assert stop["sample"] == len(sim["log"]["t"]) - 1 and stop["t"] == sim["log"]["t"][-1]
    kappa = (np.abs(sim["log"]["kappa"]) if dim == "2d"
             else np.hypot(sim["log"]["kappa1"], sim["log"]["kappa2"]))
    assert kappa[-1] == stop["value"] > stop["bound"] >= kappa[:-1].max()
    m = sim["metrics"]
    assert not m["passed"] and m["kappa_violations"] == 1 and m["end_reason"].endswith(stop["message"])
    assert sim["params"]["fail_fast"] is True


@lru_cache(maxsize=1)
def _field3d(plan_path):
    from planner.cspace3d import build_clearance_field_3d
    from sting_sim.cli.simulate3d import load_plan_and_volume

    return build_clearance_field_3d(load_plan_and_volume(plan_path)[1], PROBE.clearance_mm)


def _records(plan_path, dim: str, fail_fast: bool) -> dict:
    """The JSON record (sim.json, sim3d.json) of a nominal run with tracker noise, as written."""
    from sting_sim.cli.simulate import run_plan, sim_record
    from sting_sim.cli.simulate3d import run_plan3d, sim3d_record
    from sting_sim.diagram import Disturbances3D

    config = RunConfig(speed=5.0, fail_fast=fail_fast)
    if dim == "2d":
        dist = Disturbances(noise_mm=0.3, seed=2)
        run = run_plan(plan_path, PROBE, config, dist)
        record = sim_record(plan_path, run.plan, run.log, run.metrics, PROBE, config, dist)
    else:
        run = run_plan3d(plan_path, PROBE, config, Disturbances3D(noise_mm=0.3, seed=2), _field3d(plan_path))
        record = sim3d_record(plan_path, run)
    return json.loads(json.dumps(record))


@pytest.mark.parametrize("dim", ["2d", "3d"])
def test_a_nominal_run_gives_the_same_results_with_fail_fast(limit_plans, dim):
    plan = limit_plans[0 if dim == "2d" else 1]
    without, with_ = _records(plan, dim, False), _records(plan, dim, True)
    for record, flag in ((without, False), (with_, True)):
        assert record["stopped_at"] is None and record["params"].pop("fail_fast") is flag
        del record["params"]["wall_time_s"]
    assert without["metrics"]["passed"] and without == with_

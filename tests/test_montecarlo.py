"""`sting-sim montecarlo`: determinism across job counts and Dask, Wilson intervals,
interruption, bad input."""

import csv
import json
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from sting_sim.montecarlo import Spreads, draw, wilson_interval
from tests.conftest import ROOT, assert_one_line_error

SCENARIO = ROOT / "data" / "scenarios" / "default.toml"


def read_rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def mc(cli, out, *extra, runs=4):
    return cli("montecarlo", "--scenario", SCENARIO, "--runs", runs, "--seed", 5, "--quiet", "--out", out, *extra)


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    from tests.conftest import run_cli

    out = tmp_path_factory.mktemp("serial")
    proc = mc(run_cli, out, "--controller", "chained", "--controller", "pi")
    assert proc.returncode == 0, proc.stderr
    return out


def test_outputs_summarise_every_run(serial):
    rows = read_rows(serial / "runs.csv")
    assert len(rows) == 8 and {r["controller"] for r in rows} == {"chained", "pi"}
    for key in ("gain_error", "registration_dx_mm", "target_shift_dx_mm", "max_tracking_error_mm",
                "final_position_error_mm", "min_clearance_mm", "bound_violations", "outside_design_range", "passed"):
        assert key in rows[0]
    summary = json.loads((serial / "summary.json").read_text())
    for name in ("chained", "pi"):
        s = summary["per_controller"][name]
        passed = sum(r["passed"] == "True" for r in rows if r["controller"] == name)
        assert s["runs"] == 4 and s["passed"] == passed
        # the scenario draws a curvature disturbance: no run is in the guarantee's design range
        assert s["outside_design_range"] == 4 and all(r["outside_design_range"] == "True" for r in rows)
        assert s["wilson95"] == pytest.approx(list(wilson_interval(passed, 4)))
        assert s["percentiles"]["final_position_error_mm"]["p50"] > 0
    assert (serial / "montecarlo.png").stat().st_size > 20_000
    # paired design: both controllers saw the same draws
    by = {(r["controller"], r["run"]): r for r in rows}
    assert all(by[("chained", i)]["gain_error"] == by[("pi", i)]["gain_error"] for i in map(str, range(4)))


def _same_but_wall(a, b):
    """Rows equal to the last digit, but for the wall time of each run."""
    strip = [{k: v for k, v in r.items() if k != "wall_s"} for r in a]
    return strip == [{k: v for k, v in r.items() if k != "wall_s"} for r in b]


def test_same_seed_same_results_with_two_processes(cli, serial, tmp_path):
    proc = mc(cli, tmp_path, "--controller", "chained", "--controller", "pi", "--jobs", "2")
    assert proc.returncode == 0, proc.stderr
    assert _same_but_wall(read_rows(tmp_path / "runs.csv"), read_rows(serial / "runs.csv"))


def test_same_results_on_a_dask_cluster(cli, serial, tmp_path):
    distributed = pytest.importorskip("distributed", reason="dask[distributed] is in the test extra")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        proc = mc(cli, tmp_path, "--controller", "chained", "--controller", "pi", "--scheduler", cluster.scheduler_address)
    assert proc.returncode == 0, proc.stderr
    assert _same_but_wall(read_rows(tmp_path / "runs.csv"), read_rows(serial / "runs.csv"))


def test_same_results_whatever_the_blas_thread_count(cli, serial, tmp_path, monkeypatch):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")  # what a Dask worker sets; the fixture ran without
    proc = mc(cli, tmp_path, "--controller", "chained", "--controller", "pi")
    assert proc.returncode == 0, proc.stderr
    assert _same_but_wall(read_rows(tmp_path / "runs.csv"), read_rows(serial / "runs.csv"))


@pytest.mark.parametrize("k, n, lo, hi", [
    (0, 10, 0.0, 0.2775), (5, 10, 0.2366, 0.7634), (10, 10, 0.7225, 1.0), (81, 263, 0.2553, 0.3662),
])
def test_wilson_interval_matches_published_values(k, n, lo, hi):
    a, b = wilson_interval(k, n)
    assert a == pytest.approx(lo, abs=1e-4) and b == pytest.approx(hi, abs=1e-4)


def test_draws_depend_only_on_seed_and_run_index():
    s = Spreads(gain_error_std=0.1, registration_mm=0.5, target_shift_mm=1.0)
    assert draw(s, 3, 7) == draw(s, 3, 7) and draw(s, 3, 7) != draw(s, 3, 8) != draw(s, 4, 7)
    gains = np.array([draw(s, 1, i).gain_error for i in range(2000)])
    assert abs(gains.std() - 0.1) < 0.01 and abs(gains.mean()) < 0.01


def test_a_run_may_have_its_own_noise_delay_bandwidth_and_speed():
    from dataclasses import replace
    from types import SimpleNamespace

    from sting_sim import montecarlo as mc
    from sting_sim.cli.montecarlo import prepare

    ns = SimpleNamespace(scenario=str(SCENARIO), scheduler=None, runs=1, seed=0, jobs=1, controller=None,
                         **{key: None for key in mc.SPREAD_NAMES})
    ws, spreads, chosen, *_ = prepare(ns)
    [task] = mc.make_tasks(ws.scenario, spreads, chosen, 1, 5, ["pi"])
    own = replace(task, draw=replace(task.draw, kappa_disturbance=0.0, noise_mm=1.5, noise_deg=3.0, delay_s=0.4),
                  omega=0.2, speed=2.5)
    row, plain = mc.run_task(own), mc.run_task(task)
    assert {k: row[k] for k in ("noise_mm", "noise_deg", "delay_s", "omega", "speed_mm_s")} == \
        {"noise_mm": 1.5, "noise_deg": 3.0, "delay_s": 0.4, "omega": 0.2, "speed_mm_s": 2.5}
    assert row["outside_design_range"] is False and plain["outside_design_range"] is True
    assert "omega" not in plain and row["max_tracking_error_mm"] != plain["max_tracking_error_mm"]


def _interrupt_after_two_runs(tmp_path, *extra, second_interrupt_s=None):
    """Start a 500-run study, Ctrl-C it once tqdm shows two finished runs (and, if asked, once
    more `second_interrupt_s` later, while it writes); returns (process, stdout)."""
    proc = subprocess.Popen([sys.executable, "-m", "sting_sim.cli", "montecarlo", "--scenario", str(SCENARIO),
                             "--runs", "500", "--seed", "2", "--out", str(tmp_path), *extra],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    bar = ""
    deadline = time.monotonic() + 120
    while not re.search(r"\| *([2-9]|\d\d+)/500", bar) and time.monotonic() < deadline and proc.poll() is None:
        bar += proc.stderr.read(1)  # tqdm's bar: wait until two runs have finished
    proc.send_signal(signal.SIGINT)
    if second_interrupt_s is not None:
        time.sleep(second_interrupt_s)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    stdout, _ = proc.communicate(timeout=120)
    return proc, stdout


def _assert_kept(proc, stdout, tmp_path):
    assert proc.returncode == 130, stdout
    rows = read_rows(tmp_path / "runs.csv")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert 2 <= len(rows) < 500 and summary["interrupted"] and summary["completed"] == len(rows)
    assert summary["per_controller"]["chained"]["runs"] == len(rows)
    assert (tmp_path / "montecarlo.png").is_file() and not list(tmp_path.glob(".sting-sim-batch-*"))
    assert "interrupted" in stdout


def test_ctrl_c_keeps_and_summarises_finished_runs(tmp_path):
    """In process, Ctrl-C is noticed between runs, never inside Drake (where pybind11 would turn
    the KeyboardInterrupt into a TypeError and lose every run); a second one while the outputs
    are written changes nothing."""
    _assert_kept(*_interrupt_after_two_runs(tmp_path, second_interrupt_s=0.5), tmp_path)


def test_ctrl_c_with_worker_processes_keeps_finished_runs(tmp_path):
    _assert_kept(*_interrupt_after_two_runs(tmp_path, "--jobs", "2"), tmp_path)


def test_wilson_bounds_bracket_the_rate_exactly_at_zero_and_one():
    for n in range(1, 400):
        for k in (0, n):
            lo, hi = wilson_interval(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0, (k, n, lo, hi)


def test_figure_of_a_study_where_every_or_no_run_passed(tmp_path):
    from sting_sim import figures
    from sting_sim.montecarlo import summarise

    rows = [{"run": i, "controller": c, "passed": c == "chained", "reached_target": True, "planned": True,
             "final_position_error_mm": 0.1 * i, "max_tracking_error_mm": 0.2, "min_clearance_mm": 5.0,
             "rms_tracking_error_mm": 0.1, "max_abs_kappa": 0.005, "bound_violations": 0}
            for c in ("chained", "feedforward") for i in range(10)]
    summary = summarise(rows, ["chained", "feedforward"])
    figures.montecarlo_figure(rows, summary, tmp_path / "mc.png", budget_mm=2.0)
    assert (tmp_path / "mc.png").stat().st_size > 10_000


def test_a_run_that_raises_becomes_a_failed_row(monkeypatch):
    from sting_sim import montecarlo

    def boom(task):
        raise RuntimeError("tip\nstarts off the map")

    monkeypatch.setattr(montecarlo, "_run_task", boom)
    task = montecarlo.Task(3, "chained", draw(Spreads(), 1, 3), Spreads(), str(SCENARIO), (0.0, 0.0, 0.0),
                           (0.0, 0.0), 10.0, 0.0, False)
    row = montecarlo.run_task(task)
    assert row["run"] == 3 and row["passed"] is False and row["reached_target"] is False
    assert row["error"] == "RuntimeError: tip starts off the map" and row["end_reason"].startswith("error")


def test_runs_that_all_fail_still_give_all_three_files(tmp_path, monkeypatch, capsys):
    """Every run raises (as a start off the map did): three failed rows, a 0 % success rate whose
    Wilson interval starts exactly at 0, and the figure."""
    from sting_sim import montecarlo
    from sting_sim.cli import main

    def off_the_map(task):
        raise ValueError("the tip starts off the map")

    monkeypatch.setattr(montecarlo, "_run_task", off_the_map)
    assert main(["montecarlo", "--scenario", str(SCENARIO), "--runs", "3", "--seed", "5", "--quiet",
                 "--out", str(tmp_path)]) == 0, capsys.readouterr().err
    rows = read_rows(tmp_path / "runs.csv")
    assert len(rows) == 3 and not any(r["passed"] == "True" for r in rows)
    summary = json.loads((tmp_path / "summary.json").read_text())["per_controller"]["chained"]
    assert summary["success_rate"] == 0.0 and summary["wilson95"][0] == 0.0
    assert (tmp_path / "montecarlo.png").stat().st_size > 10_000


def test_unknown_montecarlo_key_in_the_scenario_is_rejected(cli, tmp_path):
    text = SCENARIO.read_text().replace("gain_error_std", "gain_eror_std")
    text = text.replace('"../maps/', f'"{SCENARIO.parent.parent}/maps/').replace('"../../models/', f'"{ROOT}/models/')
    (tmp_path / "s.toml").write_text(text)
    proc = cli("montecarlo", "--scenario", tmp_path / "s.toml", "--runs", "2", "--quiet", "--out", tmp_path / "o")
    assert_one_line_error(proc, "gain_eror_std")


@pytest.mark.parametrize("extra, words", [
    (["--runs", "0"], "--runs must be at least 1"),
    (["--runs", "3", "--noise-mm=-0.5"], "must be >= 0"),
    (["--runs", "3", "--controller", "magic"], "unknown controller"),
    (["--runs", "3", "--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler"),
    (["--runs", "3", "--jobs", "0"], "--jobs must be at least 1"),
])
def test_bad_montecarlo_input_one_line_exit_2(cli, tmp_path, extra, words):
    out = tmp_path / "out"
    proc = cli("montecarlo", "--scenario", SCENARIO, "--quiet", "--out", out, *extra)
    assert_one_line_error(proc, words)
    assert not out.exists()


def test_a_killed_worker_keeps_the_finished_runs(tmp_path):
    import os
    from pathlib import Path

    proc = subprocess.Popen([sys.executable, "-m", "sting_sim.cli", "montecarlo", "--scenario", str(SCENARIO),
                             "--runs", "500", "--seed", "2", "--jobs", "2", "--out", str(tmp_path)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    bar = ""
    deadline = time.monotonic() + 120
    while not re.search(r"\| *([2-9]|\d\d+)/500", bar) and time.monotonic() < deadline and proc.poll() is None:
        bar += proc.stderr.read(1)
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
    workers = [c for c in children if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()
               and b"resource_tracker" not in Path(f"/proc/{c}/cmdline").read_bytes()]
    os.kill(int(workers[0]), signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "a worker process died" in stderr, stderr[-2000:]
    assert 2 <= len(read_rows(tmp_path / "runs.csv")) < 500
    assert json.loads((tmp_path / "summary.json").read_text())["interrupted"]

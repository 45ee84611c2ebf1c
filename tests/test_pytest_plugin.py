"""The pytest plugin for users' own tests (issue 19, section 4): a user's test file, written into a
folder of its own and run by pytest with the plugin, follows a plan with the `sting_run` fixture
and checks it with assert_within_limits. It passes for a nominal run and fails, naming the sample,
the time and the bound, for stiff tissue outside the design range."""

import os
import re
import subprocess
import sys
import textwrap
import tomllib
from importlib.metadata import entry_points

import numpy as np
import pytest

from planner.errors import InputError
from sting_sim.testing import ClosedLoopRun, assert_within_limits, follow
from tests.conftest import ROOT

PLUGIN = "sting_sim.pytest_plugin"
USER_TEST = '''
    from planner import Workspace, plan
    from sting_sim.testing import assert_within_limits

    PLAN = {plan!r}


    def test_a_nominal_run_stays_within_the_probe_limits(sting_run):
        run = sting_run(PLAN, speed=5.0, noise_mm=0.3, seed=1)
        assert_within_limits(run)
        assert run.passed


    def test_tissue_50_percent_stiffer_stays_within_the_probe_limits(sting_run):
        ws = Workspace.from_scenario("default")
        path = plan(ws.query(kappa_max=0.01, thetas=(-1.70,)), ws).selected_candidate.path
        run = sting_run(path, ws, controller="feedforward", gain_error=0.5, speed=5.0)
        assert_within_limits(run)
'''


def run_user_tests(folder, plan_path, *plugin_args):
    """pytest in a fresh process on USER_TEST written into `folder` (no ini file: the user's own project)."""
    (folder / "test_my_plan.py").write_text(textwrap.dedent(USER_TEST.format(plan=str(plan_path))))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "pytest", *plugin_args, "-p", "no:cacheprovider", "-rA",
                           "test_my_plan.py"], cwd=folder, env=env, capture_output=True, text=True, timeout=300)


def assert_nominal_passes_and_stiff_tissue_fails_naming_the_sample(proc) -> None:
    out = proc.stdout
    assert proc.returncode == 1, out + proc.stderr  # 1: tests ran and some failed
    assert re.search(r"\b1 failed, 1 passed\b", out), out
    assert "PASSED test_my_plan.py::test_a_nominal_run_stays_within_the_probe_limits" in out, out
    assert "FAILED test_my_plan.py::test_tissue_50_percent_stiffer_stays_within_the_probe_limits" in out, out
    assert re.search(r"\nE +AssertionError: beyond the probe's limits: \|kappa\| 0\.010\d* /mm > kappa_max 0\.01 /mm "
                     r"at sample \d+, t = [\d.]+ s \(the first of \d+ such samples", out), out
    assert "sting_sim/testing.py" not in out  # the helper hides its own frame


@pytest.fixture(scope="module")
def trackable_plan(tmp_path_factory):
    """plan.json of the default scenario at the trackable bound (a few candidates)."""
    from sting_sim.cli import main

    out = tmp_path_factory.mktemp("trackable_plan")
    assert main(["plan", "--scenario", "default", "--theta-range=-1.63:-1.57:4", "--out", str(out)]) == 0
    return out / "plan.json"


def test_a_users_test_run_with_the_plugin_passes_nominal_and_fails_outside_the_design_range(tmp_path, trackable_plan):
    users = tmp_path / "users_project"
    users.mkdir()
    proc = run_user_tests(users, trackable_plan, "-p", PLUGIN)  # also right when installed (the entry point's name)
    assert_nominal_passes_and_stiff_tissue_fails_naming_the_sample(proc)


def test_the_plugin_is_the_pytest11_entry_point_and_imports_no_drake():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["entry-points"]["pytest11"] == {PLUGIN: PLUGIN}  # `-p NAME` finds it installed or not
    code = f"import sys, {PLUGIN} as p; print(callable(p.sting_run), 'pydrake' in sys.modules, 'planner' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert proc.stdout.split() == ["True", "False", "False"], proc.stderr


@pytest.mark.skipif(not [e for e in entry_points(group="pytest11", name=PLUGIN) if e.value == PLUGIN],
                    reason="sting-sim is not installed with its pytest11 entry point (pip install -e .)")
def test_an_installed_sting_sim_gives_pytest_the_plugin_without_asking(tmp_path, trackable_plan):
    """Installed, pytest loads the plugin from the entry point: no -p needed."""
    users = tmp_path / "users_project"
    users.mkdir()
    assert_nominal_passes_and_stiff_tissue_fails_naming_the_sample(run_user_tests(users, trackable_plan))


def test_follow_runs_3d_paths_and_plans_and_stops_where_asked(limit_plans):
    from planner import Workspace3D, plan

    ws = Workspace3D.from_scenario("default3d")
    path = plan(ws.query(count=7), ws).selected_candidate.path
    nominal = follow(path, ws, speed=5.0, kappa_disturbance=(1e-4, -1e-4), noise_mm=0.3)
    assert isinstance(nominal, ClosedLoopRun) and nominal.passed and hasattr(nominal.log, "kappa1")
    assert_within_limits(nominal)
    assert nominal.metrics["final_position_error_mm"] < 1.0 and nominal.log.measured is not None
    stiff = follow(limit_plans[1], controller="feedforward", gain_error=0.5, speed=5.0, fail_fast=True)
    v = stiff.log.stopped_at
    assert v is not None and len(stiff.log.t) == v.sample + 1 and not stiff.passed
    with pytest.raises(AssertionError, match=re.escape(v.message) + r" \(the first of 1 such samples"):
        assert_within_limits(stiff.log, stiff.probe)


@pytest.mark.parametrize("kwargs, words", [
    ({"gain_error": 1.5}, "--gain-error must lie in (-1, 1)"),
    ({"noise_mm": float("nan")}, "--noise-mm must be finite"),
    ({"speed": -1.0}, "--speed must be a positive number"),
    ({"controller": "pid"}, "controller must be one of"),
    ({"kappa_disturbance": (1e-4, 0.0)}, "in 2-D, kappa_disturbance is one number"),
    ({"initial_error": (1.0, 2.0)}, "initial_error must be three finite numbers"),
    ({"initial_error": (0.0, 0.0, 3.0)}, "initial_error heading"),
])
def test_follow_checks_its_arguments_as_the_command_line_does(limit_plans, kwargs, words):
    with pytest.raises(InputError, match=re.escape(words)):
        follow(limit_plans[0], **kwargs)


def test_follow_refuses_a_path_without_its_workspace_and_a_bad_plan_file(tmp_path):
    from planner.curvature_path import CurvaturePath

    from planner import Workspace

    path = CurvaturePath((10.0, 10.0, 0.0), np.zeros(4), 20.0)
    with pytest.raises(TypeError, match="a CurvaturePath with the Workspace or a CurvaturePath3D with the Workspace3D"):
        follow(path)
    with pytest.raises(TypeError, match="got CurvaturePath and str"):
        follow(path, "default")
    with pytest.raises(TypeError, match="got list and Workspace"):
        follow([path], Workspace.from_scenario("default"))
    (tmp_path / "p.json").write_text('{"schema": "nonsense"}')
    with pytest.raises(InputError, match="not a sting-plan/1 plan"):
        follow(tmp_path / "p.json")
    with pytest.raises(TypeError, match="needs the ProbeModel"):
        assert_within_limits(object())

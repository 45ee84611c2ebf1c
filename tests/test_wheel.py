"""A plain (non-editable) install: the wheel carries the bundled map, scenarios and probe model,
and its `sting-sim` runs the demo and plans a bundled scenario by name outside the checkout."""

import json
import subprocess
import sys
import venv
import zipfile

import pytest

from tests.conftest import ROOT


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                           "--disable-pip-version-check", "-q", "-w", str(out), str(ROOT)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    (path,) = out.glob("sting_sim-*.whl")
    return path


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory):
    """A fresh virtualenv that sees this machine's numpy, Drake, ... but gets sting-sim only from
    the wheel (its own site-packages comes first)."""
    env = tmp_path_factory.mktemp("venv")
    venv.EnvBuilder(system_site_packages=True, with_pip=False).create(env)
    python = env / "bin" / "python"
    proc = subprocess.run([python, "-m", "pip", "install", "--no-deps", "--disable-pip-version-check", "-q",
                           str(wheel)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return env


def test_the_wheel_holds_the_bundled_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in ("planner/data/maps/mni_coronal_y-8.png", "planner/data/maps/mni_coronal_y-8.toml",
                 "planner/data/maps/NOTICE", "planner/data/maps/freesurfer_aseg.toml",
                 "planner/data/volumes/mni152_risk.nii.gz",
                 "planner/data/volumes/NOTICE", "planner/data/scenarios/default.toml",
                 "planner/data/scenarios/left.toml", "planner/models/sting_4mm.toml"):
        assert name in names


def test_the_installed_demo_runs_outside_the_checkout(installed, tmp_path):
    where = subprocess.run([installed / "bin" / "python", "-c", "import planner.bundled as b; print(b.DATA)"],
                           capture_output=True, text=True, cwd=tmp_path)
    assert where.returncode == 0 and str(ROOT) not in where.stdout, where.stdout + where.stderr
    proc = subprocess.run([installed / "bin" / "sting-sim", "demo", "--out", "out"], capture_output=True,
                          text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    sim = json.loads((tmp_path / "out" / "sim.json").read_text())
    assert sim["metrics"]["passed"] and sim["metrics"]["final_position_error_mm"] <= 0.1
    plan = json.loads((tmp_path / "out" / "plan.json").read_text())
    assert str(ROOT) not in plan["map"]["file"]


def test_the_installed_command_plans_a_bundled_scenario_by_name(installed, tmp_path):
    proc = subprocess.run([installed / "bin" / "sting-sim", "plan", "--scenario", "left",
                           "--theta-range=-1.5:-1.4:3", "--out", "out"], capture_output=True, text=True,
                          cwd=tmp_path)
    assert proc.returncode in (0, 3), proc.stderr
    assert json.loads((tmp_path / "out" / "plan.json").read_text())["scenario"] == "left"
    version = subprocess.run([installed / "bin" / "sting-sim", "--version"], capture_output=True, text=True)
    assert version.stdout.startswith("sting-sim 0.")

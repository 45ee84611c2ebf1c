import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def screenshot(html: Path, png: Path, width: int, height: int, budget_ms: int = 3000) -> None:
    """Render `html` offline in headless Chromium (its own profile beside `png`) and save a PNG."""
    subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                    "--disable-component-update", "--disable-sync", "--no-first-run",
                    f"--user-data-dir={png.parent / 'profile'}", f"--window-size={width},{height}",
                    f"--virtual-time-budget={budget_ms}", f"--screenshot={png}", html.as_uri()],
                   capture_output=True, timeout=120)


def run_cli(*args, cwd=None):
    """Run `python -m sting_sim.cli ARGS` in a fresh process; returns CompletedProcess."""
    return subprocess.run([sys.executable, "-m", "sting_sim.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd or ROOT)


def assert_one_line_error(proc, words: str) -> None:
    """Bad input: exit code 2 and a single stderr line that names the problem, no traceback."""
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in proc.stderr, proc.stderr


@pytest.fixture
def cli():
    return run_cli


@pytest.fixture(scope="session")
def limit_plans(tmp_path_factory):
    """(plan.json, plan3d.json) of the default scenarios planned at the probe's limit (kappa_max
    0.01 /mm, few candidates): the feedforward law in tissue 50 % stiffer than nominal, outside
    the 20 % design range, takes their curvature beyond kappa_max halfway along."""
    from sting_sim.cli import main

    out = tmp_path_factory.mktemp("limit_plans")
    assert main(["plan", "--scenario", "default", "--kappa-max", "0.01", "--theta-range=-1.72:-1.70:3",
                 "--out", str(out / "2d")]) == 0
    assert main(["plan3d", "--scenario", "default3d", "--kappa-max", "0.01", "--count", "7",
                 "--out", str(out / "3d")]) == 0
    return out / "2d" / "plan.json", out / "3d" / "plan3d.json"

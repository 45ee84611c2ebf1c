import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args, cwd=None):
    """Run `python -m sting_sim.cli ARGS` in a fresh process; returns CompletedProcess."""
    return subprocess.run([sys.executable, "-m", "sting_sim.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd or ROOT)


@pytest.fixture
def cli():
    return run_cli

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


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

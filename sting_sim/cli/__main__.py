"""`python -m sting_sim.cli ARGS` runs the `sting-sim` command."""

from sting_sim.cli import run

run()

"""sting-sim's pytest plugin, loaded by pytest from the `pytest11` entry point once sting-sim is
installed (else: `pytest -p sting_sim.pytest_plugin`). It gives every test the fixture

    sting_run(plan, workspace=None, *, gain_error=0.0, kappa_disturbance=0.0, noise_mm=0.0,
              noise_deg=0.0, delay_s=0.0, initial_error=None, seed=0, controller=None, omega=None,
              speed=None, probe=None, fail_fast=False) -> sting_sim.testing.ClosedLoopRun

which follows a plan in the closed loop (sting_sim.testing.follow). Check the run with
`from sting_sim.testing import assert_within_limits`. Importing this module loads neither Drake
nor the planner: only calling the fixture's function does.
"""

import pytest


@pytest.fixture
def sting_run():
    """Follow a plan (a plan.json or plan3d.json, or a path object with its workspace) in the
    closed loop with chosen disturbances: sting_sim.testing.follow, returning a ClosedLoopRun
    (log, metrics, probe, reference, passed)."""
    from sting_sim.testing import follow

    return follow

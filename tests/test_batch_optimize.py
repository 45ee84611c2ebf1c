"""The batched Gauss-Newton deformation (planner.batch_optimize): its derivatives, its polish,
and that it rescues what the SLSQP reference rescues."""

import dataclasses

import numpy as np
import pytest

from planner import plan
from planner.batch_optimize import BatchProblem, _Residuals, _Scaling
from planner.optimize import polish_batch
from planner.curvature_path import CurvaturePath
from tests.test_planner import QUERY, WS
from tests.test_spiral import integrate_dop853


def residuals_at(order, kappa_max, dkappa_max, seed=1):
    rng = np.random.default_rng(seed)
    starts = np.tile([15.0, 58.0, 0.0, 0.001], (3, 1))
    goals = np.array([[105.0, 62.0, 0.1, 0.0], [100.0, 70.0, -0.2, 0.0], [95.0, 55.0, 0.3, 0.0]])
    problem = BatchProblem(starts, goals, kappa_max, dkappa_max, WS.field)
    scale = _Scaling(np.hypot(*(goals[:, :2] - starts[:, :2]).T), order)
    model = _Residuals(problem, scale, 60)
    z = rng.normal(0.0, 0.3, (3, order + 1))
    z[:, -1] = 1.05
    return model, z


@pytest.mark.parametrize("order, kappa_max, dkappa_max", [(6, 0.03, 0.003), (7, 1e-4, 1e-6), (4, 1e-4, 1e-6)])
def test_residual_jacobians_match_central_differences(order, kappa_max, dkappa_max):
    """With loose and with tight bounds (every hinge active), penetrating and clear points."""
    model, z = residuals_at(order, kappa_max, dkappa_max)
    rows = np.arange(len(z))
    state = model.evaluate(z, rows)
    numeric_J, numeric_A = np.zeros_like(state.J), np.zeros_like(state.A)
    for k in range(z.shape[1]):
        dz = np.zeros_like(z)
        dz[:, k] = 1e-7
        up, down = model.evaluate(z + dz, rows), model.evaluate(z - dz, rows)
        numeric_J[..., k] = (up.r - down.r) / 2e-7
        numeric_A[..., k] = (up.h - down.h) / 2e-7
    assert (state.r > 0).sum() > 20
    assert np.abs(numeric_J - state.J).max() <= 1e-5 * np.abs(numeric_J).max()
    assert np.abs(numeric_A - state.A).max() <= 1e-6 * np.abs(numeric_A).max()


def test_the_batched_polish_meets_the_end_point_to_1e9():
    starts = np.tile([15.0, 58.0, 0.0, 0.0], (4, 1))
    goals = np.array([[105.0, 62.0, th, 0.0] for th in (-0.2, 0.0, 0.2, 0.4)])
    coeffs = np.tile([0.0, 1e-4, -2e-6, 1e-8, 0.0, 0.0], (4, 1))  # near, not on, each goal
    coeffs, lengths, ok = polish_batch(starts, goals, coeffs, np.full(4, 95.0))
    assert ok.all()
    for c, S, goal in zip(coeffs, lengths, goals):
        end = integrate_dop853(starts[0], c, S)
        assert np.hypot(*(end[:2] - goal[:2])) <= 1e-9 and abs(end[2] - goal[2]) <= 1e-9


def test_batched_rescues_at_least_what_the_slsqp_reference_rescues_around_the_disk():
    batched = plan(QUERY, WS)
    reference = plan(dataclasses.replace(QUERY, optimizer="slsqp"), WS)
    count = [sum(c.status == "feasible" for c in r.candidates) for r in (batched, reference)]
    assert count[0] >= count[1] >= 5
    for c in batched.candidates:  # every feasible one independently meets its goal and bounds
        if c.status == "feasible":
            path = CurvaturePath(c.path.start, c.path.coeffs, c.path.length)
            end = integrate_dop853(path.start, path.coeffs, path.length)
            assert np.hypot(end[0] - 105.0, end[1] - 62.0) <= 1e-9 and abs(end[2] - c.theta_T) <= 1e-9
            assert np.abs(path.sample(0.05).kappa).max() <= QUERY.kappa_max

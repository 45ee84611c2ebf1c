"""The per-period fast paths give the same numbers as the plain numpy forms they replace: the
Frenet errors on Python floats, the applied rates and curvatures derived from a run's logs, the
tracker-free logs of a run, and a replan's clearance field sharing the optimisers' table."""

from dataclasses import replace

import numpy as np
import pytest

from controllers.reference import PathReference
from planner import Workspace, load_probe, plan
from planner.bundled import DEFAULT_PROBE
from planner.curvature_path import polyder, polyval
from planner.spiral import wrap_angle
from sting_sim.diagram import Disturbances
from sting_sim.plant import ProbeTip, TipParams, saturated_rate, saturated_rates
from sting_sim.run import RunConfig, simulate

PROBE = load_probe(DEFAULT_PROBE)


@pytest.fixture(scope="module")
def planned():
    ws = Workspace.from_scenario("default")
    return ws, plan(ws.query(), ws).selected_candidate.path


def numpy_errors(ref: PathReference, x, y, theta, s_hint):
    """The Frenet errors as numpy computed them before (the reference for the float version)."""
    lo = np.searchsorted(ref.s, s_hint - 10.0)
    hi = np.searchsorted(ref.s, s_hint + 10.0) + 1
    d2 = (ref.x[lo:hi] - x) ** 2 + (ref.y[lo:hi] - y) ** 2
    i = lo + int(np.argmin(d2))
    best_s, best_d2 = ref.s[i], d2[i - lo]
    for j in (i - 1, i):
        if 0 <= j < len(ref.s) - 1:
            dx, dy = ref.x[j + 1] - ref.x[j], ref.y[j + 1] - ref.y[j]
            t = min(max(((x - ref.x[j]) * dx + (y - ref.y[j]) * dy) / (dx * dx + dy * dy), 0.0), 1.0)
            dd = (ref.x[j] + t * dx - x) ** 2 + (ref.y[j] + t * dy - y) ** 2
            if dd < best_d2:
                best_d2, best_s = dd, ref.s[j] + t * (ref.s[j + 1] - ref.s[j])
    s = float(best_s)
    k = min(int(round(s / (ref.s[1] - ref.s[0]))), len(ref.s) - 1)
    th = ref.path.theta(s)
    px, py = ref.x[k] + np.cos(th) * (s - ref.s[k]), ref.y[k] + np.sin(th) * (s - ref.s[k])
    e_y = -np.sin(th) * (x - px) + np.cos(th) * (y - py)
    return (s, float(e_y), float(wrap_angle(np.array(theta - th))), float(ref.path.kappa(s)),  # numpy wrap
            float(polyval(polyder(ref.path.coeffs), s)))


def test_frenet_errors_on_floats_equal_the_numpy_form_bit_for_bit(planned):
    _, path = planned
    ref = PathReference(path)
    rng = np.random.default_rng(3)
    for _ in range(500):
        s0 = rng.uniform(0.0, path.length)
        x, y = ref.point(s0)
        x, y, theta = x + rng.normal(0, 2.0), y + rng.normal(0, 2.0), rng.uniform(-4.0, 4.0)
        hint = s0 + rng.normal(0, 3.0)
        e = ref.errors(x, y, theta, hint)
        assert (e.s, e.e_y, e.e_theta, e.kappa_ref, e.dkappa_ref) == numpy_errors(ref, x, y, theta, hint)
        assert ref.errors(x, y, theta, hint) is e  # the repeat call (the controller after the replanner)


def test_vectorised_rates_and_curvatures_equal_the_scalar_ones():
    p = TipParams(speed=1.0, k_offset=0.0012, offset_max=10.0, offset_rate_max=2.0, gain_error=-0.13,
                  kappa_disturbance=3e-4)
    plant = ProbeTip(p)
    rng = np.random.default_rng(5)
    offsets = np.concatenate([rng.uniform(-10.5, 10.5, 2000), [9.99, -9.99, 10.0, -10.0, 0.0]])
    commands = np.concatenate([rng.uniform(-4.0, 4.0, 2000), [2.0, -2.0, 1.0, -1.0, 0.0]])
    assert np.array_equal(saturated_rates(offsets, commands, p.offset_max, p.offset_rate_max),
                          [saturated_rate(o, u, p.offset_max, p.offset_rate_max) for o, u in zip(offsets, commands)])
    assert np.array_equal(plant.curvatures_of(offsets), [plant.curvature_of(o) for o in offsets])


def test_logged_rate_moves_the_logged_offset_and_logged_curvature_is_the_plants(planned):
    ws, path = planned
    dist = Disturbances(gain_error=0.15, noise_mm=0.5, noise_deg=1.0, delay_s=0.1, seed=4)
    log = simulate(path, PROBE, ws.riskmap.grid, RunConfig(), dist)
    dt = np.diff(log.t)
    assert np.abs(log.offset[:-1] + log.offset_rate[:-1] * dt - log.offset[1:]).max() <= 1e-9
    gain = PROBE.k_offset_per_mm2 * 1.15
    assert np.abs(log.kappa - gain * log.offset).max() <= 1e-15
    assert log.measured is not None and log.measured.shape == (len(log.t), 3)
    assert 0.1 < np.hypot(*(log.measured[1:, :2] - np.column_stack([log.x, log.y])[:-1]).T).mean() < 1.5


def test_a_replan_field_shares_the_optimisers_table_and_answers_as_replace(planned):
    ws, _ = planned
    field2 = ws.field.with_clearance(3.1)
    plain = replace(ws.field, clearance_mm=3.1)
    assert field2.clearance_mm == 3.1 and field2._signed_cells is ws.field._signed_cells
    x, y = np.array([100.0, 120.5, 80.25]), np.array([150.0, 90.5, 120.75])
    for a, b in zip(field2.signed_with_gradient(x, y), plain.signed_with_gradient(x, y)):
        assert np.array_equal(a, b)

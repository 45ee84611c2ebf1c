"""The cubic spiral solver (paper eq. 1-4, Algorithm 1) against an independent integrator."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from planner.curvature_path import CurvaturePath, curvature_bounds_batch, polyder, polyval
from planner.spiral import (COINCIDENT, NOT_FINITE, solve_cubic, solve_cubic_arrays, solve_cubic_batch,
                            wrap_angle)

PAPER_START = (60.0, 60.0, np.pi / 4, 0.008)


def integrate_dop853(start, coeffs, length):
    """End posture (x, y, theta, kappa) of the path by scipy's DOP853 at rtol 1e-12. The step is
    capped at 2 mm: on nearly straight paths DOP853's error estimate lets it take steps that
    leave 1e-9 mm of error (checked against a 30-digit mpmath quadrature)."""
    def rhs(s, q):
        return [np.cos(q[2]), np.sin(q[2]), np.polynomial.polynomial.polyval(s, coeffs)]

    sol = solve_ivp(rhs, (0.0, length), list(start[:3]), method="DOP853", rtol=1e-12, atol=1e-12,
                    max_step=2.0)
    x, y, theta = sol.y[:, -1]
    return np.array([x, y, theta, np.polynomial.polynomial.polyval(length, coeffs)])


def paper_fan(n=61):
    thetas = np.linspace(-0.2, 1.0, n)
    goals = np.column_stack([np.full(n, 130.0), np.full(n, 160.0), thetas, np.full(n, 0.008)])
    return np.tile(PAPER_START, (n, 1)), goals


def assert_meets_goal(result, goal, tol_mm=1e-9, tol_rad=1e-9):
    assert result.success, result.message
    end = integrate_dop853(result.path.start, result.coeffs, result.length)
    assert np.hypot(end[0] - goal[0], end[1] - goal[1]) <= tol_mm
    assert abs(wrap_angle(end[2] - goal[2])) <= tol_rad
    assert abs(end[3] - goal[3]) <= 1e-12


def test_the_cubic_meets_all_four_end_constraints_to_1e9_over_the_paper_fan():
    starts, goals = paper_fan()
    results = solve_cubic_batch(starts, goals)
    for result, goal in zip(results, goals):
        assert_meets_goal(result, goal)
        assert result.length > 0 and len(result.coeffs) == 4 and result.coeffs[0] == 0.008


def test_batch_and_single_solves_agree():
    starts, goals = paper_fan(7)
    batch = solve_cubic_batch(starts, goals)
    for i in range(7):
        single = solve_cubic(starts[i], goals[i])
        assert np.allclose(single.coeffs, batch[i].coeffs, rtol=1e-9, atol=1e-15)
        assert single.length == pytest.approx(batch[i].length, rel=1e-12)


def test_the_batch_as_arrays_is_the_list_of_results():
    starts, goals = paper_fan(7)
    goals[3, :2] = starts[3, :2]  # one coincident problem in the batch
    batch = solve_cubic_arrays(starts, goals)
    results = solve_cubic_batch(starts, goals)
    assert batch.success.tolist() == [r.success for r in results] == [True] * 3 + [False] + [True] * 3
    assert batch.status[3] == COINCIDENT and np.all(batch.residual[3] == np.inf)
    for i, r in enumerate(results):
        assert np.array_equal(batch.coeffs[i], r.coeffs) and batch.length[i] == r.length and batch.nit[i] == r.nit
    max_k, max_dk = batch.curvature_bounds()
    assert list(zip(max_k, max_dk)) == [r.curvature_bounds() for r in results]


def test_wide_turns_all_converge_in_a_few_newton_steps():
    # 3000 seeded goals 40-150 mm away, start and arrival headings each within 1.2 rad of the
    # chord, end curvatures within 0.01 /mm. Armijo's test on a chord-weighted residual left 14
    # of them stalled and the batch needed 10 iterations on average.
    rng = np.random.default_rng(3)
    n = 3000
    chord, d = rng.uniform(-np.pi, np.pi, n), rng.uniform(40.0, 150.0, n)
    starts = np.column_stack([np.zeros(n), np.zeros(n), chord + rng.uniform(-1.2, 1.2, n), rng.uniform(-0.01, 0.01, n)])
    goals = np.column_stack([d * np.cos(chord), d * np.sin(chord), chord + rng.uniform(-1.2, 1.2, n),
                             rng.uniform(-0.01, 0.01, n)])
    batch = solve_cubic_arrays(starts, goals)
    assert batch.success.all()
    assert np.abs(batch.residual[:, :2]).max() <= 1e-10
    assert batch.nit.mean() <= 5.0
    assert batch.nit.max() <= 12


def test_the_papers_fixed_gain_update_also_converges():
    goal = (130.0, 160.0, 0.5, 0.008)
    result = solve_cubic(PAPER_START, goal, gain=0.5)
    assert_meets_goal(result, goal)
    assert result.nit > solve_cubic(PAPER_START, goal).nit  # damping costs iterations


bounded = st.floats(-1.0, 1.0)


@settings(max_examples=60, deadline=None)
@given(k0=st.floats(-0.01, 0.01), a=bounded, b=bounded, c=bounded,
       length=st.floats(20.0, 200.0), theta0=st.floats(-np.pi, np.pi))
def test_goals_reached_by_bounded_cubics_are_solved_to_tolerance(k0, a, b, c, length, theta0):
    # coefficients scaled so that |kappa| stays below about 0.04 /mm along the path
    coeffs = np.array([k0, 0.01 * a / length, 0.01 * b / length**2, 0.01 * c / length**3])
    true_path = CurvaturePath((10.0, -5.0, theta0), coeffs, length)
    goal = integrate_dop853((10.0, -5.0, theta0), coeffs, length)
    result = solve_cubic((10.0, -5.0, theta0, k0), goal)
    assert_meets_goal(result, goal)
    assert result.length == pytest.approx(length, rel=1e-6)  # the gentle spiral is unique
    assert np.allclose(true_path.end_state(), goal, atol=1e-9)


def test_exact_curvature_bounds_dominate_dense_samples_and_are_attained():
    starts, goals = paper_fan(9)
    for result in solve_cubic_batch(starts, goals):
        max_k, max_dk = result.curvature_bounds()
        samples = result.sample(0.01)
        assert np.abs(samples.kappa).max() <= max_k + 1e-15
        assert np.abs(samples.dkappa_ds).max() <= max_dk + 1e-15
        assert np.abs(samples.kappa).max() >= max_k - 1e-8  # attained within the sampling error
        assert np.abs(samples.dkappa_ds).max() >= max_dk - 1e-8


def reference_max_abs_on(poly, length):
    """The former scalar bound, one polynomial at a time: max |p| over the ends and the real
    roots of p' inside (0, length) from numpy's polyroots."""
    candidates = [0.0, length]
    deriv = polyder(poly)
    if np.any(deriv != 0):
        roots = np.polynomial.polynomial.polyroots(np.trim_zeros(deriv, "b"))
        real = roots.real[np.abs(roots.imag) <= 1e-9 * max(1.0, length)]
        candidates.extend(real[(real > 0) & (real < length)])
    return float(np.max(np.abs(polyval(poly, np.array(candidates)))))


def term_scale(poly, length):
    """sum_k |p_k| S^k: the size of the terms summed to evaluate p on [0, S], so the scale of
    its rounding error (values 1e-15 apart relative to it are the same to rounding)."""
    return float(np.sum(np.abs(poly) * length ** np.arange(len(poly))))


def assert_bounds_are_exact(coeffs, lengths, n_samples=100_000):
    """Batched bounds: equal to the scalar reference to 1e-15 of the term scale, never below a
    dense sampling of [0, S] and above it by no more than the sampling error max|p''| h^2 / 8."""
    max_k, max_dk = curvature_bounds_batch(coeffs, lengths)
    for c, S, bounds in zip(coeffs, lengths, zip(max_k, max_dk)):
        s = np.linspace(0.0, S, n_samples)
        for poly, bound in zip((c, polyder(c)), bounds):
            scale = term_scale(poly, S)
            assert abs(bound - reference_max_abs_on(poly, S)) <= 1e-15 * scale
            sampled = np.abs(polyval(poly, s)).max()
            curvature2 = term_scale(polyder(polyder(poly)), S) if len(poly) > 2 else 0.0
            assert sampled - 1e-15 * scale <= bound <= sampled + curvature2 * (s[1] ** 2) / 8 + 1e-15 * scale


def test_batched_curvature_bounds_are_exact_over_the_paper_fan():
    starts, goals = paper_fan()
    results = solve_cubic_batch(starts, goals)
    coeffs = np.array([r.coeffs for r in results])
    lengths = np.array([r.length for r in results])
    assert_bounds_are_exact(coeffs, lengths)
    max_k, max_dk = curvature_bounds_batch(coeffs, lengths)
    assert [r.curvature_bounds() for r in results] == list(zip(max_k, max_dk))  # one implementation


unit_coeff = st.one_of(st.just(0.0), st.floats(1e-6, 1.0), st.floats(-1.0, -1e-6))


@settings(max_examples=40, deadline=None)
@given(data=st.data(), order=st.integers(3, 9), rows=st.integers(1, 6))
def test_batched_bounds_are_exact_for_random_polynomials_of_orders_3_to_9(data, order, rows):
    # kappa(S u) = 0.05 sum_k a_k u^k with a_k in [-1, 1], some exactly 0 (a lower degree)
    a = np.array(data.draw(st.lists(st.lists(unit_coeff, min_size=order + 1, max_size=order + 1),
                                    min_size=rows, max_size=rows)))
    lengths = np.array(data.draw(st.lists(st.floats(0.01, 1000.0), min_size=rows, max_size=rows)))
    coeffs = 0.05 * a / lengths[:, None] ** np.arange(order + 1)
    assert_bounds_are_exact(coeffs, lengths)


def test_a_negligible_leading_coefficient_lowers_the_degree():
    base = np.array([0.01, -0.03, 0.05, 0.0, 0.02, 0.0])  # in u = s / S
    lengths = np.array([50.0, 50.0, 50.0])
    a = np.tile(base, (3, 1))
    a[:, 5] = [0.0, 1e-300, 1e-20]
    coeffs = a / lengths[:, None] ** np.arange(6)
    max_k, max_dk = curvature_bounds_batch(coeffs, lengths)
    s = np.linspace(0.0, 50.0, 100_001)
    for c, k, dk in zip(coeffs, max_k, max_dk):
        assert k == pytest.approx(np.abs(polyval(c, s)).max(), rel=1e-9)
        assert dk == pytest.approx(np.abs(polyval(polyder(c), s)).max(), rel=1e-9)


def test_samples_match_the_end_state_and_the_integrator():
    result = solve_cubic(PAPER_START, (130.0, 160.0, 0.3, 0.008))
    samples = result.sample(0.5)
    assert np.diff(samples.s).max() <= 0.5 + 1e-12
    end = integrate_dop853(result.path.start, result.coeffs, result.length)
    assert np.hypot(samples.x[-1] - end[0], samples.y[-1] - end[1]) <= 1e-9
    mid = len(samples.s) // 2
    mid_state = integrate_dop853(result.path.start, result.coeffs, samples.s[mid])
    assert np.hypot(samples.x[mid] - mid_state[0], samples.y[mid] - mid_state[1]) <= 1e-9


@pytest.mark.parametrize("goal, status", [
    ((60.0, 60.0, 1.0, 0.0), COINCIDENT),
    ((np.nan, 60.0, 1.0, 0.0), NOT_FINITE),
    ((np.inf, 60.0, 1.0, 0.0), NOT_FINITE),
])
def test_degenerate_goals_fail_at_once_with_a_reason(goal, status):
    result = solve_cubic(PAPER_START, goal)
    assert not result.success and result.status == status and result.nit == 0
    assert result.message


@pytest.mark.parametrize("goal", [
    (0.0, 0.0, 0.0, 0.0),  # behind the start
    (61.0, 61.0, -2.0, 0.0),  # 1.4 mm away with a 2.8 rad turn
    (160.0, 60.0, 0.7, 0.9),  # arrival curvature of 0.9 /mm
])
def test_unreachable_goals_stop_with_success_false_never_nan_or_nonpositive_length(goal):
    result = solve_cubic(PAPER_START, goal)
    if result.success:  # a converged answer must then be genuinely right
        assert_meets_goal(result, goal)
    else:
        assert result.message and result.nit <= 60
    assert np.all(np.isfinite(result.coeffs)) and result.length > 0

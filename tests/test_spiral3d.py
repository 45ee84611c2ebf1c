"""The cubic 3-D spiral (planner.spiral3d): the 2-D spiral in its plane, and genuinely 3-D queries."""

import numpy as np
import pytest

from planner import InputError
from planner.spiral import initial_guess, solve_cubic
from planner.spiral3d import (COINCIDENT, REVERSED, initial_guess_3d, solve_cubic3d, solve_cubic3d_arrays)
from planner.synthetic3d import random_frames_about, random_spiral3d_queries
from tests.test_path3d import integrate_dop853


def frames(seed, count):
    rng = np.random.default_rng(seed)
    T = rng.normal(size=(count, 3))
    return random_frames_about(T / np.linalg.norm(T, axis=1, keepdims=True), rng)


START_FRAMES = [np.eye(3), np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]), *frames(7, 3)]
PLANAR = [((0.0, 0.0, 0.0, 0.008), (70.0, 100.0, 0.5, 0.008)),
          ((0.0, 0.0, 0.0, 0.0), (80.0, -20.0, -0.6, 0.0)),
          ((0.0, 0.0, 0.0, -0.004), (60.0, 10.0, 0.3, 0.006))]


@pytest.mark.parametrize("R0", START_FRAMES, ids=["identity", "z-along", "oblique1", "oblique2", "oblique3"])
def test_in_the_T0_N1_plane_with_kappa2_zero_the_3d_solve_is_the_2d_cubic(R0):
    p0 = np.array([-30.0, 12.0, 55.0])
    T0, N1 = R0[:, 0], R0[:, 1]
    for start, goal in PLANAR:
        flat = solve_cubic(start, goal)
        assert flat.success
        x, y, theta, kappa = goal
        result = solve_cubic3d(p0, R0, [start[3], 0.0], p0 + x * T0 + y * N1, np.cos(theta) * T0 + np.sin(theta) * N1,
                               [kappa, 0.0])
        assert result.success, result.message
        scale = result.length ** np.arange(1.0, 5.0)  # compare c_i S^(i+1): each a turning angle [rad]
        assert np.abs((result.coeffs1 - flat.coeffs) * scale).max() <= 1e-9 * np.abs(flat.coeffs * scale).max()
        assert np.abs(result.coeffs2 * scale).max() <= 1e-9 * np.abs(flat.coeffs * scale).max()
        assert abs(result.length - flat.length) <= 1e-9


def test_newton_from_an_out_of_plane_guess_converges_to_the_2d_cubic():
    """3-D Newton, not just the 2-D guess: start from the 2-D solver's own (Nagy-Kelly) guess
    with its curvature turned 0.3 rad out of the plane."""
    R0, p0 = START_FRAMES[4], np.array([5.0, 5.0, 5.0])
    T0, N1 = R0[:, 0], R0[:, 1]
    for start, goal in PLANAR:
        flat = solve_cubic(start, goal)
        x, y, theta, kappa = goal
        coeffs, S = initial_guess(np.array([start]), np.array([goal]))
        guess = (np.cos(0.3) * coeffs, np.sin(0.3) * coeffs, S)
        batch = solve_cubic3d_arrays(p0[None], R0[None], [[start[3], 0.0]], (p0 + x * T0 + y * N1)[None],
                                     (np.cos(theta) * T0 + np.sin(theta) * N1)[None], [[kappa, 0.0]], guess=guess)
        assert batch.success[0] and batch.nit[0] >= 3
        scale = batch.length[0] ** np.arange(1.0, 5.0)
        assert np.abs((batch.coeffs1[0] - flat.coeffs) * scale).max() <= 1e-9 * np.abs(flat.coeffs * scale).max()
        assert np.abs(batch.coeffs2[0] * scale).max() <= 1e-9 * np.abs(flat.coeffs * scale).max()
        assert abs(batch.length[0] - flat.length) <= 1e-9


def test_the_initial_guess_of_a_planar_problem_is_its_answer():
    R0 = START_FRAMES[2]
    p0 = np.zeros(3)
    start, goal = PLANAR[0]
    flat = solve_cubic(start, goal)
    x, y, theta, kappa = goal
    # the 2-D plane's normal may point either way: the guess must still map kappa onto N1
    c1, c2, S = initial_guess_3d(p0[None], R0[None], np.array([[start[3], 0.0]]), (x * R0[:, 0] + y * R0[:, 1])[None],
                                 (np.cos(theta) * R0[:, 0] + np.sin(theta) * R0[:, 1])[None], np.array([[kappa, 0.0]]))
    assert np.allclose(c1[0], flat.coeffs, rtol=1e-12, atol=0) and np.abs(c2).max() <= 1e-18
    assert S[0] == pytest.approx(flat.length, rel=1e-14)


def assert_meets_all_seven(result, goal_p, goal_T, goal_kappa, tol=1e-9):
    p, R = integrate_dop853(result.path.p0, result.path.R0, result.coeffs1, result.coeffs2, result.length)
    goal_T = np.asarray(goal_T) / np.linalg.norm(goal_T)
    assert np.abs(p - goal_p).max() <= tol
    assert np.linalg.norm(np.cross(R[:, 0], goal_T)) <= tol and R[:, 0] @ goal_T > 0
    k_end = result.path.kappa(result.length)[0]
    assert np.abs(k_end - goal_kappa).max() <= 1e-12


def test_a_genuinely_3d_query_meets_all_seven_constraints_with_both_curvatures():
    p0, R0 = np.array([20.0, -40.0, 60.0]), START_FRAMES[3]
    goal_p = p0 + 70.0 * R0[:, 0] + 15.0 * R0[:, 1] - 20.0 * R0[:, 2]
    goal_T = R0 @ [0.8, -0.3, 0.4]
    start_kappa, goal_kappa = [0.002, -0.001], [-0.003, 0.004]
    result = solve_cubic3d(p0, R0, start_kappa, goal_p, goal_T, goal_kappa)
    assert result.success, result.message
    assert np.abs(result.residual).max() <= 1e-10
    assert_meets_all_seven(result, goal_p, goal_T, goal_kappa)
    assert np.abs(result.coeffs2[1:] * result.length ** np.arange(2.0, 5.0)).max() > 1e-2  # kappa2 bends it
    assert result.coeffs1[0] == 0.002 and result.coeffs2[0] == -0.001


def test_at_least_95_percent_of_well_posed_deep_brain_queries_converge():
    queries = random_spiral3d_queries(300, seed=11, kappa_max=0.004)
    batch = solve_cubic3d_arrays(*queries)
    assert batch.success.mean() >= 0.95
    ok = np.flatnonzero(batch.success)
    assert np.abs(batch.residual[ok, :3]).max() <= 1e-10 and np.abs(batch.residual[ok, 3:5]).max() <= 1e-11
    for i in ok[:3]:  # the residual is the truth: an independent integrator agrees
        assert_meets_all_seven(batch.results()[i], queries[3][i], queries[4][i], queries[5][i])


def test_batch_and_single_solves_agree_and_a_coincident_goal_is_a_status():
    queries = [np.array(a[:6]) for a in random_spiral3d_queries(6, seed=2)]
    queries[3][2] = queries[0][2]  # row 2: goal at the start
    batch = solve_cubic3d_arrays(*queries)
    assert batch.status[2] == COINCIDENT and not batch.success[2] and np.all(batch.residual[2] == np.inf)
    for i in (0, 1, 3, 4, 5):
        single = solve_cubic3d(*(a[i] for a in queries))
        assert single.success and batch.success[i]
        assert np.allclose(single.coeffs1, batch.coeffs1[i], rtol=1e-9, atol=1e-15)
        assert np.allclose(single.coeffs2, batch.coeffs2[i], rtol=1e-9, atol=1e-15)
        assert single.length == pytest.approx(batch.length[i], rel=1e-12)
    max_k, max_dk = batch.curvature_bounds()
    assert (max_k[0], max_dk[0]) == batch.results()[0].curvature_bounds()


def test_a_u_turn_is_met_with_the_goal_tangent_not_its_reverse():
    p0, R0 = np.zeros(3), np.eye(3)
    result = solve_cubic3d(p0, R0, [0.0, 0.0], [60.0, 5.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0])
    if result.status == REVERSED or not result.success:
        assert not result.success
    else:
        assert_meets_all_seven(result, [60.0, 5.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0])


GOOD = dict(start_p=[0.0, 0.0, 0.0], start_R=np.eye(3), start_kappa=[0.0, 0.0], goal_p=[60.0, 10.0, 5.0],
            goal_T=[1.0, 0.2, 0.0], goal_kappa=[0.0, 0.0])


@pytest.mark.parametrize("change, words", [
    (dict(start_R=[[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "orthonormal"),
    (dict(goal_p=[60.0, np.nan, 5.0]), "NaN"),
    (dict(start_kappa=[np.inf, 0.0]), "NaN or infinite"),
    (dict(goal_T=[0.0, 0.0, 0.0]), "zero-length"),
    (dict(goal_kappa=[0.0]), "kappa1, kappa2"),
])
def test_bad_queries_raise_one_line_input_errors(change, words):
    with pytest.raises(InputError) as err:
        solve_cubic3d(**(GOOD | change))
    assert words in str(err.value) and "\n" not in str(err.value)
    batch_args = {k: np.asarray(v, float)[None] for k, v in (GOOD | change).items()}
    with pytest.raises(InputError):
        solve_cubic3d_arrays(**batch_args)

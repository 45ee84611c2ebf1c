"""The 3-D path model of issue 11 (planner.path3d) against an independent integrator."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from planner import InputError
from planner import path3d
from planner.curvature_path import CurvaturePath
from planner.path3d import (CurvaturePath3D, curvature_bounds_3d_batch, end_state_and_jacobian_3d, hat,
                            positions_and_jacobian, residual_and_jacobian_3d, sample_batch_3d,
                            sample_poses_batch)
from planner.synthetic3d import random_frames_about

# A 150 mm path whose |kappa| reaches 0.015 /mm, twisting out of its start plane.
C1 = np.array([0.01, 2e-4, -3e-6, 1e-8])
C2 = np.array([-0.005, -1e-4, 2e-6, -5e-9])
S = 150.0
P0 = np.array([10.0, -20.0, 30.0])


def oblique_frame(seed=3):
    rng = np.random.default_rng(seed)
    T = rng.normal(size=(1, 3))
    return random_frames_about(T / np.linalg.norm(T), rng)[0]


R0 = oblique_frame()


def integrate_dop853(p0, R0, c1, c2, S):
    """(p(S), R(S)) of the frame equations dp/ds = T, R' = R hat(0, -kappa2, kappa1) by DOP853
    at rtol 1e-13 (steps capped at 1 mm)."""
    def rhs(s, y):
        k1, k2 = np.polynomial.polynomial.polyval(s, c1), np.polynomial.polynomial.polyval(s, c2)
        R = y[3:].reshape(3, 3)
        return np.concatenate([R[:, 0], (R @ hat([0.0, -k2, k1])).ravel()])

    sol = solve_ivp(rhs, (0.0, S), np.concatenate([p0, R0.ravel()]), method="DOP853", rtol=1e-13, atol=1e-13,
                    max_step=1.0)
    return sol.y[:3, -1], sol.y[3:, -1].reshape(3, 3)


def end(c1=C1, c2=C2, length=S):
    return end_state_and_jacobian_3d(P0[None], R0[None], np.atleast_2d(c1), np.atleast_2d(c2),
                                     np.atleast_1d(length))


def test_the_end_pose_matches_dop853_to_1e9_mm_and_the_step_is_converged(monkeypatch):
    path = CurvaturePath3D(P0, R0, C1, C2, S)
    assert path.curvature_bounds()[0] == pytest.approx(0.0151, abs=1e-4)
    p_ref, R_ref = integrate_dop853(P0, R0, C1, C2, S)
    e = end()
    assert np.abs(e.p[0] - p_ref).max() <= 1e-9
    assert np.abs(e.R[0] - R_ref).max() <= 1e-11
    monkeypatch.setattr(path3d, "STEP_MM", path3d.STEP_MM / 2)
    assert np.abs(end().p[0] - e.p[0]).max() <= 1e-9  # halving the step changes nothing that matters


def test_frames_stay_orthonormal_and_dp_ds_is_the_sampled_tangent():
    samples = CurvaturePath3D(P0, R0, C1, C2, S).sample(0.1)
    R = samples.R
    assert np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max() <= 1e-12
    assert np.abs(np.linalg.det(R) - 1).max() <= 1e-12
    # central differences of p against T: error ds² |kappa|² / 6 ~ 4e-7 here
    dp_ds = (samples.p[2:] - samples.p[:-2]) / (samples.s[2:] - samples.s[:-2])[:, None]
    assert np.abs(dp_ds - samples.T[1:-1]).max() <= 1e-6
    # and dT/ds = kappa1 N1 + kappa2 N2
    dT_ds = (samples.T[2:] - samples.T[:-2]) / (samples.s[2:] - samples.s[:-2])[:, None]
    expected = samples.kappa1[1:-1, None] * R[1:-1, :, 1] + samples.kappa2[1:-1, None] * R[1:-1, :, 2]
    assert np.abs(dT_ds - expected).max() <= 1e-7


def test_sampling_ends_exactly_at_S_within_the_spacing_and_at_the_end_state():
    path = CurvaturePath3D(P0, R0, C1, C2, S - 0.37)
    samples = path.sample(0.5)
    assert samples.s[0] == 0.0 and samples.s[-1] == path.length
    assert np.diff(samples.s).max() <= 0.5 and np.all(np.diff(samples.s) > 0)
    p_end, R_end = path.end_state()
    assert np.abs(samples.p[-1] - p_end).max() <= 1e-12 and np.abs(samples.R[-1] - R_end).max() <= 1e-14
    assert np.array_equal(samples.p[0], P0) and np.array_equal(samples.R[0], R0)
    assert np.allclose(path.kappa(path.length), [[np.polyval(C1[::-1], path.length), np.polyval(C2[::-1], path.length)]])


def test_batched_samples_are_each_paths_own_samples():
    c1 = np.array([C1, 0.5 * C1, -C1])
    c2 = np.array([C2, 0 * C2, 2 * C2])
    lengths = np.array([150.0, 61.3, 0.7])
    s, p, R = sample_batch_3d(np.tile(P0, (3, 1)), np.tile(R0, (3, 1, 1)), c1, c2, lengths, 0.5)
    for b in range(3):
        own = CurvaturePath3D(P0, R0, c1[b], c2[b], lengths[b]).sample(0.5)
        n = len(own.s)
        assert np.array_equal(s[b, :n], own.s) and np.all(s[b, n:] == lengths[b])
        assert np.abs(p[b, :n] - own.p).max() <= 1e-11 and np.abs(R[b, :n] - own.R).max() <= 1e-13
        assert np.abs(p[b, n - 1 :] - own.p[-1]).max() <= 1e-11


def test_with_kappa2_zero_the_path_is_the_2d_path_in_the_T0_N1_plane():
    c1 = np.array([0.004, 3e-4, -4e-6, 1e-8])
    samples = CurvaturePath3D(P0, R0, c1, [0.0], 120.0).sample(1.0)
    flat = CurvaturePath((0.0, 0.0, 0.0), c1, 120.0).sample(1.0)
    d = samples.p - P0
    assert np.abs(d @ R0[:, 2]).max() <= 1e-12  # stays in the plane
    assert np.abs(d @ R0[:, 0] - flat.x).max() <= 1e-10
    assert np.abs(d @ R0[:, 1] - flat.y).max() <= 1e-10
    assert np.abs(samples.T @ R0[:, 1] - np.sin(flat.theta)).max() <= 1e-12


def central_differences(fun, z, steps):
    cols = []
    for i, h in enumerate(steps):
        dz = np.zeros_like(z)
        dz[i] = h
        cols.append((fun(z + dz) - fun(z - dz)) / (2 * h))
    return np.stack(cols, axis=-1)


Z = np.concatenate([C1[1:], C2[1:], [S - 0.3]])  # S off the 1 mm grid, so S +- h keeps the step count
FD_STEPS = 1e-5 * np.concatenate([(S ** -np.arange(2.0, 5.0),) * 2, [[1.0]]], axis=None)


def split(z):
    return np.r_[C1[0], z[0:3]][None], np.r_[C2[0], z[3:6]][None], z[6:7]


def assert_close_relative(analytic, numeric, rtol=1e-6):
    scale = np.abs(numeric).max(axis=tuple(range(numeric.ndim - 1)))  # per column of z
    assert np.all(np.abs(analytic - numeric).max(axis=tuple(range(numeric.ndim - 1))) <= rtol * scale)


def test_end_jacobians_match_central_differences():
    e = end(*split(Z))

    def rotation_vector(z):  # vee(R(z) R(Z)^T - I), to first order the world rotation phi
        D = end(*split(z)).R[0] @ e.R[0].T
        return np.array([D[2, 1], D[0, 2], D[1, 0]])

    assert_close_relative(e.dp_dz[0], central_differences(lambda z: end(*split(z)).p[0], Z, FD_STEPS))
    assert_close_relative(e.dphi_dz[0], central_differences(rotation_vector, Z, FD_STEPS))


def test_the_seven_residuals_jacobian_matches_central_differences():
    goal = (np.array([[100.0, 0.0, 50.0]]), np.array([[0.6, 0.0, 0.8]]), np.array([[0.001, -0.002]]))

    def residual(z):
        return residual_and_jacobian_3d(P0[None], R0[None], *split(z), *goal)[0][0]

    r, J, alignment = residual_and_jacobian_3d(P0[None], R0[None], *split(Z), *goal)
    assert r.shape == (1, 7) and J.shape == (1, 7, 7) and alignment.shape == (1,)
    assert_close_relative(J[0], central_differences(residual, Z, FD_STEPS))


def test_positions_jacobian_matches_central_differences_and_the_end_state():
    M = 30
    p, J = positions_and_jacobian(P0[None], R0[None], *split(Z), M)
    assert p.shape == (1, M + 1, 3) and J.shape == (1, M + 1, 3, 7)
    assert_close_relative(J[0], central_differences(lambda z: positions_and_jacobian(P0[None], R0[None], *split(z), M)[0][0],
                                                    Z, FD_STEPS))
    e = end(*split(Z))
    assert np.abs(p[0, -1] - e.p[0]).max() <= 1e-12
    assert_close_relative(J[0, -1], e.dp_dz[0], rtol=1e-12)
    s = Z[6] * np.arange(M + 1) / M
    p_s, _ = sample_poses_batch(P0[None], R0[None], *split(Z)[:2], s[None])
    assert np.abs(p_s - p).max() <= 1e-11


def test_curvature_bounds_are_the_dense_maximum_from_above_within_1e9():
    rng = np.random.default_rng(5)
    B, order = 40, 5
    lengths = rng.uniform(20.0, 150.0, B)
    scale = 0.02 / lengths[:, None] ** np.arange(order + 1)  # every term up to 0.02 /mm
    c1, c2 = rng.uniform(-1, 1, (B, order + 1)) * scale, rng.uniform(-1, 1, (B, order + 1)) * scale
    c2[:5] = 0.0  # planar rows too
    max_k, max_dk = curvature_bounds_3d_batch(c1, c2, lengths)
    for b in range(B):
        s = np.linspace(0.0, lengths[b], 200_001)
        k1, k2 = np.polynomial.polynomial.polyval(s, c1[b]), np.polynomial.polynomial.polyval(s, c2[b])
        dk1 = np.polynomial.polynomial.polyval(s, np.polynomial.polynomial.polyder(c1[b]))
        dk2 = np.polynomial.polynomial.polyval(s, np.polynomial.polynomial.polyder(c2[b]))
        for bound, sampled in ((max_k[b], np.hypot(k1, k2).max()), (max_dk[b], np.hypot(dk1, dk2).max())):
            assert sampled - 1e-15 <= bound <= sampled + 1e-9
    path = CurvaturePath3D(P0, R0, c1[0], c2[0], lengths[0])
    assert path.curvature_bounds() == (max_k[0], max_dk[0]) and path.order == order


@pytest.mark.parametrize("change, words", [
    (dict(R0=np.diag([1.0, 1.0, 1.001])), "orthonormal"),
    (dict(R0=np.diag([1.0, 1.0, -1.0])), "right-handed"),
    (dict(p0=[0.0, np.nan, 0.0]), "NaN"),
    (dict(R0=np.full((3, 3), np.nan)), "NaN"),
    (dict(length=-1.0), "length"),
    (dict(coeffs1=[0.0, np.inf]), "finite"),
])
def test_bad_paths_raise_one_line_input_errors(change, words):
    args = dict(p0=P0, R0=R0, coeffs1=C1, coeffs2=C2, length=S) | change
    with pytest.raises(InputError) as err:
        CurvaturePath3D(**args)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_a_frame_with_a_huge_entry_is_refused_without_an_overflow_warning():
    import warnings

    from planner.errors import InputError
    from planner.path3d import check_frame

    R = np.eye(3)
    R[0, 1] = 1e300
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InputError, match="an entry 1e.300 beyond .-1"):
            check_frame(R)

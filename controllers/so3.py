"""Rotations for the 3-D probe (plain numpy): a frame R = [T N1 N2] (columns, world frame) and
its unit quaternion (w, x, y, z), Hamilton convention, mapping body to world vectors. A body
rate w [rad per unit] gives R' = R hat(w) and q' = q (x) (0, w) / 2."""

import math

import numpy as np


def hat(w) -> np.ndarray:
    """The skew matrix of w (3,): hat(w) @ x = w x x."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def exp_so3(w) -> np.ndarray:
    """exp(hat(w)) by Rodrigues' formula, with the series near zero."""
    w = np.asarray(w, float)
    th = float(np.linalg.norm(w))
    K = hat(w)
    if th < 1e-6:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + (math.sin(th) / th) * K + ((1 - math.cos(th)) / th**2) * (K @ K)


def log_so3(R) -> np.ndarray:
    """The rotation vector w (3,) with exp_so3(w) = R (angles below pi)."""
    c = min(max((np.trace(R) - 1) / 2, -1.0), 1.0)
    th = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2
    return v if th < 1e-6 else v * (th / math.sin(th))


def quat_to_matrix(q) -> np.ndarray:
    """R (3, 3) of the quaternion q = (w, x, y, z), normalised first."""
    w, x, y, z = (float(c) for c in q)  # floats: numpy scalars are slow
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def quats_to_matrices(q) -> np.ndarray:
    """quat_to_matrix for an array of quaternions (n, 4) -> (n, 3, 3)."""
    q = np.asarray(q, float)
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)


def matrix_to_quat(R) -> np.ndarray:
    """The unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    if tr > 0:
        s = 2 * math.sqrt(tr + 1)
        q = [s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * math.sqrt(1 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0] * 4
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = s / 4
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.array(q)
    return q if q[0] >= 0 else -q


def quat_multiply(a, b) -> tuple[float, float, float, float]:
    """The Hamilton product a (x) b of two quaternions (w, x, y, z), as plain floats."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def quat_exp(w) -> tuple[float, float, float, float]:
    """The unit quaternion of the rotation vector w (3,) [rad]."""
    th = math.sqrt(sum(float(c) * float(c) for c in w))
    if th < 1e-12:
        return (1.0, 0.5 * w[0], 0.5 * w[1], 0.5 * w[2])
    s = math.sin(th / 2) / th
    return (math.cos(th / 2), s * w[0], s * w[1], s * w[2])


def rmf_rate(kappa1: float, kappa2: float) -> tuple[float, float, float]:
    """Body rate per unit arc length [rad/mm] of the rotation-minimising frame (no axial twist):
    w = (0, -kappa2, kappa1), so that dT/ds = kappa1 N1 + kappa2 N2, dN1/ds = -kappa1 T,
    dN2/ds = -kappa2 T (the path model of issue 11)."""
    return (0.0, -kappa2, kappa1)


def rmf_step(turn1: float, turn2: float) -> np.ndarray:
    """exp(hat(w)) for the RMF rotation w = (0, -turn2, turn1) [rad] (kappa1 ds, kappa2 ds), in
    closed form: a rotation by |w| about the body axis (0, -turn2, turn1) / |w|."""
    th2 = turn1 * turn1 + turn2 * turn2
    if th2 < 1e-8:  # the series, exact to ~th^4 / 120 where the quotients would cancel
        s, c1 = 1 - th2 / 6, 0.5 - th2 / 24
    else:
        th = math.sqrt(th2)
        s, c1 = math.sin(th) / th, (1 - math.cos(th)) / th2
    # hat(w) = [[0, -t1, -t2], [t1, 0, 0], [t2, 0, 0]], hat(w)^2 = [[-th2, 0, 0], [0, -t1², -t1 t2], [0, -t1 t2, -t2²]]
    return np.array([[1 - c1 * th2, -s * turn1, -s * turn2],
                     [s * turn1, 1 - c1 * turn1 * turn1, -c1 * turn1 * turn2],
                     [s * turn2, -c1 * turn1 * turn2, 1 - c1 * turn2 * turn2]])

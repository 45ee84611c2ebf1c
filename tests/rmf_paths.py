"""Reference 3-D paths for the 3-D loop's tests and benchmark, until planner plan3d's own sampler
exists: the rotation-minimising-frame ODE of issue 11 integrated for polynomial kappa1(s),
kappa2(s) (coefficients in ascending powers of s [mm])."""

import numpy as np
from numpy.polynomial import polynomial as P
from scipy.integrate import solve_ivp

from controllers.reference3d import PathReference3D


def rmf_samples(coeffs1, coeffs2, length_mm: float, p0=(0.0, 0.0, 0.0), R0=np.eye(3), ds_mm: float = 0.5):
    """(s, p, R, kappa1, kappa2) every ds_mm along dp/ds = T, dT/ds = k1 N1 + k2 N2,
    dN1/ds = -k1 T, dN2/ds = -k2 T from (p0, R0 = [T N1 N2]), integrated to 1e-12."""

    def rhs(s, y):
        k1, k2 = P.polyval(s, coeffs1), P.polyval(s, coeffs2)
        T, N1, N2 = y[3:6], y[6:9], y[9:12]
        return np.concatenate([T, k1 * N1 + k2 * N2, -k1 * T, -k2 * T])

    n = int(np.ceil(length_mm / ds_mm)) + 1
    s = np.linspace(0.0, length_mm, n)
    R0 = np.asarray(R0, float)
    y0 = np.concatenate([p0, R0[:, 0], R0[:, 1], R0[:, 2]])
    sol = solve_ivp(rhs, (0.0, length_mm), y0, t_eval=s, method="DOP853", rtol=1e-12, atol=1e-12)
    y = sol.y.T
    R = np.stack([y[:, 3:6], y[:, 6:9], y[:, 9:12]], axis=2)
    return s, y[:, :3], R, P.polyval(s, coeffs1), P.polyval(s, coeffs2)


def rmf_reference(coeffs1, coeffs2, length_mm: float, **kwargs) -> PathReference3D:
    return PathReference3D(*rmf_samples(coeffs1, coeffs2, length_mm, **kwargs))


# A genuinely 3-D path: the curvature vector turns through ~80 deg in the frame (torsion up to
# ~0.04 /mm), |kappa| 0.0036 to 0.0060 /mm, within the tracking margin kappa_max (1 - u) / (1 + u);
# the centreline leaves its best-fitting plane by ~0.5 mm.
TWISTED = dict(coeffs1=(0.0045, -1.08e-4, 0.0), coeffs2=(0.0, 1.62e-4, -1.35e-6), length_mm=80.0,
               p0=(50.0, 60.0, 40.0))

"""The 3-D probe tip as a Drake system: the tip frame R = [T N1 N2] is carried along the
insertion as a rotation-minimising frame (no axial twist) whose curvature vector is set by the
two segment offsets (issue 12; the path model of issue 11).

World frame of the risk volume (NIfTI RAS+ mm); mm, rad, s. State (x, y, z, qw, qx, qy, qz,
delta1, delta2), the quaternion that of R; input the commanded offset rates u (2,) [mm/s]:

    dp/dt = v T,   dq/dt = q (x) (0, w) / 2 with w = v (0, -kappa2, kappa1)   (R' = R hat(w))
    d delta_i/dt = sat(u_i)   (sting_sim.plant.saturated_rate, each offset its own mechanism)
    (kappa1, kappa2) = k_offset (1 + gain_error) (delta1, delta2) + kappa_disturbance

The quaternion is integrated as it is and normalised wherever it is used or output (its norm
moves by the integrator's error only, ~1e-12 a run), so every logged R is a rotation and the
log is kinematically consistent.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import BasicVector, LeafSystem

from controllers.so3 import quat_exp, quat_multiply
from sting_sim.plant import TipParams, saturated_rate

ProbeState3D = namedview("ProbeState3D", ["x", "y", "z", "qw", "qx", "qy", "qz", "delta1", "delta2"])


@dataclass(frozen=True)
class TipParams3D(TipParams):
    """TipParams with the additive curvature disturbance a vector (kappa1, kappa2) [1/mm] in the
    tip's body frame; the gain error (relative) is the same for both offsets."""

    kappa_disturbance: tuple[float, float] = (0.0, 0.0)


def unit(q) -> tuple[float, float, float, float]:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def tangent(q) -> tuple[float, float, float]:
    """T = R e1 of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))


class ProbeTip3D(LeafSystem):
    """The 3-D STING tip. Ports: input "offset_rate_command" (2); outputs "state" (9, unit
    quaternion), "tip_pose" (7: p, q), "offset" (2, the encoders), "curvature" (2, the true
    body-frame kappa), "offset_rate" (2, the applied, saturated rates)."""

    def __init__(self, params: TipParams3D):
        super().__init__()
        self.params = params
        self.DeclareContinuousState(9)
        self._command = self.DeclareVectorInputPort("offset_rate_command", 2)
        xc = {self.xc_ticket()}
        self.DeclareVectorOutputPort("state", 9, self._calc_state, prerequisites_of_calc=xc)
        self.DeclareVectorOutputPort("tip_pose", 7, self._calc_pose, prerequisites_of_calc=xc)
        self.DeclareVectorOutputPort("offset", 2, self._calc_offset, prerequisites_of_calc=xc)
        self.DeclareVectorOutputPort("curvature", 2, self._calc_kappa, prerequisites_of_calc=xc)
        self.DeclareVectorOutputPort("offset_rate", 2, self._calc_rate,
                                     prerequisites_of_calc={self.xc_ticket(), self.all_input_ports_ticket()})

    def curvature_of(self, delta1: float, delta2: float) -> tuple[float, float]:
        """True body-frame curvature (kappa1, kappa2) [1/mm] at the offsets [mm] (each held to
        its range)."""
        p = self.params
        g = p.k_offset * (1 + p.gain_error)
        d1 = min(max(delta1, -p.offset_max), p.offset_max)
        d2 = min(max(delta2, -p.offset_max), p.offset_max)
        return g * d1 + p.kappa_disturbance[0], g * d2 + p.kappa_disturbance[1]

    def applied_rates(self, delta1: float, delta2: float, command) -> tuple[float, float]:
        """The offset rates [mm/s] the two mechanisms deliver (saturated, slowed into the stops)."""
        p = self.params
        return (saturated_rate(delta1, command[0], p.offset_max, p.offset_rate_max),
                saturated_rate(delta2, command[1], p.offset_max, p.offset_rate_max))

    def set_state(self, context, p, q, delta):
        """Position p (3,) [mm], orientation q (w, x, y, z) of R = [T N1 N2], offsets delta (2,) [mm]."""
        context.SetContinuousState(np.concatenate([p, unit(q), delta]))

    def DoCalcTimeDerivatives(self, context, derivatives):
        x = context.get_continuous_state_vector().CopyToVector().tolist()  # floats: numpy scalars are slow
        v = self.params.speed
        q = unit(x[3:7])
        k1, k2 = self.curvature_of(x[7], x[8])
        T = tangent(q)
        dq = quat_multiply(q, (0.0, 0.0, -0.5 * v * k2, 0.5 * v * k1))
        u = self.applied_rates(x[7], x[8], self._command.Eval(context).tolist())
        derivatives.get_mutable_vector().SetFromVector([v * T[0], v * T[1], v * T[2], *dq, *u])

    def _unit_state(self, context) -> np.ndarray:
        x = context.get_continuous_state_vector().CopyToVector()
        x[3:7] = unit(x[3:7].tolist())
        return x

    def _calc_state(self, context, output: BasicVector):
        output.SetFromVector(self._unit_state(context))

    def _calc_pose(self, context, output: BasicVector):
        output.SetFromVector(self._unit_state(context)[:7])

    def _calc_offset(self, context, output: BasicVector):
        output.SetFromVector(context.get_continuous_state_vector().CopyToVector()[7:])

    def _calc_kappa(self, context, output: BasicVector):
        x = context.get_continuous_state_vector().CopyToVector().tolist()
        output.SetFromVector(self.curvature_of(x[7], x[8]))

    def _calc_rate(self, context, output: BasicVector):
        x = context.get_continuous_state_vector().CopyToVector().tolist()
        output.SetFromVector(self.applied_rates(x[7], x[8], self._command.Eval(context).tolist()))


class PoseSensor3D(LeafSystem):
    """Electromagnetic tracking in 3-D: samples the true pose (p, q) every `period_s` and adds
    seeded Gaussian noise, std `noise_mm` on each position axis and `noise_rad` on each axis of a
    body-frame rotation vector (q_measured = q (x) exp(n / 2)). The noise is drawn once from
    `seed`, indexed by sample number, so a run is reproducible."""

    def __init__(self, period_s: float, noise_mm: float, noise_rad: float, seed: int, n_samples: int):
        super().__init__()
        rng = np.random.default_rng(seed)
        self._noise = rng.standard_normal((n_samples + 2, 6)) * ([noise_mm] * 3 + [noise_rad] * 3)
        self._period = period_s
        self.DeclareVectorInputPort("true_pose", 7)
        self._state = self.DeclareDiscreteState(7)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._sample)
        self.DeclareVectorOutputPort("measured_pose", 7, self._calc, prerequisites_of_calc={self.xd_ticket()})

    def _sample(self, context, discrete_state):
        k = min(int(round(context.get_time() / self._period)), len(self._noise) - 1)
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            noisy_pose(self.get_input_port(0).Eval(context), self._noise[k]))

    def _calc(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._state).get_value())


def noisy_pose(pose, noise) -> np.ndarray:
    """pose (p, q) (7,) perturbed by noise (6,): world position offset [mm], body rotation vector [rad]."""
    q = unit(quat_multiply(pose[3:7], quat_exp(noise[3:])))
    return np.concatenate([np.asarray(pose[:3]) + noise[:3], q])

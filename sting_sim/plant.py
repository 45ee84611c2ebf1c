"""The probe tip as a Drake system: a nonholonomic unicycle whose curvature is set by the
segment offset (paper section II; Ko et al. 2011).

World frame of `planner.frame`; mm, rad, s. State (x, y, theta, offset); input the commanded
offset rate u [mm/s]:

    dx/dt = v cos theta,   dy/dt = v sin theta,   dtheta/dt = v kappa,   d offset/dt = sat(u)
    kappa = k_offset (1 + gain_error) offset + kappa_disturbance

sat() clips u to +-offset_rate_max and, within reach of an end stop, to STOP_RATE times the travel
left, so the offset slows exponentially into +-offset_max and never passes it (a hard switch to
zero rate would be stepped over by the integrator).
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import BasicVector, ContinuousStateIndex, LeafSystem

ProbeState = namedview("ProbeState", ["x", "y", "theta", "offset"])
STOP_RATE = 20.0  # [1/s] end-stop: the last 0.1 mm (at 2 mm/s) of travel decays over 0.05 s


def saturated_rate(offset: float, command: float, offset_max: float, offset_rate_max: float) -> float:
    """The rate [mm/s] one offset mechanism delivers for a commanded rate: clipped to
    +-offset_rate_max and, within reach of an end stop, to STOP_RATE times the travel left to
    +-offset_max [mm] (the sat() of the module docstring)."""
    u = min(max(float(command), -offset_rate_max), offset_rate_max)
    if u > 0:
        return min(u, STOP_RATE * (offset_max - offset))
    return max(u, -STOP_RATE * (offset_max + offset))


def saturated_rates(offsets: np.ndarray, commands: np.ndarray, offset_max: float, offset_rate_max: float) -> np.ndarray:
    """saturated_rate element by element for arrays of offsets [mm] and commanded rates [mm/s]
    (the same operations, so the same values)."""
    u = np.minimum(np.maximum(commands, -offset_rate_max), offset_rate_max)
    return np.where(u > 0, np.minimum(u, STOP_RATE * (offset_max - offsets)),
                    np.maximum(u, -STOP_RATE * (offset_max + offsets)))


@dataclass(frozen=True)
class TipParams:
    """Plant parameters: speed [mm/s], nominal gain k_offset [1/mm²], offset limit [mm],
    offset-rate limit [mm/s]; tissue disturbances (all zero by default): relative gain error
    eps (true gain k (1 + eps)) and an additive curvature disturbance [1/mm]."""

    speed: float
    k_offset: float
    offset_max: float
    offset_rate_max: float
    gain_error: float = 0.0
    kappa_disturbance: float = 0.0


class ProbeTip(LeafSystem):
    """The STING tip. Ports: input "offset_rate_command"; outputs "state" (x, y, theta, offset;
    Drake's own state port, no Python per evaluation), "tip_pose" (x, y, theta), "offset" (the
    encoder), "curvature" (the true kappa), "offset_rate" (the applied, saturated rate). The
    closed loop (sting_sim.diagram) splits "state" in C++ rather than evaluating the Python
    "tip_pose" and "offset" every period, and derives curvature and rate from its logs
    (curvatures_of, applied_rate)."""

    def __init__(self, params: TipParams):
        super().__init__()
        self.params = params
        self._gain = params.k_offset * (1 + params.gain_error)  # the true offset-to-curvature gain
        self.DeclareContinuousState(4)
        self._command = self.DeclareVectorInputPort("offset_rate_command", 1)
        xc = {self.xc_ticket()}
        self.DeclareStateOutputPort("state", ContinuousStateIndex(0))
        self.DeclareVectorOutputPort("tip_pose", 3, self._calc_pose, prerequisites_of_calc=xc)
        self.DeclareVectorOutputPort("offset", 1, self._calc_offset, prerequisites_of_calc=xc)
        self.DeclareVectorOutputPort("curvature", 1, self._calc_kappa, prerequisites_of_calc=xc)
        self.DeclareVectorOutputPort("offset_rate", 1, self._calc_rate,
                                     prerequisites_of_calc={self.xc_ticket(), self.all_input_ports_ticket()})

    def curvature_of(self, offset: float) -> float:
        """True curvature [1/mm] at an offset [mm] (held to the offset range)."""
        p = self.params
        held = min(max(offset, -p.offset_max), p.offset_max)
        return self._gain * held + p.kappa_disturbance

    def curvatures_of(self, offsets: np.ndarray) -> np.ndarray:
        """curvature_of for an array of offsets [mm] (the same operations, element by element)."""
        p = self.params
        return self._gain * np.minimum(np.maximum(offsets, -p.offset_max), p.offset_max) + p.kappa_disturbance

    def applied_rate(self, offset: float, command: float) -> float:
        """The offset rate [mm/s] the mechanism delivers: saturated, and slowed into the stops."""
        return saturated_rate(offset, command, self.params.offset_max, self.params.offset_rate_max)

    def applied_rates(self, offsets: np.ndarray, commands: np.ndarray) -> np.ndarray:
        """applied_rate for arrays of offsets [mm] and commands [mm/s] (a logged run)."""
        return saturated_rates(offsets, commands, self.params.offset_max, self.params.offset_rate_max)

    def set_state(self, context, x, y, theta, offset):
        context.SetContinuousState([x, y, theta, offset])

    def _state(self, context):
        return ProbeState(context.get_continuous_state_vector().CopyToVector())

    def DoCalcTimeDerivatives(self, context, derivatives):
        # Python floats and the math module (the same values as numpy's): this runs three times a period
        _, _, theta, offset = context.get_continuous_state_vector().CopyToVector().tolist()
        v = self.params.speed
        u = self.applied_rate(offset, self._command.Eval(context)[0])
        derivatives.get_mutable_vector().SetFromVector(
            [v * math.cos(theta), v * math.sin(theta), v * self.curvature_of(offset), u])

    def _calc_pose(self, context, output: BasicVector):
        output.SetFromVector(context.get_continuous_state_vector().CopyToVector()[:3])

    def _calc_offset(self, context, output: BasicVector):
        output.SetAtIndex(0, self._state(context).offset)

    def _calc_kappa(self, context, output: BasicVector):
        output.SetAtIndex(0, self.curvature_of(self._state(context).offset))

    def _calc_rate(self, context, output: BasicVector):
        s = self._state(context)
        output.SetAtIndex(0, self.applied_rate(s.offset, self._command.Eval(context)[0]))


class PoseSensor(LeafSystem):
    """Electromagnetic tracking: samples the true tip pose every `period_s` and adds seeded
    Gaussian noise (std `noise_mm` on x and y, `noise_rad` on theta). The noise sequence is drawn
    once from `seed`, indexed by sample number, so a run is reproducible. The output
    "measured_pose" is Drake's port of the discrete state (no Python per evaluation)."""

    def __init__(self, period_s: float, noise_mm: float, noise_rad: float, seed: int, n_samples: int):
        super().__init__()
        rng = np.random.default_rng(seed)
        self._noise = rng.standard_normal((n_samples + 2, 3)) * [noise_mm, noise_mm, noise_rad]
        self._last_sample = len(self._noise) - 1
        self._period = period_s
        self._true_pose = self.DeclareVectorInputPort("true_pose", 3)
        self._state = self.DeclareDiscreteState(3)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._sample)
        self.DeclareStateOutputPort("measured_pose", self._state)

    def _sample(self, context, discrete_state):
        k = min(int(round(context.get_time() / self._period)), self._last_sample)
        pose = self._true_pose.Eval(context) + self._noise[k]
        discrete_state.get_mutable_vector(self._state).SetFromVector(pose)

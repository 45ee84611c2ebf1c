"""The probe tip as a Drake system: a nonholonomic unicycle whose curvature is set by the
segment offset (paper section II; Ko et al. 2011).

World frame of `planner.frame`; mm, rad, s. State (x, y, theta, offset); input the commanded
offset rate u [mm/s]:

    dx/dt = v cos theta,   dy/dt = v sin theta,   dtheta/dt = v kappa,   d offset/dt = sat(u)
    kappa = k_offset (1 + gain_error) offset + kappa_disturbance

sat() clips u to +-offset_rate_max and, within reach of an end stop, to STOP_RATE times the travel
left, so the offset slows exponentially into +-offset_max and never passes it (a hard switch to
zero rate would be stepped over by the integrator).

The formulas are written once (TipParams.curvature and saturated_rate, over `Ops`) and serve
floats, numpy arrays (a run's logs) and Drake symbolic expressions: the dynamics are a
SymbolicVectorSystem whose derivatives Drake evaluates in C++, three times a period, with the
same values the Python callback gave (a 40-run study's rows are identical to the bit); that cut
a pre-operative run's instructions by about a quarter (900M to 690M).
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pydrake import symbolic
from pydrake.common.containers import namedview
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import SymbolicVectorSystem

ProbeState = namedview("ProbeState", ["x", "y", "theta", "offset"])
STOP_RATE = 20.0  # [1/s] end-stop: the last 0.1 mm (at 2 mm/s) of travel decays over 0.05 s


class Ops(NamedTuple):
    """min, max and where(condition, then, else) for one kind of number: the plant's formulas
    are written once and evaluated on floats (one sample), numpy arrays (a logged run) and
    Drake symbolic expressions (the dynamics, evaluated in C++ by the integrator)."""

    min: object
    max: object
    where: object


FLOATS = Ops(min, max, lambda c, a, b: a if c else b)
ARRAYS = Ops(np.minimum, np.maximum, np.where)
SYMBOLIC = Ops(symbolic.min, symbolic.max, symbolic.if_then_else)


def saturated_rate(offset, command, offset_max: float, offset_rate_max: float, ops: Ops = FLOATS):
    """The rate [mm/s] one offset mechanism delivers for a commanded rate: clipped to
    +-offset_rate_max and, within reach of an end stop, to STOP_RATE times the travel left to
    +-offset_max [mm] (the sat() of the module docstring)."""
    u = ops.min(ops.max(command, -offset_rate_max), offset_rate_max)
    return ops.where(u > 0, ops.min(u, STOP_RATE * (offset_max - offset)), ops.max(u, -STOP_RATE * (offset_max + offset)))


def saturated_rates(offsets: np.ndarray, commands: np.ndarray, offset_max: float, offset_rate_max: float) -> np.ndarray:
    """saturated_rate element by element for arrays of offsets [mm] and commanded rates [mm/s]."""
    return saturated_rate(offsets, commands, offset_max, offset_rate_max, ARRAYS)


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

    def curvature(self, offset, ops: Ops = FLOATS):
        """True curvature [1/mm] at an offset [mm] (held to the offset range)."""
        held = ops.min(ops.max(offset, -self.offset_max), self.offset_max)
        return self.k_offset * (1 + self.gain_error) * held + self.kappa_disturbance

    def rate(self, offset, command, ops: Ops = FLOATS):
        """The offset rate [mm/s] the mechanism delivers: saturated, and slowed into the stops."""
        return saturated_rate(offset, command, self.offset_max, self.offset_rate_max, ops)


def tip_dynamics(params: TipParams) -> SymbolicVectorSystem:
    """The module docstring's equations as a Drake SymbolicVectorSystem: state (x, y, theta,
    offset), input the commanded rate, output the state. Its derivatives are evaluated in C++
    (three times a period by the integrator), not by a Python callback."""
    x, y, theta, offset, command = (symbolic.Variable(n) for n in ("x", "y", "theta", "offset", "u"))
    v = params.speed
    return SymbolicVectorSystem(state=[x, y, theta, offset], input=[command], output=[x, y, theta, offset],
                                dynamics=[v * symbolic.cos(theta), v * symbolic.sin(theta),
                                          v * params.curvature(offset, SYMBOLIC),
                                          params.rate(offset, command, SYMBOLIC)])


class ProbeTip(Diagram):
    """The STING tip: tip_dynamics, with the input "offset_rate_command" and the output "state"
    (x, y, theta, offset); a readout (evaluated only when asked, nothing per period) gives
    "tip_pose" (x, y, theta), "offset" (the encoder), "curvature" (the true kappa) and
    "offset_rate" (the applied, saturated rate). The closed loop (sting_sim.diagram) splits
    "state" in C++, and derives curvature and rate from its logs (curvatures_of, applied_rates)."""

    def __init__(self, params: TipParams):
        super().__init__()
        self.params = params
        builder = DiagramBuilder()
        dynamics = builder.AddNamedSystem("dynamics", tip_dynamics(params))
        readout = builder.AddNamedSystem("readout", _Readout(params))
        builder.ExportInput(dynamics.get_input_port(), "offset_rate_command")
        builder.ConnectInput("offset_rate_command", readout.GetInputPort("command"))
        builder.Connect(dynamics.get_output_port(), readout.GetInputPort("state"))
        builder.ExportOutput(dynamics.get_output_port(), "state")
        for name in ("tip_pose", "offset", "curvature", "offset_rate"):
            builder.ExportOutput(readout.GetOutputPort(name), name)
        builder.BuildInto(self)

    def curvature_of(self, offset: float) -> float:
        """True curvature [1/mm] at an offset [mm] (held to the offset range)."""
        return self.params.curvature(offset)

    def curvatures_of(self, offsets: np.ndarray) -> np.ndarray:
        """curvature_of for an array of offsets [mm] (the same operations, element by element)."""
        return self.params.curvature(offsets, ARRAYS)

    def applied_rate(self, offset: float, command: float) -> float:
        """The offset rate [mm/s] the mechanism delivers: saturated, and slowed into the stops."""
        return self.params.rate(offset, float(command))

    def applied_rates(self, offsets: np.ndarray, commands: np.ndarray) -> np.ndarray:
        """applied_rate for arrays of offsets [mm] and commands [mm/s] (a logged run)."""
        return self.params.rate(offsets, commands, ARRAYS)

    def set_state(self, context, x, y, theta, offset):
        context.SetContinuousState([x, y, theta, offset])


class _Readout(LeafSystem):
    """ProbeTip's derived outputs from its state and command (Python, evaluated on demand)."""

    def __init__(self, params: TipParams):
        super().__init__()
        self.params = params
        self._state = self.DeclareVectorInputPort("state", 4)
        self._command = self.DeclareVectorInputPort("command", 1)
        self.DeclareVectorOutputPort("tip_pose", 3, lambda c, out: out.SetFromVector(self._state.Eval(c)[:3]))
        self.DeclareVectorOutputPort("offset", 1, lambda c, out: out.SetAtIndex(0, self._offset(c)))
        self.DeclareVectorOutputPort("curvature", 1,
                                     lambda c, out: out.SetAtIndex(0, params.curvature(self._offset(c))))
        self.DeclareVectorOutputPort("offset_rate", 1, self._calc_rate)

    def _offset(self, context) -> float:
        return ProbeState(self._state.Eval(context)).offset

    def _calc_rate(self, context, output: BasicVector):
        output.SetAtIndex(0, self.params.rate(self._offset(context), float(self._command.Eval(context)[0])))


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

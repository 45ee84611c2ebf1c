"""Drake wrappers of the control laws: PathTrackingController (2-D, any law in controllers.laws)
and PathTrackingController3D (3-D, any law in controllers.laws3d)."""

from dataclasses import dataclass

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from controllers.governor import governed_rate, governed_rates, latency_periods, tightened
from controllers.laws import ActuatorModel, LawState, offset_rate_command
from controllers.laws3d import LawState3D, offset_rates_command
from controllers.so3 import quat_to_matrix
from controllers.reference import PathReference
from controllers.tissue_gain import TissueFit


REACHED = "reached the target's arc length"
LEFT_MAP = "left the map"
LEFT_VOLUME = "left the volume"
END_MARGIN_MM = 1e-6
# The progress kept (and the run's end decided on) is the insertion predicted one period on, v h,
# corrected by this fraction of what the projected sample says beyond it: the projection of a
# single tracker sample carries the tracker's noise along the path (0.5 mm on the bundled probe),
# and ending at the first sample projected past the end stopped insertions 0.5-1 mm short.
PROGRESS_GAIN = 0.1


@dataclass(frozen=True, eq=False)
class VersionedReference:
    """A tracking reference and its version number (0 = the pre-operative plan), as passed on an
    abstract port, with the gain uncertainty the governor's clip must cover when the tissue is
    estimated stiffer than the design range (None: the design's; it can only tighten the clip,
    controllers.governor.tightened). Immutable, so Drake's copies of it share the samples
    instead of copying them."""

    reference: PathReference
    version: int
    gain_uncertainty: float | None = None

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self


def history_size(samples: int) -> int:
    """The length of a PathTrackingController's "history" output that keeps `samples` samples."""
    return TissueFit.VECTOR_SIZE + 1 + 3 * samples


def _split_history(values: list) -> tuple[TissueFit, list]:
    """(tissue fit, the kept samples' errors flattened, oldest first) from a history vector's values:
    the fit's TissueFit.VECTOR_SIZE floats, the number k of samples kept, their 3 k errors, padding."""
    n_fit = TissueFit.VECTOR_SIZE
    k = int(values[n_fit])
    return TissueFit.from_vector(values[:n_fit]), values[n_fit + 1 : n_fit + 1 + 3 * k]


def read_history(vector) -> tuple[TissueFit, tuple]:
    """(tissue fit, ((s [mm], e_y [mm], e_theta [rad]), ...) oldest first) from the vector of a
    PathTrackingController's "history" output."""
    fit, flat = _split_history(list(vector))
    return fit, tuple(zip(flat[0::3], flat[1::3], flat[2::3]))


class PathTrackingController(LeafSystem):
    """Samples the tip pose and the offset every `period_s`, projects the tip onto the path and
    commands an offset rate [mm/s] from `law`, bounded by the governor (controllers.governor)
    so that the offset never leaves its clip. `delay_steps` is the length of the actuation delay
    line (whole periods) the command goes through to the plant.

    Discrete state: (progress s [mm], filtered (PROGRESS_GAIN), error integral [mm²], reference version, then the last
    max(L, 1) commands issued [mm/s], newest last), L = latency_periods(delay_steps): the newest
    is the output, held between samples, and the last L are those still in flight at the next
    sample. The run ends (the update reports termination) once the progress reaches the path's
    end, or when the measured tip is outside `bounds_mm` = (width, height), as a real insertion
    would stop.

    With `replanning`, the reference comes from the abstract input port "reference" (a
    VersionedReference); on a new version the progress and the error integral restart at 0 on
    the new path (which starts at the measured tip with kappa0 = k_offset x offset, so the
    command does not jump), while the commands in flight are kept: the governor bounds the
    offset whatever the reference. With `keep_integral` (paths that branch off the current one at
    its reference state, planner.replan.ReplanSettings.start_from = "reference") the integral is
    kept: it holds the tissue's gain compensation, and the errors carry over unchanged.

    With `history` K > 0 the state goes on with what the replanner reads at its events (output
    "history", see read_history): the tissue fit of every sample so far (TissueFit.vector), the
    number k <= K of samples kept, and the Frenet errors (s [mm], e_y [mm], e_theta [rad]) of the
    last k samples on the current reference, oldest first; a new version starts them afresh.
    Kept here, where they are computed every period anyway, the replanner needs no update of its
    own state on the periods between its events."""

    def __init__(self, law, reference: PathReference, actuator: ActuatorModel, period_s: float,
                 bounds_mm: tuple[float, float] = (float("inf"), float("inf")), delay_steps: int = 0,
                 replanning: bool = False, keep_integral: bool = False, history: int = 0):
        super().__init__()
        self.law, self.reference, self.actuator = law, reference, actuator
        self._bounds, self._period = bounds_mm, period_s
        self._latency = latency_periods(delay_steps)
        self._keep_integral = keep_integral
        self._tight = (None, actuator)  # (gain uncertainty asked for, its actuator model): see _tightened
        self._pose = self.DeclareVectorInputPort("tip_pose", 3)
        self._offset = self.DeclareVectorInputPort("offset", 1)
        self._reference = (self.DeclareAbstractInputPort(
            "reference", AbstractValue.Make(VersionedReference(reference, 0))) if replanning else None)
        self._control_size = 3 + max(self._latency, 1)
        self._history = history
        self._state = self.DeclareDiscreteState(self._control_size + (history_size(history) if history else 0))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("offset_rate", 1, self._calc_rate,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("progress", 1, self._calc_progress,
                                     prerequisites_of_calc={self.xd_ticket()})
        if history:
            self.DeclareVectorOutputPort("history", history_size(history), self._calc_history,
                                         prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, discrete_state):
        # Python floats throughout (numpy scalars are slow; the values are the same)
        x, y, theta = self._pose.Eval(context).tolist()
        offset = float(self._offset.Eval(context)[0])
        values = context.get_discrete_state(self._state).get_value().tolist()
        s_prev, integral, version, *issued = values[: self._control_size]
        reference, act, new_path = self.reference, self.actuator, False
        if self._reference is not None:
            current = self._reference.Eval(context)
            reference = current.reference
            if current.version != version:  # a new path from the measured tip: start it afresh
                s_prev, version, new_path = 0.0, current.version, True
                integral = integral if self._keep_integral else 0.0
            if current.gain_uncertainty is not None:
                act = self._tightened(current.gain_uncertainty)
        err = reference.errors(x, y, theta, s_prev)
        memory = LawState(s_prev, integral)
        kappa = self.law.curvature(err, memory, max(err.s - s_prev, 0.0), act)
        rate = offset_rate_command(kappa, err.dkappa_ref, offset, act)
        rate = governed_rate(rate, offset, self.in_flight(issued), self._period, act)
        ahead = s_prev + self.actuator.speed * self._period
        progress = ahead + PROGRESS_GAIN * (err.s - ahead)
        history = self._next_history(values[self._control_size:], theta, offset, err, new_path) if self._history else ()
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            [progress, memory.integral, version, *issued[1:], rate, *history])
        if progress >= reference.length - END_MARGIN_MM:
            return EventStatus.ReachedTermination(None, REACHED)  # None: a Python system crashes it
        if not (0.0 <= x < self._bounds[0] and 0.0 <= y < self._bounds[1]):
            return EventStatus.ReachedTermination(None, LEFT_MAP)
        return EventStatus.Succeeded()

    def _next_history(self, history: list, theta: float, offset: float, err, new_path: bool) -> list:
        """The history part of the state after this sample: the fit with it, and its errors on the
        current reference appended (the oldest dropped beyond K), or none kept on a new path."""
        fit, window = _split_history(history)
        fit = fit.add(theta, offset, self.actuator.speed * self._period, self.actuator.k_offset)
        window = [] if new_path else (window + [err.s, err.e_y, err.e_theta])[-3 * self._history :]
        return [*fit.vector(), len(window) // 3, *window, *[0.0] * (3 * self._history - len(window))]

    def _calc_history(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[self._control_size :])

    def _tightened(self, gain_uncertainty: float) -> ActuatorModel:
        """The actuator model whose clip covers `gain_uncertainty` (never looser than the design's),
        kept while the reference asks for the same."""
        if self._tight[0] != gain_uncertainty:
            self._tight = (gain_uncertainty, tightened(self.actuator, gain_uncertainty))
        return self._tight[1]

    def in_flight(self, issued) -> list[float]:
        """Of the kept commands (oldest first), those the plant has yet to apply at this sample, in
        the order it will apply them: all L of them (none without a delay line)."""
        return list(issued) if self._latency else []

    def _calc_rate(self, context, output: BasicVector):
        output.SetAtIndex(0, context.get_discrete_state(self._state).get_value()[self._control_size - 1])

    def _calc_progress(self, context, output: BasicVector):
        output.SetAtIndex(0, context.get_discrete_state(self._state).get_value()[0])

    def progress(self, context) -> float:
        """Path progress [mm] in this system's context."""
        return float(context.get_discrete_state(self._state).get_value()[0])



class PathTrackingController3D(LeafSystem):
    """The 3-D twin of PathTrackingController: samples the tip pose (p, q) and the two offsets
    every `period_s`, projects the tip onto the 3-D path (controllers.reference3d), commands the
    offset rates [mm/s] of a controllers.laws3d law and bounds them with the vector governor
    (controllers.governor.governed_rates), so that |offset| never leaves the clip.

    Discrete state: (progress s [mm], error integral (2) [mm²], then the last max(L, 1) rate
    vectors issued [mm/s], newest last, flattened), L = latency_periods(delay_steps). The run
    ends once the progress reaches the path's end, or when the measured tip leaves the box
    `bounds_mm` = (lower corner (3), upper corner (3)) [mm] (the volume's extent)."""

    def __init__(self, law, reference, actuator: ActuatorModel, period_s: float, bounds_mm=None,
                 delay_steps: int = 0):
        super().__init__()
        self.law, self.reference, self.actuator = law, reference, actuator
        inf = float("inf")
        self._lo, self._hi = bounds_mm if bounds_mm is not None else ((-inf,) * 3, (inf,) * 3)
        self._period = period_s
        self._latency = latency_periods(delay_steps)
        self._pose = self.DeclareVectorInputPort("tip_pose", 7)
        self._offset = self.DeclareVectorInputPort("offset", 2)
        self._state = self.DeclareDiscreteState(3 + 2 * max(self._latency, 1))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("offset_rate", 2, self._calc_rate, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("progress", 1, self._calc_progress, prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, discrete_state):
        pose = self._pose.Eval(context)
        offsets = self._offset.Eval(context).tolist()  # floats: numpy scalars are slow
        x = context.get_discrete_state(self._state).get_value()
        s_prev = float(x[0])
        issued = x[3:].reshape(-1, 2).tolist()
        err = self.reference.errors(pose[:3], quat_to_matrix(pose[3:].tolist()), s_prev)
        memory = LawState3D(s_prev, x[1:3].copy())
        kappa = self.law.curvature(err, memory, max(err.s - s_prev, 0.0), self.actuator)
        rates = offset_rates_command(kappa.tolist(), self.law.feedforward_rate(err).tolist(), offsets, self.actuator)
        rates = governed_rates(rates, offsets, issued if self._latency else (), self._period, self.actuator)
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            [err.s, *memory.integral, *x[5:], *rates])
        if err.s >= self.reference.length - END_MARGIN_MM:
            return EventStatus.ReachedTermination(None, REACHED)
        if not all(lo <= c < hi for lo, c, hi in zip(self._lo, pose[:3].tolist(), self._hi)):
            return EventStatus.ReachedTermination(None, LEFT_VOLUME)
        return EventStatus.Succeeded()

    def _calc_rate(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[-2:])

    def _calc_progress(self, context, output: BasicVector):
        output.SetAtIndex(0, context.get_discrete_state(self._state).get_value()[0])

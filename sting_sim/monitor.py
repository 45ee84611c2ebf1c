"""Curvature checks during execution: a Drake Simulator monitor that ends a run at the first step
beyond the probe's limits, by the rule scoring counts with (sting_sim.bounds).

On your own diagram, with sting-sim's plant or any system whose output ports give the true
curvature [1/mm] and the applied offset rates [mm/s]:

    from sting_sim.monitor import LimitMonitor
    monitor = LimitMonitor.for_plant(plant, probe)   # plant: ProbeTip or ProbeTip3D in the diagram
    simulator = Simulator(diagram)
    simulator.set_monitor(monitor)
    simulator.AdvanceTo(t_end)   # RuntimeError at the first violation, naming time, step and bound

`LimitMonitor(probe, curvature_port, offset_rate_port)` takes the two ports of any system in the
diagram instead. With `stop=True` the run ends as a termination instead (AdvanceTo returns, and
the status's message() names the violation); either way `monitor.violation` holds it after the
run. To check more than one thing after every step, give set_monitor `all_checks(monitor, ...)`.
"""

from collections.abc import Callable

import numpy as np
from pydrake.systems.framework import Context, EventStatus, OutputPort

from planner.probe import ProbeModel
from sting_sim.bounds import Violation, curvature_magnitude, first_violation, kappa_beyond, rate_beyond

Check = Callable[[Context], EventStatus | None]


class LimitMonitor:
    """A Simulator monitor (Simulator.set_monitor): after Initialize and after every step, the
    curvature (1: kappa, 2: the body-frame vector, checked by its norm) and every applied offset
    rate of the given output ports are checked against `probe`'s limits. The first step beyond
    them is kept as `violation` (a sting_sim.bounds.Violation: time [s], step counted from
    Initialize as sample 0, value and bound) and ends the run: EventStatus.Failed (AdvanceTo raises
    RuntimeError with the message), or with `stop=True` ReachedTermination (AdvanceTo returns).
    One monitor per Simulator, set before Initialize (or the first AdvanceTo) so that its first
    call is sample 0; a run restarted from an earlier time counts its steps afresh."""

    def __init__(self, probe: ProbeModel, curvature: OutputPort, offset_rate: OutputPort, stop: bool = False):
        if curvature.size() not in (1, 2):
            raise ValueError(f"LimitMonitor: the curvature port {curvature.get_name()!r} has {curvature.size()} "
                             "entries; it takes kappa (1) or the body-frame vector (kappa1, kappa2)")
        self.probe, self.stop = probe, stop
        self._curvature, self._offset_rate = curvature, offset_rate
        self._rate_names = (["|offset rate|"] if offset_rate.size() == 1
                            else [f"|offset rate {i + 1}|" for i in range(offset_rate.size())])
        self.violation: Violation | None = None
        self._step, self._last_t = -1, -np.inf

    @classmethod
    def for_plant(cls, plant, probe: ProbeModel, stop: bool = False) -> "LimitMonitor":
        """The monitor of a ProbeTip or ProbeTip3D: its "curvature" and "offset_rate" outputs."""
        return cls(probe, plant.GetOutputPort("curvature"), plant.GetOutputPort("offset_rate"), stop)

    def __call__(self, root_context: Context) -> EventStatus:
        t = root_context.get_time()
        if t < self._last_t:  # re-initialised for a new run
            self._step, self.violation = -1, None
        self._step, self._last_t = self._step + 1, t
        kappa = curvature_magnitude(self._eval(self._curvature, root_context))
        rates = np.abs(self._eval(self._offset_rate, root_context))
        if not (kappa_beyond(kappa, self.probe) or rate_beyond(rates, self.probe).any()):
            return EventStatus.DidNothing()
        found = first_violation([t], [kappa], {name: rates[i:i + 1] for i, name in enumerate(self._rate_names)},
                                self.probe, self._step)
        self.violation = found
        message = f"stopped beyond the probe's limits: {found.message}"
        # None, not the system: as for the controllers' terminations (a Python system crashes it)
        return EventStatus.ReachedTermination(None, message) if self.stop else EventStatus.Failed(None, message)

    @staticmethod
    def _eval(port: OutputPort, root_context: Context) -> np.ndarray:
        return port.Eval(port.get_system().GetMyContextFromRoot(root_context))


def all_checks(*checks: Check) -> Callable[[Context], EventStatus]:
    """One Simulator monitor made of several checks (each root context -> EventStatus or None: a
    LimitMonitor, a Ctrl-C check, ...), all run after every step; the most severe status decides
    the step, the first of equals on a tie (Drake's EventStatus.KeepMoreSevere)."""
    def monitor(root_context: Context) -> EventStatus:
        result = EventStatus.DidNothing()
        for check in checks:
            status = check(root_context)
            if status is not None:
                result.KeepMoreSevere(status)
        return result

    return monitor

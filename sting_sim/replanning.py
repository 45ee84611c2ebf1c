"""On-line replanning in the closed loop: the `Replanner` LeafSystem around planner.replan.

On the controller periods an image or a scheduled replan is due (`Replanner.due`; on the others
it leaves its state as it is) it takes the intra-operative target observations (planner.replan.
TargetImaging, observing the moving target planner.replan.TargetMotion), predicts where the
target will be when the tip arrives (planner.replan.predict_target, from the running sums of a
planner.replan.ShiftFit), asks planner.replan.replan_reason whether to replan, and if so plans
with planner.replan.replan from the current path's state at the tip's smoothed progress
(start_from "reference", the default) or from the tracked tip (its pose smoothed over the last
samples, kappa = k_offset x encoder offset). What needs every sample comes from the tracking
controller's "history" (controllers.systems.read_history): the Frenet errors of the last tracker
samples on the current path, and the tissue fit (controllers.tissue_gain.TissueFit: the measured
heading against the integrated nominal curvature), whose reach bounds each replan's curvature,
and where it finds the tissue stiffer than the design range the reference asks the governor for a
tighter clip (VersionedReference.gain_uncertainty; the governor never loosens its clip with it).
Its abstract state holds the current path, its reference and version number, the latest target
estimate, the next scheduled depth and the records of every replan; the "reference" output feeds
the tracking controller (controllers.systems), which restarts its progress on a new version.

Timing: the replanner's unrestricted update at t_k runs before the controller's discrete update
at t_k (Drake applies unrestricted updates first), and both read the same pose sample, so a new
path starts exactly at the pose the controller then projects onto it.
"""

from dataclasses import dataclass, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from controllers.reference import PathReference
from controllers.systems import VersionedReference, history_size, read_history
from controllers.tissue_gain import TissueFit, covering_gain_uncertainty, reachable_kappa
from planner.curvature_path import CurvaturePath
from planner.fan import PlanQuery
from planner.replan import (RETRY_FULL_MM, ReplanSettings, ReplanWorld, ShiftFit, TargetImaging, TargetMotion, replan,
                            replan_reason, smoothed_progress, smoothed_tip)


@dataclass(frozen=True)
class ReplanSetup:
    """Everything a run with on-line replanning needs: when and how (settings), the fixed
    planning world, the target's motion and its imaging; `theta_T` [rad] is the pre-operative
    plan's arrival heading."""

    settings: ReplanSettings
    world: ReplanWorld
    motion: TargetMotion
    imaging: TargetImaging
    theta_T: float


@dataclass(frozen=True, eq=False)
class ReplannerState:
    """The Replanner's abstract state (immutable: an update makes a new one)."""

    current: VersionedReference
    theta_T: float
    estimate: tuple[float, float]  # where the target will be when the tip arrives
    observations: ShiftFit  # every observation of the target so far
    next_observation: int  # index of the next imaging observation
    next_due_mm: float  # insertion depth of the next scheduled replan
    records: tuple  # one dict per replan (sim.json "replans")
    failed_at: tuple | None = None  # the estimate the full planner last failed for
    followed: tuple = ()  # (t [s], PathReference) of every replanned path, for scoring

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self

    @property
    def path(self) -> CurvaturePath:
        return self.current.reference.path


class Replanner(LeafSystem):
    """Inputs: tip_pose (measured x, y, theta), offset [mm], progress [mm] on the current path
    and history (the tissue fit and the last tracker samples' errors, both up to the previous
    sample: controllers.systems.read_history), all from the controller. Output: reference (a
    VersionedReference). Periodic at `period_s`; it changes its state only on the periods an
    observation or a scheduled replan is due (`due`)."""

    def __init__(self, setup: ReplanSetup, reference: PathReference, k_offset: float, speed_mm_s: float,
                 period_s: float):
        super().__init__()
        self.setup, self._k_offset, self._speed, self._period = setup, k_offset, speed_mm_s, period_s
        self._pose = self.DeclareVectorInputPort("tip_pose", 3)
        self._offset = self.DeclareVectorInputPort("offset", 1)
        self._progress = self.DeclareVectorInputPort("progress", 1)
        self._history = self.DeclareVectorInputPort("history", history_size(setup.settings.pose_window))
        first = ReplannerState(VersionedReference(reference, 0), setup.theta_T, tuple(setup.motion.planned),
                               ShiftFit(tuple(setup.motion.planned)), 0, setup.settings.every_mm, ())
        # one abstract state: Drake copies each (copy.deepcopy) twice per unrestricted update
        self._state = self.DeclareAbstractState(AbstractValue.Make(first))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareAbstractOutputPort("reference", lambda: AbstractValue.Make(first.current), self._calc_reference,
                                       prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def _update(self, context, state):
        old = context.get_abstract_state(int(self._state)).get_value()
        t = context.get_time()
        if not self.due(old, t):
            return EventStatus.DidNothing()  # Drake then skips copying the state back
        tissue, window = read_history(self._history.Eval(context))
        new = self.step(old, t, self._pose.Eval(context), float(self._offset.Eval(context)[0]),
                        float(self._progress.Eval(context)[0]), tissue, window)
        state.get_mutable_abstract_state(int(self._state)).set_value(new)
        return EventStatus.Succeeded()

    def due(self, st: ReplannerState, t: float) -> bool:
        """Whether the sample at time t [s] brings an observation or reaches a scheduled replan:
        on every other period `step` would leave the state as it is."""
        depth = self._speed * t
        return self.setup.imaging.due(st.next_observation, depth) or self.setup.settings.scheduled(depth, st.next_due_mm)

    def step(self, st: ReplannerState, t: float, pose, offset: float, progress: float, tissue: TissueFit,
             window: tuple) -> ReplannerState:
        """The state after the sample at time t [s]: observations taken, and a replan if due.
        `tissue` and `window` are the fit and the (s, e_y, e_theta) of the last samples on the
        current path up to the previous sample (the controller's history); this one is added."""
        setup = self.setup
        depth = self._speed * t
        k, observations = st.next_observation, st.observations
        while setup.imaging.due(k, depth):
            d, xy = setup.imaging.observe(k, setup.motion)
            observations = observations.add(d, xy)
            k += 1
        new_estimate = k != st.next_observation
        path, reference = st.path, st.current.reference
        x, y, theta = pose.tolist()
        err = reference.errors(x, y, theta, float(progress))
        window = (tuple(window) + ((err.s, err.e_y, err.e_theta),))[-setup.settings.pose_window:]
        tissue = tissue.add(theta, float(offset), self._speed * self._period, self._k_offset)
        estimate, current = st.estimate, st.current
        if new_estimate and setup.settings.tissue_estimate:
            current = self.covering(current, tissue)
        if new_estimate:
            arrival = depth + path.length - progress
            estimate = tuple(float(v) for v in observations.predict(arrival, setup.motion.length_mm,
                                                                    setup.settings.prior_shift_mm,
                                                                    sigma_mm=setup.imaging.sigma_mm))
        end_x, end_y = reference.end_state()[:2].tolist()
        predicted = float(np.hypot(end_x - estimate[0], end_y - estimate[1]))
        reason = replan_reason(setup.settings, depth, st.next_due_mm, path.length - progress, predicted, new_estimate)
        if reason is None:
            next_due = st.next_due_mm
            if setup.settings.scheduled(depth, st.next_due_mm):  # skipped: the path already ends at the estimate
                next_due = setup.settings.next_due_after(depth)
            return replace(st, current=current, estimate=estimate, observations=observations, next_observation=k,
                           next_due_mm=next_due)
        s_hat = smoothed_progress([w[0] for w in window], self._speed * self._period)
        on_path = (*reference.point(s_hat), float(path.theta(s_hat)))
        if setup.settings.start_from == "reference":  # a branch of the current path: the tracker keeps its errors
            tip = (*on_path, float(path.kappa(s_hat)))
        else:
            tip = (*smoothed_tip(on_path, [w[1:] for w in window]), self._k_offset * float(offset))
        full = st.failed_at is None or np.hypot(*np.subtract(estimate, st.failed_at)) >= RETRY_FULL_MM
        fitted = tissue.estimate() if setup.settings.tissue_estimate else None
        bound = self.kappa_bound(fitted, path, s_hat, current.gain_uncertainty)
        outcome = replan(setup.world, setup.settings, tip, estimate, path, s_hat, st.theta_T, full, bound)
        failed_at = estimate if outcome.path is None and full else (None if outcome.path is not None else st.failed_at)
        next_due = setup.settings.next_due_after(depth)
        record = {"t": float(t), "inserted_mm": depth, "reason": reason, "tip": list(tip),
                  "start_from": setup.settings.start_from,
                  "target_estimate": list(estimate), "plan_time_s": outcome.plan_time_s, "status": outcome.status,
                  "stage": outcome.stage, "clearance_mm": outcome.clearance_mm, "progress_mm": float(progress),
                  "predicted_end_error_mm": predicted, "kappa_bound": bound, "gain_uncertainty": current.gain_uncertainty,
                  "tissue": None if fitted is None else {"gain": fitted.gain, "kappa_d": fitted.kappa_d}}
        theta_T, followed = st.theta_T, st.followed
        if outcome.path is not None:
            current = VersionedReference(PathReference(outcome.path), current.version + 1, current.gain_uncertainty)
            followed += ((float(t), current.reference),)
            theta_T = outcome.theta_T
            record.update(coeffs=[float(c) for c in outcome.path.coeffs], length=float(outcome.path.length),
                          theta_T=float(theta_T), version=current.version, aim_fraction=outcome.fraction,
                          aimed_at=[float(v) for v in outcome.path.end_state()[:2]])
        return ReplannerState(current, theta_T, estimate, observations, k, float(next_due), st.records + (record,),
                              failed_at, followed)

    def covering(self, current: VersionedReference, tissue: TissueFit) -> VersionedReference:
        """`current` asking the governor to cover the gain uncertainty the tissue fit calls for
        (controllers.tissue_gain.covering_gain_uncertainty; None: the design's), when that moved
        by 0.01 or more since last asked. The governor only ever tightens its clip with it."""
        world = self.setup.world
        design = world.kappa_limit / world.kappa_guaranteed - 1.0
        u = covering_gain_uncertainty(tissue.estimate(), world.kappa_limit, design)
        old = current.gain_uncertainty
        if u == old or (u is not None and old is not None and abs(u - old) < 0.01):
            return current
        return VersionedReference(current.reference, current.version, u)

    def kappa_bound(self, fitted, path: CurvaturePath, s0: float, gain_uncertainty: float | None) -> float | None:
        """The replan's curvature bound [1/mm] from the tissue fit: the probe's reach at the
        governor's clip (tightened to cover `gain_uncertainty`, if given) in the direction the
        current path's remainder (from progress s0 [mm]) bends hardest; None without a usable fit
        (the plan's bound then)."""
        if fitted is None:
            return None
        world = self.setup.world
        clip = world.kappa_guaranteed
        if gain_uncertainty is not None:
            clip = min(clip, world.kappa_limit / (1.0 + gain_uncertainty))
        kappa = path.kappa(np.linspace(s0, path.length, 33))
        sign = 1.0 if kappa[np.argmax(np.abs(kappa))] >= 0 else -1.0
        return reachable_kappa(fitted, clip, world.kappa_limit, sign, world.query.kappa_max)

    def _calc_reference(self, context, output):
        output.set_value(context.get_abstract_state(int(self._state)).get_value().current)

    def final_state(self, context) -> ReplannerState:
        """The state in this system's context (after a run: every replan's record)."""
        return context.get_abstract_state(int(self._state)).get_value()


def query_from_plan(record: dict, path_theta_T: float, max_order: int = 7) -> PlanQuery:
    """The pre-operative query of a checked plan.json record (sting-plan/1): bounds, weights,
    method and the fan of arrival headings of its candidates (for the full planner)."""
    c = record["constraints"]
    thetas = tuple(sorted({float(cand["theta_T"]) for cand in record["candidates"]})) or (path_theta_T,)
    orders = [cand.get("order") for cand in record["candidates"] if isinstance(cand.get("order"), int)]
    w = record.get("weights") or {}
    weights = tuple(float(w.get(k, 1 / 3)) for k in ("alpha", "beta", "gamma"))
    s, t = record["start"], record["target"]
    return PlanQuery(start=(s["x"], s["y"], s["theta"], s["kappa"]), target=(t["x"], t["y"], t["kappa"]),
                     thetas=thetas, kappa_max=float(c["kappa_max"]), dkappa_max=float(c["dkappa_max"]),
                     clearance_mm=float(c["clearance_mm"]), weights=weights, method=record.get("method", "sting"),
                     max_order=max(orders + [max_order]) if orders else max_order,
                     optimizer=record.get("optimizer", "batched"))


def make_setup(query: PlanQuery, riskmap, field_, probe, path: CurvaturePath, theta_T: float, shift_mm,
               every_mm: float, observe_every_mm: float = 5.0, sigma_mm: float = 0.3, seed: int = 0,
               start_from: str = "reference", prior_shift_mm: float | None = None) -> ReplanSetup:
    """The setup of one run: the target at query.target moves by `shift_mm` (dx, dy) linearly over
    the planned length of `path`; observed every `observe_every_mm` with noise `sigma_mm`; the
    replanning budget is the probe's control error and the curvature cap the governor's;
    `prior_shift_mm` is the estimator's prior std of the shift per axis (None: PRIOR_SHIFT_MM)."""
    from sting_sim.run import actuator_model

    world = ReplanWorld(query, riskmap, field_, probe.outer_diameter_mm / 2,
                        actuator_model(probe, probe.speed_mm_s).kappa_command_max, probe.kappa_max_per_mm)
    motion = TargetMotion(tuple(map(float, query.target[:2])), tuple(map(float, shift_mm)), float(path.length))
    settings = ReplanSettings(every_mm=every_mm, budget_mm=probe.control_error_mm, start_from=start_from)
    if prior_shift_mm is not None:
        settings = replace(settings, prior_shift_mm=float(prior_shift_mm))
    return ReplanSetup(settings,
                       world, motion,
                       TargetImaging(observe_every_mm, sigma_mm, seed), theta_T)

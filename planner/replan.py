"""On-line replanning during insertion (plain code, no Drake): the moving target, its noisy
intra-operative observations, when to replan and how. World frame of `planner.frame` (mm, rad,
1/mm); insertion depth d [mm] is the length of probe inserted so far (speed x time).

How a replan is made (`replan`): from the tip's estimated state (x, y, theta from the tracker,
smoothed by `smoothed_progress` and `smoothed_tip`; kappa = k_offset x offset from the encoder),
or with ReplanSettings.start_from = "reference" from the current path's state at the tip's
progress, to the latest target estimate (`predict_target`). The remainder of the current path
from its progress s0 (kappa(s0 + sigma), length S - s0) is re-aimed at a fan of arrival
headings around the current arrival heading (`_reaimed`):
  1. by Newton steps on the end point that change the curvature least in L2 over the
     remainder (`smooth_polish`), evaluated exactly (planner.fan.evaluate_batch);
  2. if none of those is feasible, the same rows deformed with the curvature bounds and the
     clearance active (planner.batch_optimize.optimize_batch, warm-started from step 1): the
     bundled plans bend at the whole tracking-margin kappa_max over half their length, so a
     correction that bends further there must move the bend elsewhere;
  3. where the estimate is out of reach of both, the points ReplanSettings.partial_fractions
     of the way from the current path's end to it are tried in the same batch, and the
     farthest feasible one is aimed at (the next replan tries the estimate again);
and the eq. 10 choice (planner.evaluation.select) among the feasible rows is taken. With
ReplanSettings.full_planner, the full planner (planner.fan.plan_fans: cubics, then the obstacle
and bound optimisation) is the last resort when steps 1-2 cannot reach the estimate itself; it
is off by default: on the bundled scenario it rarely finds what steps 1-2 miss and costs 3-10
times as much. The new path starts at the tip's state, so curvature is continuous at the switch.

Clearance rule: the tip may already be closer than D_c to Avoid (its tracking error), and every
path from there would count as colliding. Candidates must keep
    D_replan = max(probe radius, min(D_c, clearance of the tip - CLEARANCE_MARGIN_MM)),
i.e. D_c wherever the tip has it, never less than the probe radius. Curvature rule
(`curvature_bound`): the plan's kappa_max (made for the softest tissue of the design range),
or, once the caller has fitted the tissue on line (controllers.tissue_gain.reachable_kappa),
the curvature the probe reaches in this tissue at the controller's clip, less the fit's
uncertainty and a feedback margin; raised to |kappa0| when the start already bends more, never
beyond the probe's kappa_max (and without a fit never beyond the governor's kappa_max / (1 + u)).
"""

import time
from dataclasses import dataclass, replace

import numpy as np

from planner.batch_optimize import BatchOutcome, BatchProblem, optimize_batch
from planner.optimize import polish_batch
from planner.cspace import ClearanceField
from planner.curvature_path import CurvaturePath, end_state_and_jacobian, shifted_coeffs
from planner.evaluation import select
from planner.fan import PlanQuery, make_candidate, evaluate_batch, plan_fans
from planner.riskmap import RiskMap
from planner.spiral import wrap_angle

CLEARANCE_MARGIN_MM = 0.25
MIN_REMAINING_MM = 5.0  # a path shorter than this cannot turn: no replan in the last mm
DEPTH_TOL_MM = 1e-9  # an insertion depth this close to an imaging or replanning depth has reached it
RETRY_FULL_MM = 0.5  # after the full planner failed, it is tried again once the estimate moved this far


@dataclass(frozen=True)
class TargetMotion:
    """Brain shift that grows linearly with insertion depth: the target is at `planned` [mm] at
    entry and at planned + `shift` [mm] once `length_mm` (the planned length) is inserted, and
    stays there. Other motions (a step at dura opening, ...) need only `position(depth_mm)`."""

    planned: tuple[float, float]
    shift: tuple[float, float]
    length_mm: float

    def position(self, depth_mm: float) -> np.ndarray:
        """True target (x, y) [mm] at insertion depth `depth_mm`."""
        f = min(max(depth_mm / self.length_mm, 0.0), 1.0) if self.length_mm > 0 else 1.0
        return np.asarray(self.planned, float) + f * np.asarray(self.shift, float)

    @property
    def final(self) -> np.ndarray:
        """Where the target is when the tip arrives: planned + shift."""
        return self.position(self.length_mm)


@dataclass(frozen=True)
class TargetImaging:
    """Intra-operative imaging (ultrasound-like): the target observed every `every_mm` of
    insertion (at depths 0, every, 2 every, ...) with isotropic Gaussian noise `sigma_mm` per
    axis; observation k's noise is drawn from SeedSequence([seed, 0x5151, k]) (reproducible)."""

    every_mm: float = 5.0
    sigma_mm: float = 0.3
    seed: int = 0

    def due(self, k: int, depth_mm: float) -> bool:
        """Whether insertion depth `depth_mm` [mm] has reached observation k (taken at k every_mm)."""
        return k * self.every_mm <= depth_mm + DEPTH_TOL_MM

    def observe(self, k: int, motion: TargetMotion) -> tuple[float, np.ndarray]:
        """(depth [mm], noisy target (x, y) [mm]) of observation k."""
        depth = k * self.every_mm
        noise = np.random.default_rng(np.random.SeedSequence([self.seed, 0x5151, k])).standard_normal(2)
        return depth, motion.position(depth) + self.sigma_mm * noise


PRIOR_SHIFT_MM = 2.0  # prior std of the full brain shift per axis (the regulariser of predict_target)


@dataclass(frozen=True)
class ShiftFit:
    """The target observations so far as `predict_target`'s regression needs them: the sums over
    the observations (depth d [mm], observed (x, y) [mm]) of d^2 and of d (observed - planned),
    `planned` being the planned target (x, y) [mm]. Adding one costs the same however many came
    before, so a run's imaging costs what its images do, not their square."""

    planned: tuple[float, float]
    sum_dd: float = 0.0
    sum_d_dx: float = 0.0
    sum_d_dy: float = 0.0

    def add(self, depth_mm: float, xy) -> "ShiftFit":
        """The fit with the observation of the target at (x, y) [mm] at insertion depth `depth_mm`."""
        d = float(depth_mm)
        return replace(self, sum_dd=self.sum_dd + d * d, sum_d_dx=self.sum_d_dx + d * (float(xy[0]) - self.planned[0]),
                       sum_d_dy=self.sum_d_dy + d * (float(xy[1]) - self.planned[1]))

    def predict(self, arrival_depth_mm: float, length_mm: float, prior_shift_mm: float = PRIOR_SHIFT_MM,
                sigma_mm: float = 0.3) -> np.ndarray:
        """The target estimate (x, y) [mm] at insertion depth `arrival_depth_mm`: see predict_target."""
        ridge = (max(sigma_mm, 1e-3) * length_mm / prior_shift_mm) ** 2
        b = np.array([self.sum_d_dx, self.sum_d_dy]) / (self.sum_dd + ridge)
        return np.asarray(self.planned, float) + b * min(max(arrival_depth_mm, 0.0), length_mm)


def predict_target(observations, arrival_depth_mm: float, planned_xy, length_mm: float,
                   prior_shift_mm: float = PRIOR_SHIFT_MM, sigma_mm: float = 0.3) -> np.ndarray:
    """The target estimate (x, y) [mm] where the tip will arrive, at depth `arrival_depth_mm`,
    from the observations (depth, x, y) [mm]: the model is TargetMotion's, planned + b d, with a
    rate b per axis fitted by least squares with a zero-mean Gaussian prior of std
    prior_shift_mm / length_mm (the full shift's prior std over the planned length) and the
    imaging noise `sigma_mm` (ridge regression, the posterior mean): early, when a few noisy
    images span little depth, a straight-line fit extrapolated over the path would multiply
    their noise; the prior keeps it near the planned target until the data say otherwise.
    A run keeps the ShiftFit instead of the observations."""
    fit = ShiftFit(tuple(map(float, planned_xy)))
    for d, x, y in np.asarray(observations, float).reshape(-1, 3):
        fit = fit.add(d, (x, y))
    return fit.predict(arrival_depth_mm, length_mm, prior_shift_mm, sigma_mm)


def smoothed_progress(progress, ds_mm: float) -> float:
    """The tip's progress [mm] now from the projected progress of the last tracker samples
    (oldest first), one sample every `ds_mm` of insertion: each brought forward by what was
    inserted since, then averaged (the along-path part of the tracker noise, divided by sqrt(K))."""
    s = np.asarray(progress, float)
    return float(np.mean(s + ds_mm * np.arange(len(s) - 1, -1, -1)))


def smoothed_tip(pose_on_path, window) -> tuple[float, float, float]:
    """The tip pose (x, y, theta) [mm, rad] estimated from the tracker: the current path's pose
    (x, y, theta) at the tip's projected progress, moved by the mean lateral and heading errors
    (e_y [mm], e_theta [rad]) of the last tracker samples on that path, `window`. Averaging K
    samples divides the tracker's noise by sqrt(K); the errors change over centimetres of
    insertion, so the lag of a 1 mm window is negligible."""
    x, y, theta = pose_on_path
    e = np.asarray(window, float).reshape(-1, 2).mean(axis=0)
    return float(x - np.sin(theta) * e[0]), float(y + np.cos(theta) * e[0]), float(theta + e[1])


@dataclass(frozen=True)
class ReplanSettings:
    """When and how to replan. `every_mm` 0 turns replanning off (the pre-operative plan);
    `budget_mm` is the end-error budget (probe.control_error_mm) that triggers a replan at once;
    `headings`, `half_width_rad`: the fan of arrival headings around the current one."""

    every_mm: float = 0.0
    budget_mm: float = 2.0
    headings: int = 11
    half_width_rad: float = 0.3
    pose_window: int = 20  # tracker samples averaged for the tip's pose (smoothed_tip)
    # "reference": the current path's state at the tip's progress (its curvature within the bounds);
    # "tip": the tracked tip state, whose nominal curvature carries the gain error and often exceeds kappa_max
    start_from: str = "reference"
    tolerance_mm: float = 0.1  # a scheduled replan is skipped while the path's end is this close to the estimate
    # where the estimate cannot be reached within the bounds and the clearance, the points this
    # far from the current path's end towards it are tried (the largest feasible one is aimed at)
    partial_fractions: tuple[float, ...] = (0.67, 0.33)
    full_planner: bool = False  # the full planner (planner.fan.plan_fans) as the last resort
    prior_shift_mm: float = PRIOR_SHIFT_MM  # the estimator's prior std of the full shift per axis
    # bound replans by the curvature the probe reaches in this tissue, estimated on line
    # (controllers.tissue_gain), instead of the plan's kappa_max for the softest tissue of the design range
    tissue_estimate: bool = True

    @property
    def on(self) -> bool:
        return self.every_mm > 0

    def scheduled(self, depth_mm: float, next_due_mm: float) -> bool:
        """Whether insertion depth `depth_mm` [mm] has reached the scheduled replan at `next_due_mm`."""
        return self.on and depth_mm >= next_due_mm - DEPTH_TOL_MM

    def next_due_after(self, depth_mm: float) -> float:
        """The depth [mm] of the first scheduled replan after `depth_mm`: the next multiple of every_mm."""
        return float((np.floor(depth_mm / self.every_mm + 1e-9) + 1) * self.every_mm)

    @property
    def min_remaining_mm(self) -> float:
        """No replan once less than this [mm] of the current path remains."""
        return max(MIN_REMAINING_MM, self.every_mm)


def replan_reason(settings: ReplanSettings, inserted_mm: float, next_due_mm: float, remaining_mm: float,
                  predicted_error_mm: float, new_estimate: bool) -> str | None:
    """Why to replan now, or None: every `every_mm` of insertion (`next_due_mm` reached), and at
    once when a new target estimate puts the current path's end more than the budget from it;
    never with less than settings.min_remaining_mm [mm] of the path left (it could not turn).
    A scheduled replan is skipped (None) while the end is within settings.tolerance_mm of the
    latest estimate: it would return the same path; `predicted_error_mm` is the distance [mm]
    between the current path's end and the latest estimate."""
    if not settings.on or remaining_mm < settings.min_remaining_mm:
        return None
    if settings.scheduled(inserted_mm, next_due_mm):
        return "scheduled" if predicted_error_mm > settings.tolerance_mm else None
    if new_estimate and predicted_error_mm > settings.budget_mm:
        return "predicted end error"
    return None


@dataclass(frozen=True)
class ReplanWorld:
    """What stays fixed during a run: the pre-operative query (bounds, weights, method, arrival
    curvature, its fan for the full planner), the map and clearance field, the probe radius [mm]
    and the most curvature execution can guarantee, kappa_max / (1 + u) [1/mm]."""

    query: PlanQuery
    riskmap: RiskMap
    field: ClearanceField
    probe_radius_mm: float
    kappa_guaranteed: float
    kappa_limit: float = float("inf")  # the probe's kappa_max [1/mm]: no replanned path bends more


@dataclass(frozen=True)
class ReplanOutcome:
    """A replan's result: status 'replanned' or 'kept: <why>', the new path (None when kept) and
    its arrival heading, the stage that produced it ('re-aimed' or 'full planner'), the
    clearance [mm] the candidates had to keep and the wall time [s]."""

    status: str
    path: CurvaturePath | None
    theta_T: float | None
    stage: str | None
    clearance_mm: float
    plan_time_s: float
    fraction: float = 1.0  # how far towards the estimate the new path aims (1: at it; see _reaimed)


def relaxed_clearance(world: ReplanWorld, tip_xy) -> float:
    """D_replan = max(probe radius, min(D_c, clearance of the tip - margin)) [mm]: see the module."""
    tip_clearance = float(world.field.certified_distance_at(float(tip_xy[0]), float(tip_xy[1]),
                                                           world.field.clearance_mm + CLEARANCE_MARGIN_MM))
    return max(world.probe_radius_mm, min(world.field.clearance_mm, tip_clearance - CLEARANCE_MARGIN_MM))


def replan(world: ReplanWorld, settings: ReplanSettings, tip, target_xy, current: CurvaturePath, s0: float,
           theta_T: float, full_planner: bool = True, kappa_bound: float | None = None) -> ReplanOutcome:
    """Plan from the tip state `tip` = (x, y, theta, kappa) to `target_xy` [mm], warm-started from
    `current` beyond progress `s0` [mm] (see the module docstring); without `full_planner`, only
    the re-aimed remainder is tried (the caller knows the full planner just failed nearby).
    `kappa_bound` [1/mm] is the curvature the probe is known to reach in this tissue
    (controllers.tissue_gain.reachable_kappa); None: the plan's kappa_max, never beyond the
    governor's kappa_max / (1 + u)."""
    t0 = time.perf_counter()
    tip = tuple(float(v) for v in tip)
    clearance = relaxed_clearance(world, tip[:2])
    kappa_max = curvature_bound(world, abs(tip[3]), kappa_bound)
    query = replace(world.query, start=tip, target=(float(target_xy[0]), float(target_xy[1]), world.query.target[2]),
                    clearance_mm=clearance, kappa_max=kappa_max)
    field_ = world.field.with_clearance(clearance)
    thetas = theta_T + np.linspace(-settings.half_width_rad, settings.half_width_rad, settings.headings)
    fractions = (1.0,) + tuple(sorted(settings.partial_fractions, reverse=True))  # _reaimed takes the first feasible
    chosen, fraction = _reaimed(query, thetas, current, s0, world.riskmap, field_, fractions)
    stage, why = (None, "") if chosen is None else (chosen.stage, "")
    if chosen is None or fraction < 1.0:
        if not (full_planner and settings.full_planner):
            why = "no re-aimed candidate feasible"
        else:
            result = plan_fans([replace(query, thetas=tuple(float(t) for t in thetas))], world.riskmap, field_)[0]
            if result.selected_candidate is not None:
                chosen, stage, fraction = result.selected_candidate, "full planner", 1.0
            why = result.failure_summary()
    elapsed = time.perf_counter() - t0
    if chosen is None:
        return ReplanOutcome(f"kept: {why} from the tip to the target estimate", None, None, None, clearance, elapsed)
    if fraction < 1.0:
        stage = f"{stage}, {fraction:.0%} of the way to the estimate"
    return ReplanOutcome("replanned", chosen.path, chosen.theta_T, stage, clearance, elapsed, fraction)


def curvature_bound(world: ReplanWorld, kappa0: float, kappa_bound: float | None = None) -> float:
    """The |kappa| bound [1/mm] of a replan whose path starts at curvature magnitude `kappa0`:
    `kappa_bound` (what the tissue estimate says the probe reaches) or, without it, the plan's
    kappa_max capped at the governor's kappa_max / (1 + u); raised to kappa0 when the start
    already bends more (the path must start there), never beyond the probe's kappa_max."""
    if kappa_bound is None:
        return min(max(world.query.kappa_max, kappa0 * (1 + 1e-12)), world.kappa_guaranteed)
    return min(max(kappa_bound, kappa0 * (1 + 1e-12)), world.kappa_limit)


def _reaimed(query: PlanQuery, thetas, current: CurvaturePath, s0: float, riskmap, field_, fractions=(1.0,)):
    """(candidate, fraction): the eq. 10 choice among the current path's remainder re-aimed at each
    heading and at the points `fractions` of the way from the current path's end to the target,
    the largest fraction with a feasible candidate; (None, 0) when none is feasible. First by
    minimum-norm Newton steps on the end point alone (cheap, and enough when the shift asks for
    little more curvature); if none reaches the target itself, the same rows are deformed with
    the bounds and the clearance active (planner.batch_optimize.optimize_batch, warm-started from
    the re-aimed remainders): the bundled plans use the whole curvature bound, so a re-aimed
    remainder usually exceeds it where the path already bends hardest, and the optimisation
    moves that bend elsewhere. A target beyond what the bounds and the clearance allow is then
    approached as far as they do."""
    n = len(thetas)
    coeffs = shifted_coeffs(current.coeffs, s0)
    coeffs[0] = query.start[3]
    length = max(current.length - s0, 1.0)
    end, target = current.end_state()[:2], np.asarray(query.target[:2], float)
    aims = np.array([end + f * (target - end) for f in fractions])
    rows_f = np.repeat(np.arange(len(fractions)), n)
    B = len(rows_f)
    starts = np.tile(np.array(query.start, float), (B, 1))
    goals = np.column_stack([aims[rows_f], np.tile(thetas, len(fractions)), np.full(B, query.target[2])])
    init = np.tile(coeffs, (B, 1)), np.full(B, length)
    polished, lengths, ok = smooth_polish(starts, goals, *init, kappa_scale=query.kappa_max)
    ok &= np.isfinite(lengths) & np.isfinite(polished).all(axis=1)

    def exact(f):  # {row: candidate} of the rows aimed at fractions[f] feasible as polished
        return _feasible_rows(query, goals, starts, polished, lengths, np.flatnonzero(ok & (rows_f == f)), riskmap,
                              field_, "re-aimed")

    found = exact(0)
    if found:  # the target itself
        return _best(query, list(found.values())), float(fractions[0])
    warm_coeffs = np.where(ok[:, None], polished, init[0])
    warm_lengths = np.where(ok, lengths, init[1])
    central = np.abs(np.arange(n) - (n - 1) / 2) <= BOUNDED_HEADINGS / 2
    rows = np.flatnonzero(np.tile(central, len(fractions)))
    deformed = _deformed_within_bounds(query, goals[rows], starts[rows], warm_coeffs[rows], warm_lengths[rows],
                                       riskmap, field_, rows_f[rows])
    for f in range(len(fractions)):  # the nearest aim with a feasible candidate, checking no further
        at_f = np.flatnonzero(deformed.success & (rows_f[rows] == f))
        bounded = _feasible_rows(query, goals[rows], starts[rows], deformed.coeffs, deformed.length, at_f, riskmap,
                                 field_, "re-aimed within the bounds")
        found = {**(exact(f) if f else {}), **{int(rows[k]): c for k, c in bounded.items()}}
        if found:
            return _best(query, list(found.values())), float(fractions[f])
    return None, 0.0


LENGTH_WEIGHT = 1e-4  # a 1 mm change of length weighs as a uniform 1 % change of kappa_max (smooth_polish)


def smooth_polish(starts, goals, coeffs, S, kappa_scale: float, steps: int = 8):
    """Newton steps onto the end-point goals (starts (B, 4), goals (B, 4) world frame, coeffs
    (B, n+1) with coeffs[:, 0] held, S (B,) [mm]) that each change the curvature as little as
    possible in L2 over the path, int dkappa(s)^2 ds, with a length change dS weighing
    LENGTH_WEIGHT kappa_scale^2 S dS^2 [1/mm]: unlike polish_batch's minimum norm in the
    coefficients, which piles a correction into the highest powers (the far end of the path),
    the change is spread over the whole remainder. Returns coeffs, S and which rows meet the
    goals within polish_batch's tolerances (its final steps)."""
    coeffs, S = np.array(coeffs, float), np.array(S, float)
    n = coeffs.shape[1] - 1
    k = np.arange(1, n + 1)
    hilbert = 1.0 / (k[:, None] + k[None, :] + 1.0)  # int_0^1 u^(j+k) du: dkappa = sum a_k u^k, a_k = dc_k S^k
    for _ in range(steps):
        end, J = end_state_and_jacobian(starts[:, :3], coeffs, S)
        r = end - goals
        r[:, 2] = wrap_angle(r[:, 2])
        Ja = J.copy()
        Ja[:, :, :-1] /= S[:, None, None] ** k  # in the a_k
        M = np.zeros((len(S), n + 1, n + 1))
        M[:, :n, :n] = S[:, None, None] * hilbert
        M[:, n, n] = LENGTH_WEIGHT * kappa_scale**2 * S
        with np.errstate(all="ignore"):
            MinvJt = np.linalg.solve(M, np.swapaxes(Ja, 1, 2))  # M is positive definite
            try:
                y = np.linalg.solve(Ja @ MinvJt, -r[..., None])
            except np.linalg.LinAlgError:  # a degenerate row (the end point's Jacobian loses rank)
                y = np.linalg.pinv(Ja @ MinvJt) @ -r[..., None]
            dq = (MinvJt @ y)[..., 0]
        dq = np.where(np.isfinite(dq), dq, 0.0)
        coeffs[:, 1:] += dq[:, :-1] / S[:, None] ** k
        S += dq[:, -1]
    return polish_batch(starts, goals, coeffs, S, steps=2)


REAIM_ORDER = 7  # polynomial order of the bounded re-aim (the bundled plans' max_order)
BOUNDED_HEADINGS = 3  # the bounded re-aim deforms this many central headings of the fan per aim point: on
# replans recorded in the Monte Carlo study, 3 kept every success of 11 at a third of the time
BOUNDED_SPACING_MM = 2.0  # planner.batch_optimize's trapezoid spacing there (the exact check samples every 0.25 mm)
BOUNDED_MAX_ITER = None  # its iterations (None: its own default)


def _deformed_within_bounds(query, goals, starts, coeffs, lengths, riskmap, field_, rank) -> BatchOutcome:
    """The rows deformed with the bounds active from (coeffs, lengths) until the exact check's
    first yes for the nearest aim: `rank` (B,) is each row's aim (0: the target itself), and
    once a row is accepted the rows of that aim and farther ones stop, while nearer aims go on
    (only the nearest aim reached is taken). Taking the first answer rather than deforming every
    heading to the end cut the bounded re-aim's time by a fifth on replans recorded in the Monte
    Carlo study; 7 of 378 then chose another heading at the same aim, none a farther aim."""
    problem = BatchProblem(starts, goals, query.kappa_max, query.dkappa_max, field_)

    def accept(rows, c, S):  # the exact check, mid-optimisation (as planner.fan does)
        paths = [CurvaturePath(tuple(starts[i, :3]), c[k], float(S[k])) for k, i in enumerate(rows)]
        return np.array([not v for v, _ in evaluate_batch(paths, riskmap, field_, query)], bool)

    order = max(REAIM_ORDER, coeffs.shape[1] - 1)
    return optimize_batch(problem, coeffs, lengths, order, accept, BOUNDED_SPACING_MM, BOUNDED_MAX_ITER, rank)


def _feasible_rows(query, goals, starts, coeffs, lengths, rows, riskmap, field_, stage) -> dict:
    """{row: candidate} of the paths `rows` (coeffs, lengths from `starts`) that are feasible."""
    paths = [CurvaturePath(tuple(starts[i, :3]), coeffs[i], float(lengths[i])) for i in rows]
    verdicts = evaluate_batch(paths, riskmap, field_, query) if paths else []
    return {int(i): make_candidate(float(goals[i, 2]), query.target[2], p, stage, *v)
            for i, p, v in zip(rows, paths, verdicts) if not v[0]}


def _best(query, candidates):
    """The eq. 10 choice among feasible candidates."""
    candidates, best = select(candidates, query.weights)
    return candidates[best]

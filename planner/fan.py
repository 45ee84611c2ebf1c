"""A fan of candidate paths over arrival headings, their feasibility, and eq. 10 selection
(paper section III-C). World frame, mm, rad.

Methods, for candidates whose cubic is infeasible:
  cubic     none: the cubic fan only.
  paper     quartic minimising L_new (eq. 7-9), for cubics that collide; bounds checked after.
  thompson  quartic minimising Thompson and Kagami's L (eq. 6), likewise.
  sting     order 4, then max_order (which contains every order between), minimising the
            penetration cost with |kappa| and |dkappa/ds| as constraints inside the optimisation,
            for every infeasible cubic within DEFORM_SCREEN of the curvature bounds.
"""

import time
from dataclasses import dataclass, field

import numpy as np

from planner.batch_optimize import BatchProblem, optimize_batch
from planner.costs import PenetrationCost, inverse_distance_cost, window_cost
from planner.cspace import ClearanceField
from planner.curvature_path import CurvaturePath, curvature_bounds_batch, sample_batch
from planner.evaluation import accumulated_risk, evaluate_in_chunks, select, with_verdict
from planner.names import COLLISION, FEASIBLE, NO_CONVERGENCE, VIOLATIONS
from planner.optimize import Goal, optimize_path, polish_batch, retarget
from planner.riskmap import RiskMap
from planner.spiral import solve_cubic_arrays

NEIGHBOUR_SWEEPS = 1  # rounds of re-aiming rescued neighbours at the candidates still infeasible
FINISH_MERIT = 0.5  # Gauss-Newton results this close (merit relative to its start) are finished by SLSQP
CLEARANCE_SPACING_MM = 0.25
# Rows per batched call: beyond a few hundred rows the arrays leave the cache and every row costs
# several times more (a 3721-row cubic fan solves 9x faster in chunks of 256; the 61-entry search deforms 2x faster in chunks of 128).
EVALUATE_CHUNK, DEFORM_CHUNK = 256, 128
# The obstacle optimisation is tried only on cubics within this factor of the curvature bounds:
# on the bundled scenarios, at kappa_max 0.01 and 0.0065, no cubic beyond 1.13x was ever made
# feasible, and each try costs two constrained optimisations.
DEFORM_SCREEN = 1.25


@dataclass(frozen=True)
class PlanQuery:
    """What to plan: start posture (x, y, theta, kappa), target (x, y, kappa), arrival headings
    theta_T [rad] (and optional arrival curvatures), limits, eq. 10 weights and the method."""

    start: tuple[float, float, float, float]
    target: tuple[float, float, float]
    thetas: tuple[float, ...]
    kappa_max: float
    dkappa_max: float
    clearance_mm: float
    weights: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)
    arrival_kappas: tuple[float, ...] | None = None  # default: (target kappa,)
    method: str = "sting"
    max_order: int = 7
    optimizer: str = "batched"


@dataclass(frozen=True)
class Candidate:
    """One candidate path and its evaluation. `stage` names what produced the path: 'cubic' or
    the obstacle cost that deformed it. `violations` lists every failed constraint."""

    theta_T: float
    kappa_T: float
    status: str
    violations: tuple[str, ...]
    path: CurvaturePath | None
    stage: str
    length: float | None = None
    min_clearance_mm: float | None = None
    risk: float | None = None
    max_abs_kappa: float | None = None
    max_abs_dkappa: float | None = None
    cost: float | None = None  # eq. 10, feasible candidates only

    @property
    def order(self) -> int | None:
        return self.path.order if self.path is not None else None


@dataclass(frozen=True)
class PlanResult:
    """A planned fan: the query (PlanQuery, or planner.fan3d.PlanQuery3D), every candidate
    (Candidate, or Candidate3D) with its verdict and eq. 10 cost, the selected index (None when
    none is feasible) and the stage timings [s]."""

    query: PlanQuery
    candidates: list[Candidate]
    selected: int | None
    timings_s: dict = field(default_factory=dict)

    @property
    def selected_candidate(self) -> Candidate | None:
        return None if self.selected is None else self.candidates[self.selected]

    def failure_summary(self) -> str:
        """Why no candidate is feasible: how many failed each way."""
        counts = {v: sum(v in c.violations for c in self.candidates) for v in VIOLATIONS}
        counts[NO_CONVERGENCE] = sum(c.status == NO_CONVERGENCE for c in self.candidates)
        parts = [f"{n} of {len(self.candidates)} {name}" for name, n in counts.items() if n]
        return "no feasible candidate: " + ", ".join(parts)


def evaluate(path: CurvaturePath, riskmap: RiskMap, field_: ClearanceField, query: PlanQuery):
    """(violations, metrics) of one path: see evaluate_batch."""
    return evaluate_batch([path], riskmap, field_, query)[0]


def evaluate_batch(paths: list[CurvaturePath], riskmap: RiskMap, field_: ClearanceField, query: PlanQuery):
    """(violations, metrics) of each path: exact curvature bounds; the certified clearance
    (planner.clearance: a lower bound of the distance from the continuous path to Avoid) and the
    accumulated risk eta = int r ds (r = level / 255 of the pixel under the path), from samples
    every 0.25 mm or less. Samples off the map count as clearance 0 and risk 1. Paths of one order are evaluated
    together; a path's figures do not depend on the others."""
    by_order = {}
    for i, p in enumerate(paths):
        by_order.setdefault(len(p.coeffs), []).append(i)
    groups = [rows[k : k + EVALUATE_CHUNK] for rows in by_order.values() for k in range(0, len(rows), EVALUATE_CHUNK)]

    def figures(group):
        start = np.array([p.start for p in group], float)
        coeffs = np.array([p.coeffs for p in group], float)
        length = np.array([p.length for p in group], float)
        s, x, y = sample_batch(start, coeffs, length, CLEARANCE_SPACING_MM, nodes=2)
        on_map = riskmap.grid.contains(x, y)
        r_idx, c_idx = riskmap.grid.pixel_index(np.where(on_map, x, 0.0), np.where(on_map, y, 0.0))
        max_k, max_dk = curvature_bounds_batch(coeffs, length)
        clearance = field_.certified_clearance(s, x, y, max_k, query.clearance_mm)
        return clearance, accumulated_risk(s, on_map, riskmap.risk_at((r_idx, c_idx))), max_k, max_dk

    return evaluate_in_chunks(paths, groups, figures, query)


def _candidate(theta_T, kappa_T, path, stage, riskmap, field_, query):
    return make_candidate(theta_T, kappa_T, path, stage, *evaluate(path, riskmap, field_, query))


def make_candidate(theta_T, kappa_T, path, stage, violations, metrics):
    status = violations[0] if violations else FEASIBLE
    return Candidate(theta_T, kappa_T, status, violations, path, stage, **metrics)


def obstacle_costs(riskmap: RiskMap, field_: ClearanceField, method: str):
    """The cost a method minimises (built once per map)."""
    if method == "paper":
        return window_cost(field_)
    if method == "thompson":
        return inverse_distance_cost(riskmap.avoid, riskmap.grid)
    if method == "sting":
        return PenetrationCost(field_)
    return None


def _deform(cand: Candidate, query: PlanQuery, cost, riskmap, field_, neighbour=None) -> Candidate:
    """Try to make an infeasible cubic feasible with higher-order polynomials and `cost`. A
    feasible deformed `neighbour` (the previous fan candidate) is re-aimed at this candidate's
    goal first: often feasible as it is, and otherwise the better starting point."""
    goal = Goal(query.start, (query.target[0], query.target[1], cand.theta_T, cand.kappa_T),
                query.kappa_max, query.dkappa_max)
    if query.method == "sting":
        orders, constrain = sorted({4, query.max_order}), True
    else:
        orders, constrain = [4], False
    best, init = cand, cand.path
    if neighbour is not None and neighbour.path.order in orders:
        warm = retarget(neighbour.path, goal)
        if warm is not None:
            new = _candidate(cand.theta_T, cand.kappa_T, warm, cost.name, riskmap, field_, query)
            if new.status == FEASIBLE:
                return new
            init, orders = warm, orders[orders.index(neighbour.path.order):]
    for order in orders:
        outcome = optimize_path(goal, init, order, cost, constrain_curvature=constrain)
        if not outcome.success:
            continue
        new = _candidate(cand.theta_T, cand.kappa_T, outcome.path, cost.name, riskmap, field_, query)
        if new.status == FEASIBLE:
            return new
        if len(new.violations) <= len(best.violations):
            best = new
        init = outcome.path
    return best


@dataclass(frozen=True)
class _Rows:
    """Every candidate of one or more fans, flattened: its start and goal postures (N, 4) and
    which fan it belongs to (neighbours are re-aimed only within a fan)."""

    starts: np.ndarray
    goals: np.ndarray
    fan: np.ndarray

    def path(self, i, coeffs, length) -> CurvaturePath:
        return CurvaturePath(tuple(self.starts[i, :3].tolist()), coeffs, float(length))


def _deform_batched(out: list[Candidate], rows: _Rows, query: PlanQuery, riskmap, field_) -> None:
    """The sting method's deformation of every candidate worth it, all at once (in place): order
    4, then max_order from the order-4 result, as _deform does one by one; then NEIGHBOUR_SWEEPS
    rounds in which a rescued neighbour in the fan is re-aimed at a candidate still infeasible
    (and deformed from there when re-aiming alone does not make it feasible); last, SLSQP for the
    candidates Gauss-Newton brought below FINISH_MERIT of their start but not to feasibility."""
    todo = [i for i, c in enumerate(out) if worth_deforming(c, query)]
    init = {i: out[i].path for i in todo}
    optimise, evaluate = _optimiser_2d(rows, query, field_), lambda paths: evaluate_batch(paths, riskmap, field_, query)
    merit = deform_in_orders(out, todo, init, sorted({4, query.max_order}), optimise, evaluate)

    def rescued(i, j):
        return (0 <= j < len(out) and rows.fan[j] == rows.fan[i] and out[j].status == FEASIBLE
                and out[j].stage != "cubic")

    tried = set()
    for _ in range(NEIGHBOUR_SWEEPS):
        pairs = [(i, j) for i in todo if out[i].status != FEASIBLE for j in (i - 1, i + 1)
                 if rescued(i, j) and (i, j) not in tried]
        pairs = list({i: j for i, j in pairs}.items())  # one neighbour per candidate
        if not pairs:
            break
        tried.update(pairs)
        warm = _retarget_rows(out, rows, pairs)
        verdicts = evaluate_batch([warm[i] for i, _ in pairs], riskmap, field_, query)
        for (i, _), (violations, metrics) in zip(pairs, verdicts):
            if not violations:
                out[i] = with_verdict(out[i], warm[i], PenetrationCost.name, violations, metrics)
        still = [i for i, _ in pairs if out[i].status != FEASIBLE]
        for order in sorted({warm[i].order for i in still}):
            deform_in_orders(out, [i for i in still if warm[i].order == order], warm, [order], optimise, evaluate)
        todo = [i for i in todo if out[i].status != FEASIBLE]
    _finish_with_slsqp(out, rows, [i for i in todo if merit.get(i, 1.0) < FINISH_MERIT], init, query, riskmap, field_)


def _finish_with_slsqp(out, rows: _Rows, todo, init, query, riskmap, field_) -> None:
    """SLSQP (the reference optimizer) from the Gauss-Newton result, for the few candidates that
    Gauss-Newton brought close but did not finish: its quasi-Newton Hessian copes better with
    the large residuals of a path still deep in an obstacle."""
    cost = PenetrationCost(field_)
    for i in todo:
        goal = Goal(tuple(rows.starts[i]), tuple(rows.goals[i]), query.kappa_max, query.dkappa_max)
        outcome = optimize_path(goal, init[i], query.max_order, cost, constrain_curvature=True)
        if outcome.success:
            new = _candidate(out[i].theta_T, out[i].kappa_T, outcome.path, cost.name, riskmap, field_, query)
            if new.status == FEASIBLE:
                out[i] = new


def deform_in_orders(out: list, todo, init: dict, orders, optimise, evaluate) -> dict:
    """The sting method's batched deformation loop, in 2-D and 3-D alike: for each order, the
    candidates `todo` (indices into `out`) not yet feasible are deformed from init[i],
    DEFORM_CHUNK at a time, by `optimise(chunk, order, init, accept) -> (paths, merits)` (a path
    or None per row; `accept(paths) -> bool mask` is the exact check it may call mid-way); a
    result is kept (in place) when it is feasible or fails no more constraints than the
    candidate did, and becomes the next order's start. `evaluate(paths)` gives each path's
    (violations, metrics). Returns the last order's merit per candidate (planner.batch_optimize)."""
    merit = {}
    for order in orders:
        todo = [i for i in todo if out[i].status != FEASIBLE]
        merit = {}
        for k in range(0, len(todo), DEFORM_CHUNK):
            chunk = todo[k : k + DEFORM_CHUNK]
            paths, merits = optimise(chunk, order, init, lambda ps: np.array([not v for v, _ in evaluate(ps)], bool))
            kept = [(i, p) for i, p in zip(chunk, paths) if p is not None]
            for (i, p), (violations, metrics) in zip(kept, evaluate([p for _, p in kept])):
                if not violations or len(violations) <= len(out[i].violations):
                    out[i] = with_verdict(out[i], p, PenetrationCost.name, violations, metrics)
                    init[i] = p
            merit.update(zip(chunk, merits))
    return merit


def _optimiser_2d(rows: _Rows, query, field_):
    """deform_in_orders' `optimise` for 2-D fan rows (planner.batch_optimize.optimize_batch)."""
    def optimise(chunk, order, init, accept):
        problem = BatchProblem(rows.starts[chunk], rows.goals[chunk], query.kappa_max, query.dkappa_max, field_)
        width = max(len(init[i].coeffs) for i in chunk)
        coeffs = np.array([np.pad(init[i].coeffs, (0, width - len(init[i].coeffs))) for i in chunk])

        def offer(batch_rows, coeffs, lengths):
            return accept([rows.path(chunk[k], c, S) for k, c, S in zip(batch_rows, coeffs, lengths)])

        outcome = optimize_batch(problem, coeffs, np.array([init[i].length for i in chunk]), order, offer)
        paths = [rows.path(i, outcome.coeffs[k], outcome.length[k]) if ok else None
                 for k, (i, ok) in enumerate(zip(chunk, outcome.success))]
        return paths, np.where(outcome.success, outcome.merit, np.inf)

    return optimise


def _retarget_rows(out, rows: _Rows, pairs) -> dict:
    """Candidate i's goal reached from neighbour j's path by minimum-norm Newton steps (batched
    planner.optimize.retarget); the neighbour's path itself where that fails."""
    warm = {}
    for order in sorted({out[j].path.order for _, j in pairs}):
        group = [(i, j) for i, j in pairs if out[j].path.order == order]
        mine = [i for i, _ in group]
        coeffs = np.array([out[j].path.coeffs for _, j in group])
        lengths = np.array([out[j].path.length for _, j in group])
        coeffs, lengths, ok = polish_batch(rows.starts[mine], rows.goals[mine], coeffs, lengths)
        for k, (i, j) in enumerate(group):
            warm[i] = rows.path(i, coeffs[k], lengths[k]) if ok[k] else out[j].path
    return warm


def worth_deforming(c: Candidate, query: PlanQuery) -> bool:
    if c.path is None or c.status == FEASIBLE:
        return False
    if query.method != "sting":
        return COLLISION in c.violations
    excess = max(c.max_abs_kappa / query.kappa_max, c.max_abs_dkappa / query.dkappa_max)
    return excess <= DEFORM_SCREEN


def plan_fan(query: PlanQuery, riskmap: RiskMap, field_: ClearanceField, cost=None) -> PlanResult:
    """Plan the fan of a query already validated for this map and clearance field: the library's
    front door, planner.plan, validates and then calls this."""
    return plan_fans([query], riskmap, field_, cost)[0]


def plan_fans(queries: list[PlanQuery], riskmap: RiskMap, field_: ClearanceField, cost=None) -> list[PlanResult]:
    """Plan several validated fans at once (e.g. one per entry point): one cubic solve, one
    evaluation and, for the batched sting method, one deformation for all their candidates;
    each fan is then selected on its own. Queries that differ in more than start, target and
    headings are planned one by one. Every result carries the timings of the whole call."""
    shared = {(q.method, q.optimizer, q.max_order, q.kappa_max, q.dkappa_max, q.clearance_mm) for q in queries}
    if len(shared) > 1:
        return [r for q in queries for r in plan_fans([q], riskmap, field_, cost)]
    query = queries[0]
    timings = {}
    t0 = time.perf_counter()
    labels, starts, goals, fans = [], [], [], []
    for f, q in enumerate(queries):
        for k in q.arrival_kappas or (q.target[2],):
            for th in q.thetas:
                labels.append((th, k))
                starts.append(q.start)
                goals.append((q.target[0], q.target[1], th, k))
                fans.append(f)
    rows = _Rows(np.array(starts, float), np.array(goals, float), np.array(fans))
    cubics = solve_cubic_arrays(rows.starts, rows.goals)
    paths = [rows.path(i, cubics.coeffs[i], cubics.length[i]) if ok else None
             for i, ok in enumerate(cubics.success.tolist())]
    timings["cubic_fan"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    verdicts = iter(evaluate_batch([p for p in paths if p is not None], riskmap, field_, query))
    candidates = []
    for (th, k), path in zip(labels, paths):
        if path is not None:
            candidates.append(make_candidate(th, k, path, "cubic", *next(verdicts)))
        else:
            candidates.append(Candidate(th, k, NO_CONVERGENCE, (), None, "cubic"))
    timings["evaluate_cubics"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    if query.method == "sting" and query.optimizer == "batched":
        _deform_batched(candidates, rows, query, riskmap, field_)
    elif query.method != "cubic":
        cost = cost or obstacle_costs(riskmap, field_, query.method)
        previous = None
        for i, c in enumerate(candidates):
            if worth_deforming(c, queries[rows.fan[i]]):
                same_fan = i > 0 and rows.fan[i - 1] == rows.fan[i]
                neighbour = previous if same_fan and previous is not None and previous.stage != "cubic" else None
                candidates[i] = _deform(c, queries[rows.fan[i]], cost, riskmap, field_, neighbour)
            previous = candidates[i] if candidates[i].status == FEASIBLE else None
    timings["obstacle_optimisation"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    results = []
    for f, q in enumerate(queries):
        mine, selected = select([c for c, owner in zip(candidates, rows.fan) if owner == f], q.weights)
        results.append(PlanResult(q, mine, selected, timings))
    timings["selection"] = time.perf_counter() - t0
    return results

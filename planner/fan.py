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
from dataclasses import dataclass, field, replace

import numpy as np

from planner.batch_optimize import BatchProblem, optimize_batch, polish_batch
from planner.costs import PenetrationCost, inverse_distance_cost, window_cost
from planner.cspace import ClearanceField
from planner.curvature_path import CurvaturePath, sample_batch
from planner.optimize import Goal, optimize_path, retarget
from planner.riskmap import RiskMap
from planner.spiral import solve_cubic_batch

METHODS = ("sting", "paper", "thompson", "cubic")
# How the sting method's candidates are deformed: all at once by Gauss-Newton (planner.batch_optimize),
# or one SLSQP run each (planner.optimize), the reference. paper and thompson always use SLSQP:
# their costs are not sums of squares.
OPTIMIZERS = ("batched", "slsqp")
NEIGHBOUR_SWEEPS = 3  # rounds of re-aiming rescued neighbours at the candidates still infeasible
FEASIBLE, NO_CONVERGENCE = "feasible", "no_convergence"
CURVATURE, CURVATURE_RATE, COLLISION = VIOLATIONS = ("curvature", "curvature_rate", "collision")  # precedence
STATUSES = (FEASIBLE, *VIOLATIONS, NO_CONVERGENCE)  # a candidate's status is one of these
CLEARANCE_SPACING_MM = 0.25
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
    """(violations, metrics) of each path: exact curvature bounds; clearance and accumulated
    risk eta = int r ds (r = level / 255 of the pixel under the path) sampled every 0.25 mm or
    less. Samples off the map count as clearance 0 and risk 1. Paths of one order are evaluated
    together; a path's figures do not depend on the others."""
    out = [None] * len(paths)
    by_order = {}
    for i, p in enumerate(paths):
        by_order.setdefault(len(p.coeffs), []).append(i)
    for rows in by_order.values():
        group = [paths[i] for i in rows]
        start = np.array([p.start for p in group], float)
        coeffs = np.array([p.coeffs for p in group], float)
        length = np.array([p.length for p in group], float)
        s, x, y, _ = sample_batch(start, coeffs, length, CLEARANCE_SPACING_MM)
        on_map = riskmap.grid.contains(x, y)
        clearance = np.where(on_map, field_.distance_at(x, y), 0.0).min(axis=1)
        r_idx, c_idx = riskmap.grid.pixel_index(np.where(on_map, x, 0.0), np.where(on_map, y, 0.0))
        r = np.where(on_map, riskmap.risk[r_idx, c_idx], 1.0)
        risk = np.sum((r[:, 1:] + r[:, :-1]) / 2 * np.diff(s, axis=1), axis=1)
        for i, p, clear, eta in zip(rows, group, clearance.tolist(), risk.tolist()):
            out[i] = _verdict(p, clear, eta, query)
    return out


def _verdict(path: CurvaturePath, clearance: float, risk: float, query: PlanQuery):
    max_k, max_dk = path.curvature_bounds()
    violations = []
    if max_k > query.kappa_max:
        violations.append(CURVATURE)
    if max_dk > query.dkappa_max:
        violations.append(CURVATURE_RATE)
    if clearance < query.clearance_mm:
        violations.append(COLLISION)
    metrics = dict(length=path.length, min_clearance_mm=clearance, risk=risk, max_abs_kappa=max_k,
                   max_abs_dkappa=max_dk)
    return tuple(violations), metrics


def _candidate(theta_T, kappa_T, path, stage, riskmap, field_, query):
    return _make_candidate(theta_T, kappa_T, path, stage, *evaluate(path, riskmap, field_, query))


def _make_candidate(theta_T, kappa_T, path, stage, violations, metrics):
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


def _deform_batched(candidates: list[Candidate], query: PlanQuery, riskmap, field_) -> list[Candidate]:
    """The sting method's deformation of every candidate worth it, all at once: order 4, then
    max_order from the order-4 result, as _deform does one by one; then rounds in which a
    rescued neighbour in the fan is re-aimed at a candidate still infeasible (and deformed from
    there when re-aiming alone does not make it feasible)."""
    out = list(candidates)
    todo = [i for i, c in enumerate(out) if _worth_deforming(c, query)]
    init = {i: out[i].path for i in todo}
    for order in sorted({4, query.max_order}):
        todo = [i for i in todo if out[i].status != FEASIBLE]
        _deform_rows(out, todo, init, order, query, riskmap, field_)
    rescued = lambda i: 0 <= i < len(out) and out[i].status == FEASIBLE and out[i].stage != "cubic"  # noqa: E731
    tried = set()
    for _ in range(NEIGHBOUR_SWEEPS):
        pairs = [(i, j) for i in todo if out[i].status != FEASIBLE for j in (i - 1, i + 1)
                 if rescued(j) and (i, j) not in tried]
        pairs = list({i: j for i, j in pairs}.items())  # one neighbour per candidate
        if not pairs:
            break
        tried.update(pairs)
        warm = _retarget_rows(out, pairs, query)
        verdicts = evaluate_batch([warm[i] for i, _ in pairs], riskmap, field_, query)
        for (i, _), (violations, metrics) in zip(pairs, verdicts):
            if not violations:
                out[i] = _make_candidate(out[i].theta_T, out[i].kappa_T, warm[i], PenetrationCost.name,
                                         violations, metrics)
        still = [i for i, _ in pairs if out[i].status != FEASIBLE]
        for order in sorted({len(warm[i].coeffs) - 1 for i in still}):
            _deform_rows(out, [i for i in still if warm[i].order == order], warm, order, query, riskmap, field_)
        todo = [i for i in todo if out[i].status != FEASIBLE]
    return out


def _goals(out, rows, query):
    return np.array([[query.target[0], query.target[1], out[i].theta_T, out[i].kappa_T] for i in rows], float)


def _deform_rows(out, rows, init, order, query, riskmap, field_) -> None:
    """Deform candidates `rows` at `order` from init[i]; keep a result that is feasible or fails
    no more constraints than the candidate did, and make it the next init."""
    if not rows:
        return
    starts = np.tile(query.start, (len(rows), 1))
    problem = BatchProblem(starts, _goals(out, rows, query), query.kappa_max, query.dkappa_max, field_)
    width = max(len(init[i].coeffs) for i in rows)
    coeffs = np.array([np.pad(init[i].coeffs, (0, width - len(init[i].coeffs))) for i in rows])
    outcome = optimize_batch(problem, coeffs, np.array([init[i].length for i in rows]), order)
    kept = [k for k, ok in enumerate(outcome.success) if ok]
    paths = [CurvaturePath(tuple(query.start[:3]), outcome.coeffs[k], float(outcome.length[k])) for k in kept]
    for k, path, (violations, metrics) in zip(kept, paths, evaluate_batch(paths, riskmap, field_, query)):
        i = rows[k]
        if not violations or len(violations) <= len(out[i].violations):
            out[i] = _make_candidate(out[i].theta_T, out[i].kappa_T, path, PenetrationCost.name, violations, metrics)
            init[i] = path


def _retarget_rows(out, pairs, query) -> dict:
    """Candidate i's goal reached from neighbour j's path by minimum-norm Newton steps (batched
    planner.optimize.retarget); the neighbour's path itself where that fails."""
    warm = {}
    for order in sorted({out[j].path.order for _, j in pairs}):
        group = [(i, j) for i, j in pairs if out[j].path.order == order]
        coeffs = np.array([out[j].path.coeffs for _, j in group])
        lengths = np.array([out[j].path.length for _, j in group])
        starts = np.tile(query.start, (len(group), 1))
        coeffs, lengths, ok = polish_batch(starts, _goals(out, [i for i, _ in group], query), coeffs, lengths)
        for k, (i, j) in enumerate(group):
            warm[i] = CurvaturePath(tuple(query.start[:3]), coeffs[k], float(lengths[k])) if ok[k] else out[j].path
    return warm


def _worth_deforming(c: Candidate, query: PlanQuery) -> bool:
    if c.path is None or c.status == FEASIBLE:
        return False
    if query.method != "sting":
        return COLLISION in c.violations
    excess = max(c.max_abs_kappa / query.kappa_max, c.max_abs_dkappa / query.dkappa_max)
    return excess <= DEFORM_SCREEN


def select(candidates: list[Candidate], weights) -> tuple[list[Candidate], int | None]:
    """Eq. 10 over the feasible candidates: C = a phi/max phi + b (1 - psi/max psi) + g eta/max eta
    (phi length, psi minimum clearance, eta accumulated risk). Returns candidates with `cost` set
    and the index of the minimum (the first on ties), or None when none is feasible."""
    feasible = [i for i, c in enumerate(candidates) if c.status == FEASIBLE]
    if not feasible:
        return candidates, None
    alpha, beta, gamma = weights
    phi = np.array([candidates[i].length for i in feasible])
    psi = np.array([candidates[i].min_clearance_mm for i in feasible])
    eta = np.array([candidates[i].risk for i in feasible])

    def ratio(v):
        return v / v.max() if v.max() > 0 else np.zeros_like(v)

    cost = alpha * ratio(phi) + beta * (1 - ratio(psi)) + gamma * ratio(eta)
    out = list(candidates)
    for i, c in zip(feasible, cost):
        out[i] = replace(candidates[i], cost=float(c))
    return out, feasible[int(np.argmin(cost))]


def plan_fan(query: PlanQuery, riskmap: RiskMap, field_: ClearanceField, cost=None) -> PlanResult:
    """Plan the fan of a query already validated for this map and clearance field: the library's
    front door, planner.plan, validates and then calls this."""
    timings = {}
    t0 = time.perf_counter()
    kappas = query.arrival_kappas or (query.target[2],)
    pairs = [(th, k) for k in kappas for th in query.thetas]
    goals = np.array([[query.target[0], query.target[1], th, k] for th, k in pairs])
    cubics = solve_cubic_batch(np.tile(query.start, (len(pairs), 1)), goals)
    timings["cubic_fan"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    solved = [res.path for res in cubics if res.success]
    verdicts = iter(evaluate_batch(solved, riskmap, field_, query))
    candidates = []
    for (th, k), res in zip(pairs, cubics):
        if res.success:
            violations, metrics = next(verdicts)
            candidates.append(_make_candidate(th, k, res.path, "cubic", violations, metrics))
        else:
            candidates.append(Candidate(th, k, NO_CONVERGENCE, (), None, "cubic"))
    timings["evaluate_cubics"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    if query.method == "sting" and query.optimizer == "batched":
        candidates = _deform_batched(candidates, query, riskmap, field_)
    elif query.method != "cubic":
        cost = cost or obstacle_costs(riskmap, field_, query.method)
        previous = None
        for i, c in enumerate(candidates):
            if _worth_deforming(c, query):
                neighbour = previous if previous is not None and previous.stage != "cubic" else None
                candidates[i] = _deform(c, query, cost, riskmap, field_, neighbour)
            previous = candidates[i] if candidates[i].status == FEASIBLE else None
    timings["obstacle_optimisation"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    candidates, selected = select(candidates, query.weights)
    timings["selection"] = time.perf_counter() - t0
    return PlanResult(query, candidates, selected, timings)

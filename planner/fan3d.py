"""A fan of 3-D candidate paths over arrival directions in a cone, their feasibility, and eq. 10
selection: the 3-D twin of planner.fan, sharing its evaluation and selection (planner.evaluation)
and its Levenberg-Marquardt loop (planner.batch_optimize). World frame of planner.frame3d (RAS,
mm), curvatures in 1/mm.

Methods, for candidates whose cubic is infeasible:
  cubic     none: the cubic fan only.
  sting     order 4, then max_order, minimising the penetration cost of the 3-D clearance field
            with |kappa| and |dkappa/ds| as constraints inside the optimisation, for every
            infeasible cubic within planner.fan.DEFORM_SCREEN of the curvature bounds.
"""

import math
import time
from dataclasses import dataclass

import numpy as np

from planner.batch_optimize3d import BatchProblem3D, optimize_batch_3d
from planner.cspace3d import ClearanceField3D
from planner.evaluation import accumulated_risk, evaluate_in_chunks, select, with_verdict
from planner.fan import CLEARANCE_SPACING_MM, EVALUATE_CHUNK, PlanResult, deform_in_orders, worth_deforming
from planner.names import NO_CONVERGENCE
from planner.path3d import CurvaturePath3D, curvature_bounds_3d_batch, frame_from_tangent, pad_coeffs, sample_paths_3d
from planner.spiral3d import solve_cubic3d_arrays
from planner.volume import RiskVolume

METHODS_3D = ("sting", "cubic")
_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


@dataclass(frozen=True)
class PlanQuery3D:
    """What to plan in 3-D: the start point [mm] and frame R0 = [T0 N1 N2] (rows of the tuple are
    the matrix rows), the start curvature (kappa1, kappa2) [1/mm], the target point and arrival
    curvature, the unit arrival tangents of the fan, limits, eq. 10 weights and the method."""

    start_p: tuple[float, float, float]
    start_R: tuple[tuple[float, float, float], ...]
    start_kappa: tuple[float, float]
    target_p: tuple[float, float, float]
    target_kappa: tuple[float, float]
    directions: tuple[tuple[float, float, float], ...]
    kappa_max: float
    dkappa_max: float
    clearance_mm: float
    weights: tuple[float, float, float] = (1 / 3, 1 / 3, 1 / 3)
    method: str = "sting"
    max_order: int = 7


@dataclass(frozen=True)
class Candidate3D:
    """One 3-D candidate and its evaluation (the fields of planner.fan.Candidate, with the
    arrival tangent `direction` and curvature vector `kappa_T` in place of theta_T, kappa_T)."""

    direction: tuple[float, float, float]
    kappa_T: tuple[float, float]
    status: str
    violations: tuple[str, ...]
    path: CurvaturePath3D | None
    stage: str
    length: float | None = None
    min_clearance_mm: float | None = None
    risk: float | None = None
    max_abs_kappa: float | None = None
    max_abs_dkappa: float | None = None
    cost: float | None = None

    @property
    def order(self) -> int | None:
        return self.path.order if self.path is not None else None


def cone_directions(axis, half_angle_rad: float, count: int) -> np.ndarray:
    """`count` unit vectors (count, 3) spread evenly over the spherical cap of half-angle
    `half_angle_rad` around `axis` (a Fibonacci spiral, equal area per direction): the first is
    the axis itself, the last lies on the rim."""
    F = frame_from_tangent(np.asarray(axis, float) / np.linalg.norm(axis))
    i = np.arange(count)
    cos_t = 1.0 - (1.0 - math.cos(half_angle_rad)) * (i / max(count - 1, 1))
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t**2))
    phi = i * _GOLDEN_ANGLE
    return (cos_t[:, None] * F[:, 0] + (sin_t * np.cos(phi))[:, None] * F[:, 1]
            + (sin_t * np.sin(phi))[:, None] * F[:, 2])


def evaluate_batch_3d(paths: list[CurvaturePath3D], volume: RiskVolume, field_: ClearanceField3D, limits):
    """(violations, metrics) of each 3-D path: exact curvature bounds (path3d.curvature_bounds_3d_batch);
    the certified clearance (planner.clearance) and the risk of the voxel under the path (nearest voxel centre),
    sampled every 0.25 mm or less and accumulated as in 2-D (planner.evaluation). Samples
    outside the volume count as clearance 0 and risk 1."""
    groups = [range(k, min(k + EVALUATE_CHUNK, len(paths))) for k in range(0, len(paths), EVALUATE_CHUNK)]

    def figures(group):
        s, points, _ = sample_paths_3d(group, CLEARANCE_SPACING_MM)
        inside = volume.grid.contains(points)
        voxel = np.clip(np.rint(volume.grid.world_to_voxel(points)).astype(int), 0, np.array(volume.grid.shape) - 1)
        eta = accumulated_risk(s, inside, volume.risk_at((voxel[..., 0], voxel[..., 1], voxel[..., 2])))
        c1, c2 = pad_coeffs([p.coeffs1 for p in group], [p.coeffs2 for p in group])
        max_k, max_dk = curvature_bounds_3d_batch(c1, c2, [p.length for p in group])
        return field_.certified_clearance(s, points, max_k, limits.clearance_mm), eta, max_k, max_dk

    return evaluate_in_chunks(paths, groups, figures, limits)


def plan_fan_3d(query: PlanQuery3D, volume: RiskVolume, field_: ClearanceField3D) -> PlanResult:
    """Plan the fan of a validated 3-D query (planner.workspace3d validates): the cubic for every
    arrival direction, their evaluation, the batched obstacle optimisation of the worthwhile
    infeasible ones (method sting) and eq. 10 selection. The PlanResult holds Candidate3D."""
    timings = {}
    t0 = time.perf_counter()
    B = len(query.directions)
    start_p, start_R = np.tile(query.start_p, (B, 1)), np.tile(np.array(query.start_R), (B, 1, 1))
    start_k, goal_p = np.tile(query.start_kappa, (B, 1)), np.tile(query.target_p, (B, 1))
    goal_T, goal_k = np.array(query.directions, float), np.tile(query.target_kappa, (B, 1))
    cubics = solve_cubic3d_arrays(start_p, start_R, start_k, goal_p, goal_T, goal_k)
    timings["cubic_fan"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    paths = [CurvaturePath3D(start_p[i], start_R[i], cubics.coeffs1[i], cubics.coeffs2[i], cubics.length[i])
             if ok else None for i, ok in enumerate(cubics.success)]
    verdicts = iter(evaluate_batch_3d([p for p in paths if p is not None], volume, field_, query))
    unsolved = [Candidate3D(tuple(d), tuple(query.target_kappa), NO_CONVERGENCE, (), None, "cubic")
                for d in query.directions]
    candidates = [with_verdict(c, p, "cubic", *next(verdicts)) if p is not None else c for c, p in zip(unsolved, paths)]
    timings["evaluate_cubics"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    if query.method == "sting":
        problem = BatchProblem3D(start_p, start_R, start_k, goal_p, goal_T, goal_k, query.kappa_max,
                                 query.dkappa_max, field_)
        todo = [i for i, c in enumerate(candidates) if worth_deforming(c, query)]
        deform_in_orders(candidates, todo, {i: candidates[i].path for i in todo}, sorted({4, query.max_order}),
                         _optimiser_3d(problem), lambda paths: evaluate_batch_3d(paths, volume, field_, query))
    timings["obstacle_optimisation"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    candidates, selected = select(candidates, query.weights)
    timings["selection"] = time.perf_counter() - t0
    return PlanResult(query, candidates, selected, timings)


def _optimiser_3d(problem: BatchProblem3D):
    """planner.fan.deform_in_orders' `optimise` for the rows of a 3-D fan problem
    (planner.batch_optimize3d.optimize_batch_3d)."""
    def optimise(chunk, order, init, accept):
        mine = problem.rows(np.array(chunk))

        def path(k, c1, c2, S):
            return CurvaturePath3D(mine.start_p[k], mine.start_R[k], c1, c2, S)

        def offer(batch_rows, c1, c2, S):
            return accept([path(k, *v) for k, *v in zip(batch_rows, c1, c2, S)])

        c1, c2 = pad_coeffs([init[i].coeffs1 for i in chunk], [init[i].coeffs2 for i in chunk])
        outcome = optimize_batch_3d(mine, c1, c2, np.array([init[i].length for i in chunk]), order, offer)
        paths = [path(k, outcome.coeffs[k, 0], outcome.coeffs[k, 1], outcome.length[k]) if ok else None
                 for k, ok in enumerate(outcome.success)]
        return paths, np.where(outcome.success, outcome.merit, np.inf)

    return optimise

"""OMPL RRT* as both planning benchmarks run it (bench_plan.py in 2-D, bench_plan3d.py in 3-D):
shortest path, stopped at the first solution or after `seconds`."""

import time


def solve_rrt_star(ss, stop_at_first: bool, seconds: float):
    """(elapsed [s], the exact solution path or None) of RRT* on an ompl.geometric.SimpleSetup
    whose space, validity checker, start and goal are set. With stop_at_first, an infinite cost
    threshold, which any path meets, makes RRT* stop at its first solution."""
    from ompl import base as ob
    from ompl import geometric as og

    si = ss.getSpaceInformation()
    objective = ob.PathLengthOptimizationObjective(si)
    if stop_at_first:
        objective.setCostThreshold(ob.Cost(float("inf")))
    ss.setOptimizationObjective(objective)
    ss.setPlanner(og.RRTstar(si))
    ss.setup()
    t0 = time.perf_counter()
    ss.solve(seconds)
    elapsed = time.perf_counter() - t0
    return elapsed, ss.getSolutionPath() if ss.haveExactSolutionPath() else None

"""sting-sim's planning library: risk maps, configuration space, curvature-polynomial paths.

numpy, scipy and OpenCV only; it never imports Drake. Units are mm, rad and 1/mm throughout, in
the world frame described in `planner.frame`. The front door:

    from planner import Workspace, plan
    ws = Workspace.from_scenario("default")      # or Workspace(riskmap, probe)
    result = plan(ws.query(start=..., target=..., thetas=...), ws)
"""

from planner.cspace import ClearanceField, build_clearance_field
from planner.curvature_path import CurvaturePath, PathSamples
from planner.errors import InputError
from planner.fan import Candidate, PlanQuery, PlanResult
from planner.frame import Grid
from planner.probe import ProbeModel, load_probe
from planner.riskmap import LEVEL_NAMES, LEVELS, RiskMap, load_riskmap
from planner.scenario import load_scenario
from planner.spiral import SpiralResult, solve_cubic, solve_cubic_batch
from planner.workspace import Workspace, plan

__all__ = [
    "Candidate", "ClearanceField", "CurvaturePath", "Grid", "InputError", "LEVELS", "LEVEL_NAMES",
    "PathSamples", "PlanQuery", "PlanResult", "ProbeModel", "RiskMap", "SpiralResult", "Workspace",
    "build_clearance_field", "load_probe", "load_riskmap", "load_scenario", "plan", "solve_cubic",
    "solve_cubic_batch",
]

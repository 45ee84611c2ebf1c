"""sting-sim's planning library: risk maps, configuration space, curvature-polynomial paths.

numpy, scipy and OpenCV only; it never imports Drake. Units are mm, rad and 1/mm throughout, in
the world frame described in `planner.frame`.
"""

from planner.cspace import ClearanceField, build_clearance_field
from planner.curvature_path import CurvaturePath, PathSamples
from planner.errors import InputError
from planner.frame import Grid
from planner.probe import ProbeModel, load_probe
from planner.riskmap import LEVEL_NAMES, LEVELS, RiskMap, load_riskmap
from planner.spiral import SpiralResult, solve_cubic, solve_cubic_batch

__all__ = [
    "ClearanceField", "CurvaturePath", "Grid", "InputError", "LEVELS", "LEVEL_NAMES", "PathSamples",
    "ProbeModel", "RiskMap", "SpiralResult", "build_clearance_field", "load_probe", "load_riskmap",
    "solve_cubic", "solve_cubic_batch",
]

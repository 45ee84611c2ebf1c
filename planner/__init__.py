"""sting-sim's planning library: risk maps, configuration space, curvature-polynomial paths.

numpy, scipy and OpenCV (and nibabel for risk volumes, loaded on use); it never imports Drake.
Units are mm, rad and 1/mm throughout, in the world frame described in `planner.frame` (3-D:
`planner.frame3d`). The front door:

    from planner import Workspace, plan
    ws = Workspace.from_scenario("default")      # or Workspace(riskmap, probe)
    result = plan(ws.query(start=..., target=..., thetas=...), ws)

and in 3-D, on a risk volume (planner.workspace3d):

    ws = Workspace3D.from_scenario("default3d")   # or Workspace3D(volume, probe)
    result = plan(ws.query(cone_deg=10.0), ws)
"""

import importlib

# Names are imported on first use (PEP 562), so that `import planner.errors` or a command that
# needs only part of the library does not load OpenCV, scipy.optimize and the rest.
_EXPORTS = {
    "ClearanceField": "planner.cspace", "build_clearance_field": "planner.cspace",
    "CurvaturePath": "planner.curvature_path", "PathSamples": "planner.curvature_path",
    "InputError": "planner.errors",
    "Candidate": "planner.fan", "PlanQuery": "planner.fan", "PlanResult": "planner.fan",
    "Grid": "planner.frame",
    "ProbeModel": "planner.probe", "load_probe": "planner.probe",
    "LEVELS": "planner.riskmap", "LEVEL_NAMES": "planner.riskmap", "RiskMap": "planner.riskmap",
    "load_riskmap": "planner.riskmap",
    "load_scenario": "planner.scenario",
    "VoxelGrid": "planner.frame3d", "RiskVolume": "planner.volume", "load_risk_volume": "planner.volume",
    "save_risk_volume": "planner.volume", "ClearanceField3D": "planner.cspace3d",
    "build_clearance_field_3d": "planner.cspace3d",
    "SpiralResult": "planner.spiral", "solve_cubic": "planner.spiral", "solve_cubic_batch": "planner.spiral",
    "Workspace": "planner.workspace", "plan": "planner.workspace", "plan_many": "planner.workspace",
    "Workspace3D": "planner.workspace3d", "PlanQuery3D": "planner.fan3d", "Candidate3D": "planner.fan3d",
    "CurvaturePath3D": "planner.path3d", "load_scenario_3d": "planner.scenario3d",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'planner' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__():
    return __all__

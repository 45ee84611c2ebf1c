"""The bundled probe models, maps, risk volume and scenarios. The checkout's data/ and models/ folders ship
inside the wheel as planner/data and planner/models (see pyproject.toml); in a checkout or an
editable install they are found beside the package instead."""

from importlib.resources import files
from pathlib import Path

from planner.errors import InputError
from planner.io import as_path


def _bundled(name: str) -> Path:
    installed = Path(str(files("planner"))) / name
    return installed if installed.is_dir() else Path(__file__).resolve().parents[1] / name


DATA = _bundled("data")
MODELS = _bundled("models")
SCENARIOS = DATA / "scenarios"
DEFAULT_PROBE = MODELS / "sting_4mm.toml"
DEFAULT_MAP = DATA / "maps" / "mni_coronal_y-8.png"
MNI_RISK_VOLUME = DATA / "volumes" / "mni152_risk.nii.gz"
FREESURFER_ASEG_MAP = DATA / "maps" / "freesurfer_aseg.toml"  # riskmap --labels, by FreeSurfer names
DEFAULT_SCENARIO = SCENARIOS / "default.toml"


def resolve_scenario(name_or_path) -> Path:
    """A scenario file: an existing path, else the bundled scenario of that name ('default',
    'left', 'paper'; with or without '.toml'). InputError names the bundled ones otherwise."""
    path = as_path(name_or_path, "the scenario")
    if path.is_file():
        return path
    bundled = SCENARIOS / (path.name if path.suffix == ".toml" else f"{path.name}.toml")
    if path.parent == Path(".") and bundled.is_file():
        return bundled
    names = ", ".join(sorted(p.stem for p in SCENARIOS.glob("*.toml")))
    raise InputError(f"scenario not found: {name_or_path} (bundled scenarios: {names})")

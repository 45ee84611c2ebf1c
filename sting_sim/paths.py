"""Where the bundled probe models, maps and scenarios live (the repository checkout)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
DATA = ROOT / "data"
DEFAULT_PROBE = MODELS / "sting_4mm.toml"
DEFAULT_MAP = DATA / "maps" / "mni_coronal_y-8.png"

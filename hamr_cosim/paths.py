"""Where the project's data lives.  The package is installed editable from the repository, so the
repository's data folders (mechanical/, electrical/, scenarios/) sit beside it."""

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
ROBOT_DIR = REPO_ROOT / "mechanical" / "hamr_vi"
SCENARIO_DIR = REPO_ROOT / "scenarios"

"""pipebolt application: CLI, runner, demo, campaign, controller process."""

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = REPO_ROOT / "config"

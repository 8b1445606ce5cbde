"""Load config/*.toml into the typed models. The file names the README and the tests use."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from backends.sim.config import SimConfig
from controller import config_checks
from controller.config import ControllerConfig, explain_error, read_toml
from controller.errors import ConfigError

from . import CONFIG_DIR, REPO_ROOT

DEFAULT_CONFIG = CONFIG_DIR / "pipebolt.toml"


class RecordingConfig(BaseModel):
    """What the controller session records besides the run store ([recording])."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    mcap: bool = Field(
        True,
        description="write each run as <data-dir>/mcap/run-<id>.mcap on the writer thread "
        "(docs/mcap.md); false: only the run store (GET .../run.mcap still builds it from the CSV)",
    )


class AppConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    controller: ControllerConfig = ControllerConfig()
    sim: SimConfig = SimConfig()
    recording: RecordingConfig = RecordingConfig()


def load_config(path: str | Path | None = None) -> AppConfig:
    """Read and validate a TOML file, the cross-field checks included (controller.config_checks).
    Raises ConfigError naming the file and, one line each, every field, its value and what is
    allowed."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    data = read_toml(path)
    try:
        app = AppConfig.model_validate(data)
    except ValidationError as exc:
        lines = [explain_error(e, AppConfig) for e in exc.errors()]
        raise _invalid(path, lines) from None
    lines = ["controller." + line for line in config_checks.problems(app.controller)]
    if lines:
        raise _invalid(path, lines)
    return app


def _invalid(path: Path, lines: list[str]) -> ConfigError:
    return ConfigError(f"{path}: invalid configuration:\n  " + "\n  ".join(lines))


def resolve(path: str) -> Path:
    """A path from the config, relative to the repo root unless absolute."""
    p = Path(path)
    return p if p.is_absolute() else REPO_ROOT / p


def with_updates(cfg: BaseModel, updates: dict) -> BaseModel:
    """Deep-merge `updates` into a frozen model and validate the result."""

    def merge(base: dict, upd: dict) -> dict:
        out = dict(base)
        for k, v in upd.items():
            out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
        return out

    return type(cfg).model_validate(merge(cfg.model_dump(), updates))

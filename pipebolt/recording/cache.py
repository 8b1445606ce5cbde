"""A run's MCAP file for GET /runs/{id}/run.mcap (the server process): the one the controller
wrote, or else one built now from the stored telemetry CSV and summary (and kept in the same
place).

Building needs the robot and the task (URDF, hole, spiral) the run had: the server is not
told the controller's configuration file, so it uses the default one (config/pipebolt.toml)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from ..settings import AppConfig, load_config
from .files import mcap_path
from .record import run_metadata, write_run_mcap
from .recorded import Telemetry

log = logging.getLogger("pipebolt.mcap")


class McapMissingError(LookupError):
    """No such run, or no telemetry to build its file from (404)."""


def run_mcap_file(store: Any, data_dir: Path, run_id: int, app: AppConfig | None = None) -> Path:
    """The path of run `run_id`'s MCAP file, built first if there is none (with `app`'s robot
    and task, default: config/pipebolt.toml). Raises McapMissingError, or TelemetryError for a
    telemetry CSV that does not fit the robot."""
    path = mcap_path(data_dir, run_id)
    if path.exists():
        return path
    run = store.get_run(run_id)
    if run is None:
        raise McapMissingError(f"run {run_id} not found")
    body = store.telemetry_csv(run_id)
    if body is None:
        raise McapMissingError(
            f"run {run_id} has no telemetry yet (state {run['state']}): no MCAP to build"
        )
    summary = dict(run["summary"])
    summary.setdefault("result", run["result"])
    summary.setdefault("success", run["success"])
    meta = run_metadata(summary, run_id=run_id, state=run["state"], started_at=run["started_at"])
    stats = write_run_mcap(path, Telemetry.from_csv(body), app or load_config(), summary, meta)
    log.info("run %s: built %s from its telemetry (%d bytes)", run_id, path, stats.size_bytes)
    return path

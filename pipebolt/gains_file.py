"""The operator's gains, persisted in the data directory (gains.json): written atomically, so a
crash leaves the old file or the new one, never half of one."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

from pydantic import ValidationError

from controller.config import GainsConfig, explain_error
from controller.errors import ConfigError, PipeboltError


class GainsFile:
    def __init__(self, path: Path):
        self.path = path

    def load(self, check: Callable[[GainsConfig], object]) -> GainsConfig | None:
        """The saved gains (None if there are none), validated and passed through `check`
        (the loop's stability check); raises ConfigError naming the file if they are bad.

        All or nothing: a file that is not JSON, is cut short, or holds one bad value is
        refused whole (the session does not start), never applied in part, and never
        silently replaced by the configured gains (an engineer set these)."""
        if not self.path.exists():
            return None
        try:
            gains = GainsConfig.model_validate_json(self.path.read_bytes())
            check(gains)
        except ValidationError as exc:
            why = "; ".join(
                e["msg"] if e["type"] == "json_invalid" else explain_error(e, GainsConfig)
                for e in exc.errors()
            )
        except (PipeboltError, ValueError) as exc:
            why = str(exc)
        else:
            return gains
        raise ConfigError(
            f"{self.path}: saved gains are invalid: {why}. Nothing was applied: fix the file, "
            "or delete it to start with the configured gains"
        )

    def save(self, gains: GainsConfig) -> bytes | None:
        """Write gains atomically; returns the previous file's bytes (None: there was none)."""
        previous = self.path.read_bytes() if self.path.exists() else None
        tmp = self.path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(gains.model_dump(), indent=2) + "\n")
        os.replace(tmp, self.path)
        return previous

    def restore(self, previous: bytes | None) -> None:
        """Undo a save(): put back what it returned."""
        if previous is None:
            self.path.unlink(missing_ok=True)
        else:
            self.path.write_bytes(previous)

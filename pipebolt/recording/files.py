"""Where a run's MCAP file lives, and how one is written: atomically (tmp + rename).

`<data-dir>/mcap/run-<id>.mcap` (docs/mcap.md). Every reader and writer asks `mcap_path`."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

MCAP_DIR = "mcap"


def mcap_path(data_dir: str | Path, run_id: int) -> Path:
    """The MCAP recording of run `run_id` in the data directory."""
    return Path(data_dir) / MCAP_DIR / f"run-{run_id}.mcap"


def write_atomic(path: Path, write: Callable[[IO[bytes]], Any]) -> Any:
    """write(fh) into a temporary file beside `path`, fsync it, then rename it to `path`:
    a reader sees the whole file or none (two writers of the same file: the last one wins,
    both whole). Returns what write returned; on an error the temporary file is removed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            out = write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide the file from other users
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return out

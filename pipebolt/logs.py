"""Logging for the pipebolt processes: messages for the operator on stderr, one level option.

What a command prints as its result (JSON, where it wrote files, the URLs) stays on stdout;
warnings and errors go through the `pipebolt.*` loggers configured here. Other libraries'
loggers are left at Python's default (warnings and errors only)."""

from __future__ import annotations

import argparse
import logging
import sys

LEVELS = ("debug", "info", "warning", "error")
DEFAULT_LEVEL = "info"
FORMAT = "%(levelname)s %(name)s: %(message)s"


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever sys.stderr is when a record comes (rich's progress display and
    pytest's capture replace it after logging was configured)."""

    def __init__(self) -> None:
        logging.Handler.__init__(self)

    @property
    def stream(self):  # type: ignore[override]
        return sys.stderr


def add_log_level_option(parser: argparse.ArgumentParser, default=DEFAULT_LEVEL) -> None:
    parser.add_argument(
        "--log-level",
        type=str.lower,
        choices=LEVELS,
        default=default,
        help=f"least severe message shown on stderr (default: {DEFAULT_LEVEL})",
    )


def configure(level: str = DEFAULT_LEVEL) -> None:
    """Send the `pipebolt` loggers' records at `level` and above to stderr (idempotent)."""
    logger = logging.getLogger("pipebolt")
    for handler in [h for h in logger.handlers if isinstance(h, _StderrHandler)]:
        logger.removeHandler(handler)
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter(FORMAT))
    logger.addHandler(handler)
    logger.setLevel(level.upper())


def current_level() -> str:
    """The configured level's name, to hand to a child process (`--log-level`)."""
    return logging.getLevelName(logging.getLogger("pipebolt").getEffectiveLevel()).lower()

"""The two ways the controller refuses a command, each with its HTTP status (the link and the
server pass `status` and `field` on)."""

from __future__ import annotations

from controller.errors import PipeboltError


class Conflict(PipeboltError):  # noqa: N818 - the HTTP word
    """The command is refused in the current state (HTTP 409). The message says why."""

    status = 409


class Rejected(PipeboltError, ValueError):  # noqa: N818
    """An argument is invalid (HTTP 422): `field` names it, the message the allowed range."""

    status = 422

    def __init__(self, message: str, field: str = ""):
        super().__init__(message)
        self.field = field

"""The operator-link lease: the controller's watchdog on the operator's link.

While a run moves the arm (calibrating or running) the lease is *armed*: the operator's
clients renew it (the server forwards every authenticated request, `POST /heartbeat` and each
frame a telemetry websocket client sends, as a `renew` link message, docs/link-protocol.md).
When nobody has renewed for `timeout_s` the lease has *expired* and the session takes the
configured action (`on_link_loss`). Arming counts as a renewal: a run begins with a full
timeout of grace (the start request itself renewed it a moment before).

Pure bookkeeping on a clock passed in (CLOCK_MONOTONIC in the session, a fake one in tests);
the session asks `expired(now)` once per control cycle on its loop thread. `renew` may be
called from any thread: it stores one float (atomic under the GIL).
"""

from __future__ import annotations

import math
from typing import Any


class Lease:
    """timeout_s: no renewal for longer than this while armed: expired [s]; action: what the
    session does then ("hold", "retract", "continue"), shown in the status."""

    def __init__(self, timeout_s: float, action: str):
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"link_timeout_s = {timeout_s!r}: must be a finite number > 0 s")
        self.timeout_s = timeout_s
        self.action = action
        self.renewed_at = -math.inf  # the last renewal [s, the session's clock]
        self.renewed_by = ""
        self.renewed_robot_t: float | None = None  # robot time of the last renewal [s]
        self.renewals = 0
        self.armed = False
        self.tripped_at: float | None = None  # expired and not renewed since
        self.last_loss: dict[str, Any] | None = None  # the last link_lost event

    def renew(self, now: float, who: str = "", robot_t: float | None = None) -> None:
        """A client showed it is there (any thread); robot_t: the robot time then [s]."""
        self.renewed_at = now
        self.renewed_robot_t = robot_t
        self.renewed_by = who
        self.renewals += 1

    def arm(self, now: float, robot_t: float | None = None) -> None:
        """A run begins to move the arm: watch from now on, with a full timeout of grace."""
        self.armed = True
        self.tripped_at = None
        if now >= self.renewed_at:
            self.renewed_at, self.renewed_robot_t = now, robot_t

    def disarm(self) -> None:
        self.armed = False

    def age(self, now: float) -> float:
        """Time since the last renewal [s] (inf before the first)."""
        return now - self.renewed_at

    def expired(self, now: float) -> bool:
        """Armed, not renewed for longer than timeout_s, and not already reported."""
        return self.armed and self.tripped_at is None and now - self.renewed_at > self.timeout_s

    def trip(self, now: float, event: dict[str, Any]) -> None:
        """The session acted on the expiry: report it once until the next renewal."""
        self.tripped_at = now
        self.last_loss = event

    def restored(self) -> bool:
        """A renewal came after the trip (then the lease can trip again)."""
        if self.tripped_at is not None and self.renewed_at > self.tripped_at:
            self.tripped_at = None
            return True
        return False

    def view(self, now: float) -> dict[str, Any]:
        """The lease in the status (`lease`, docs/link-protocol.md)."""
        age = self.age(now)
        return {
            "enabled": True,
            "armed": self.armed,
            "age_s": None if math.isinf(age) else round(age, 4),
            "timeout_s": self.timeout_s,
            "on_link_loss": self.action,
            "renewals": self.renewals,
            "last_by": self.renewed_by or None,
            "tripped": self.tripped_at is not None,
            "last_loss": self.last_loss,
        }


DISABLED_VIEW: dict[str, Any] = {"enabled": False}  # a session without an operator link

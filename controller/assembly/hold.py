"""A condition that must hold continuously for a while before a phase acts on it."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class Hold:
    since: float | None = None  # when the condition last became true [s]; None: it is false

    def held(self, condition: bool, t: float, hold_s: float) -> bool:
        """True once `condition` has been true at every call for hold_s [s]."""
        if not condition:
            self.since = None
            return False
        if self.since is None:
            self.since = t
        return t - self.since >= hold_s

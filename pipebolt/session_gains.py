"""The session's gain commands: read, validate (shape, finite, sign, stability at dt), persist
and apply the admittance gains. A part of `Session` (pipebolt/session.py), which provides
`rig`, `app`, `gains_file`, `_start_lock` and `_call` (run on the loop thread)."""

from __future__ import annotations

from controller.config import GainsConfig
from controller.errors import ConfigError, UnstableGainsError

from .refusals import Rejected


class GainsCommands:
    def _load_gains(self) -> None:
        """Apply gains.json, if there is one, to the rig and the next runs' configuration."""
        gains = self.gains_file.load(self.rig.cycle.check_gains)
        if gains is not None:
            self.rig.cycle.set_gains(gains, ramp_s=0.0)
            self._set_app_gains(gains)

    def get_gains(self) -> dict:
        return self.rig.cycle.cfg.gains.model_dump()

    def set_gains(self, changes: dict, ramp_s: float = 0.5) -> dict:
        """Merge `changes` into the current gains, validate (shape, finite, sign, stability at
        dt), persist and apply atomically with a ramp. Raises Rejected naming the field;
        on error nothing changes."""
        with self._start_lock:  # a run being prepared takes the gains it started with
            gains = self.check_gains(changes)
            previous = self.gains_file.save(gains)
            try:
                self._call(lambda: self._apply_gains(gains, ramp_s))
            except Exception:
                self.gains_file.restore(previous)
                raise
        return gains.model_dump()

    def check_gains(self, changes: dict) -> GainsConfig:
        """The current gains with `changes` applied, validated by GainsConfig (the one schema
        of the bounds) and for stability at dt. Raises Rejected naming the field."""
        try:
            gains = self.rig.cycle.cfg.gains.with_changes(changes)
        except ConfigError as exc:
            raise Rejected(str(exc), exc.field) from None
        try:
            self.rig.cycle.check_gains(gains)
        except UnstableGainsError as exc:
            raise Rejected(str(exc), exc.field or "gains") from None
        except ConfigError as exc:
            raise Rejected(str(exc), "filter_cutoff_hz") from None
        return gains

    def _apply_gains(self, gains: GainsConfig, ramp_s: float) -> None:
        self.rig.cycle.set_gains(gains, ramp_s)
        self._set_app_gains(gains)

    def _set_app_gains(self, gains: GainsConfig) -> None:
        ctl = self.app.controller.model_copy(update={"gains": gains})
        self.app = self.app.model_copy(update={"controller": ctl})

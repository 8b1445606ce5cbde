"""The checks of a ControllerConfig that need more than one field, or the control math.

pipebolt.settings.load_config runs them when a file is loaded, so a bad file fails there with
the file, the field, the value and what is allowed, not with a traceback from deep inside a
run. The parts check again where they are built (AdmittanceRule, LowPass,
AssemblyStateMachine), and ControlCycle.check_gains on every gain change.

- The gains are stable at dt with the admittance rule's margin (check_stability). A phase
  only ever zeroes the stiffness of force axes or scales mass and damping by factors >= 1
  (contact stiffness, seek speed, screw.compliance_slowdown), which never raises
  dt (2 B + dt K) / M: those variants are stable whenever the base set is.
- The wrench filter's cut-off is below the Nyquist frequency 1 / (2 dt).
- The search spiral's pitch cannot step over the hole (check_pitch, capture_radius_m).
"""

from __future__ import annotations

import numpy as np

from .admittance import AdmittanceGains, check_stability
from .config import ControllerConfig
from .errors import ConfigError, SpiralPitchError, UnstableGainsError
from .filters import LowPass
from .spiral import ConstantSpeedSpiral, check_pitch


def problems(cfg: ControllerConfig) -> list[str]:
    """Every cross-field problem of `cfg`, one line each, 'field...: why' with the field's
    dotted path in ControllerConfig and its value (empty: none)."""
    found = []
    g = cfg.gains
    try:
        base = AdmittanceGains(np.asarray(g.mass), np.asarray(g.damping), np.asarray(g.stiffness))
        check_stability(base, cfg.dt)
    except UnstableGainsError as exc:  # its message starts with the field, axis and value
        found.append(f"gains.{exc}")
    try:
        LowPass(g.filter_cutoff_hz, cfg.dt)
    except ConfigError as exc:
        found.append(f"gains.filter_cutoff_hz: {exc}")
    s = cfg.search
    try:  # either kind of spiral grows by pitch_m per turn
        check_pitch(ConstantSpeedSpiral(s.pitch_m, s.path_speed_mps), s.capture_radius_m)
    except SpiralPitchError as exc:
        found.append(f"search.pitch_m = {s.pitch_m!r}: {exc}")
    return found

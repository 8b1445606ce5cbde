"""Typed errors. Every message says what was wrong and what is allowed."""


class PipeboltError(Exception):
    """Base class of every error pipebolt raises on purpose."""


class ConfigError(PipeboltError, ValueError):
    """A configuration value is missing, malformed or out of range; `field` names it when known
    (a dotted path below the checked model, e.g. ``mass`` or ``search.pitch_m``)."""

    def __init__(self, message: str, field: str = ""):
        super().__init__(message)
        self.field = field


class FrameNotFoundError(PipeboltError, KeyError):
    """A frame name is not in the robot model."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class IKError(PipeboltError, RuntimeError):
    """Inverse kinematics did not converge or hit a joint limit."""


class UnstableGainsError(PipeboltError, ValueError):
    """Admittance gains that the discrete loop cannot run stably at its period."""

    def __init__(self, message: str, field: str = "", axis: int | None = None):
        super().__init__(message)
        self.field = field
        self.axis = axis


class SpiralPitchError(PipeboltError, ValueError):
    """A spiral whose pitch would step over the hole."""


class CalibrationError(PipeboltError, ValueError):
    """Calibration samples that cannot identify the payload (too few, degenerate, malformed)."""


class BackendError(PipeboltError, RuntimeError):
    """A backend failed to configure, activate, read or write."""

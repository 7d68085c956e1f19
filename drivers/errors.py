"""Driver errors (part of spfinger's one exception hierarchy)."""

from __future__ import annotations

from spfinger.kinematics.errors import SpfingerError

__all__ = ["DriveError", "DriveSilentError", "DriveTimeoutError", "EmergencyError",
           "SdoError"]


class DriveError(SpfingerError, RuntimeError):
    """A drive or the bus failed; the motors have been stopped when this is raised."""


class SdoError(DriveError):
    """An SDO transfer was aborted or timed out (names node, object and abort code)."""


class DriveTimeoutError(DriveError):
    """A drive did not reach a state or mode in time."""


class DriveSilentError(DriveError):
    """A drive stopped answering the SYNC cycle (watchdog)."""


class EmergencyError(DriveError):
    """A drive sent an EMCY frame."""

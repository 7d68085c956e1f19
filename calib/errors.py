"""Errors of the calibration stages (one hierarchy with the rest of spfinger)."""

from __future__ import annotations

from spfinger.kinematics.errors import InputError, SpfingerError

__all__ = ["CalibrationError", "IdentifiabilityError", "TooFewPosesError"]


class CalibrationError(SpfingerError, RuntimeError):
    """The fit failed: it diverged, or left loops unclosable."""


class IdentifiabilityError(CalibrationError):
    """The poses do not determine what must be identified (degenerate pose set)."""


class TooFewPosesError(IdentifiabilityError, InputError):
    """Fewer measurements than unknowns; the message says how many poses are needed."""

    def __init__(self, message: str, needed: int) -> None:
        self.needed = needed
        InputError.__init__(self, message)

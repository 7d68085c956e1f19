"""From motor readings to motor positions: what a reading model in a parameter file means.

The abduction motor's only feedback is analog Hall sensors, whose interpolated position
carries a cyclic error; a calibrated file may carry one harmonic of it (``hall``: period,
``sin``, ``cos``). Both the calibration (which estimates it) and the controller (which
corrects every reading with it) use this one definition.
"""

from __future__ import annotations

import numpy as np

__all__ = ["hall_error"]


def hall_error(reading: np.ndarray, period: float, coef: np.ndarray) -> np.ndarray:
    """The Hall interpolation error (rad, shaped like ``reading``) at m1 readings (rad):
    ``a·sin(2π·r/P) + c·cos(2π·r/P)`` with ``coef = (a, c)``, ``P = period``.

    The motor sits at ``reading − hall_error(reading)``: first order in the error, which
    is all an error of a few mrad over a period of about 0.2 rad needs.
    """
    w = 2.0 * np.pi * np.asarray(reading, dtype=float) / period
    return coef[0] * np.sin(w) + coef[1] * np.cos(w)

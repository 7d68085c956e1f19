"""From motor readings to motor positions: what a reading model in a parameter file means.

The abduction motor's only feedback is analog Hall sensors, whose interpolated position
carries a cyclic error; a calibrated file may carry one harmonic of it (``hall``: period,
``sin``, ``cos``). Both the calibration (which estimates it) and the controller (which
corrects every reading with it) use this one definition.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "APPROACHES",
    "hall_error",
    "joint_side_from_readings",
    "reading_sections",
    "readings_from_joint_side",
]

#: how the motors approached the poses: "below" (from smaller readings: the joint sits
#: b/2 behind, ``reading − b/2``), "above" (``reading + b/2``), or "none" (readings taken
#: as they are)
APPROACHES = ("below", "above", "none")


def hall_error(reading: np.ndarray, period: float, coef: np.ndarray) -> np.ndarray:
    """The Hall interpolation error (rad, shaped like ``reading``) at m1 readings (rad):
    ``a·sin(2π·r/P) + c·cos(2π·r/P)`` with ``coef = (a, c)``, ``P = period``.

    The motor sits at ``reading − hall_error(reading)``: first order in the error, which
    is all an error of a few mrad over a period of about 0.2 rad needs.
    """
    w = 2.0 * np.pi * np.asarray(reading, dtype=float) / period
    return coef[0] * np.sin(w) + coef[1] * np.cos(w)


def reading_sections(params: object) -> list[str]:
    """The reading-model sections a parameter set carries (``backlash``, ``hall``)."""
    extra = getattr(params, "extra", {})
    return [k for k in ("backlash", "hall") if extra.get(k) is not None]


def _model(params: object) -> tuple[np.ndarray, tuple[float, np.ndarray] | None]:
    from spfinger.kinematics.sections import Backlash, HallError, section_of

    bl = section_of(params, Backlash)
    hall = section_of(params, HallError)
    return (np.zeros(3) if bl is None else bl.values.copy(),
            None if hall is None else (hall.period, hall.coefficients))


def _side(approach: str) -> float:
    if approach not in APPROACHES:
        raise ValueError(f"approach is one of {', '.join(APPROACHES)} (got {approach!r})")
    return {"below": -1.0, "above": 1.0, "none": 0.0}[approach]


def joint_side_from_readings(params: object, readings: np.ndarray, approach: str
                             ) -> np.ndarray:
    """(n, 3) joint-side motor positions from readings (n, 3) that approached their poses
    from ``approach``: the Hall correction of m1 (the motor sits at ``r − hall(r)``), then
    the joint ``b/2`` behind the motor (the calibration's convention); ``"none"`` leaves
    the readings as they are."""
    s = _side(approach)
    M = np.array(readings, dtype=float, ndmin=2)
    if s == 0.0:
        return M
    b, hall = _model(params)
    if hall is not None:
        M[:, 0] -= hall_error(M[:, 0], *hall)
    return M + s * 0.5 * b[None, :]


def readings_from_joint_side(params: object, joint_side: np.ndarray, approach: str
                             ) -> np.ndarray:
    """The inverse of :func:`joint_side_from_readings`: what the encoders read with the
    joints at ``joint_side`` (n, 3) after an approach from ``approach`` (the reading whose
    Hall-corrected value is the motor's, by Newton's method)."""
    s = _side(approach)
    M = np.array(joint_side, dtype=float, ndmin=2)
    if s == 0.0:
        return M
    b, hall = _model(params)
    R = M - s * 0.5 * b[None, :]
    if hall is not None:
        period, coef = hall
        m = R[:, 0].copy()
        r = m + hall_error(m, period, coef)
        k = 2.0 * np.pi / period
        for _ in range(6):               # r − h(r) = m; |h'| ≪ 1: converges in a few
            w = k * r
            slope = 1.0 - k * (coef[0] * np.cos(w) - coef[1] * np.sin(w))
            r = r - (r - hall_error(r, period, coef) - m) / slope
        R[:, 0] = r
    return R

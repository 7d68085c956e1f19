"""Drive identification: each motor's velocity loop as a gain, a first-order lag and a
transport delay.

The same stages as the geometric calibration, on the drives instead of the linkage:

- collect (:func:`collect_steps`): from a pose in the middle of the motor box, one motor at
  a time runs a velocity pattern (+v, rest, −v, rest) while the others hold; its reading is
  recorded every control period. Only the finger interface is used (read, command, sync,
  stop), so it runs on hardware, over CAN and on the simulator alike;
- identify (:func:`identify_axis`): least squares of the exact discrete response of
  ``v̇ = (g·u(t − d·T) − v)/τ`` (piecewise-constant commands) to the readings, for delays
  d = 0…3 periods, the best d kept; σ from the fit's Jacobian;
- write: :meth:`DriveIdentification.to_extra` is the parameter file's ``drives`` entry,
  which path following uses (:class:`spfinger.planners.task.DriveModel`).

The readings are the motor side, so the transmission's backlash does not enter; a Hall
sensor's interpolation error does, as a small misfit (the RMS is reported).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.optimize

from spfinger.calib.errors import CalibrationError

if TYPE_CHECKING:  # the planners own the finger interface; calib uses it for typing only
    from spfinger.planners.interface import Finger

__all__ = ["AxisFit", "DriveIdentification", "StepRecord", "collect_steps", "identify_axis",
           "identify_drives"]

AXES = ("m1", "m2", "m3")


@dataclass(frozen=True)
class StepRecord:
    """One axis' experiment: the velocity command held over each period (k,) and the reading
    at the end of it (k,), plus the reading before the first command."""

    axis: int
    period: float
    commands: np.ndarray
    readings: np.ndarray
    start: float


@dataclass(frozen=True)
class AxisFit:
    """Identified velocity loop of one motor (units of its reading: rad or mm)."""

    axis: int
    tau_s: float
    velocity_gain: float
    delay_periods: int
    tau_sigma_s: float
    gain_sigma: float
    rms: float                  # misfit of the readings, reading units
    travel: float               # peak-to-peak motion in the experiment, reading units


@dataclass(frozen=True)
class DriveIdentification:
    axes: tuple[AxisFit, AxisFit, AxisFit]

    def to_extra(self, source: str) -> dict[str, Any]:
        """The parameter file's ``drives`` entry (written by its owner,
        :class:`spfinger.kinematics.sections.DriveModel`)."""
        from spfinger.kinematics.sections import DriveModel

        return DriveModel(
            [a.tau_s for a in self.axes], [a.velocity_gain for a in self.axes],
            [a.delay_periods for a in self.axes],
            info={"std": {"tau_s": [a.tau_sigma_s for a in self.axes],
                          "velocity_gain": [a.gain_sigma for a in self.axes]},
                  "fit_rms": [a.rms for a in self.axes], "identified_from": source},
        ).to_dict()

    def applied_to(self, params: Any, source: str) -> Any:
        """A copy of the parameter set ``params`` with this model as its ``drives``
        section (any earlier one replaced)."""
        return params.replace(extra={**params.extra, "drives": self.to_extra(source)})


def _response(tau: float, gain: float, delay: int, rec: StepRecord) -> np.ndarray:
    """Readings the model predicts (k,) for the record's commands."""
    u = np.concatenate([np.zeros(delay), rec.commands])[: rec.commands.size]
    T = rec.period
    a = math.exp(-T / tau) if tau > 1e-6 else 0.0
    c = tau * (1.0 - a)
    x, v = rec.start, 0.0
    out = np.empty(u.size)
    for i, ui in enumerate(u):
        target = gain * ui
        x += target * T + (v - target) * c
        v = target + (v - target) * a
        out[i] = x
    return out


def identify_axis(rec: StepRecord, max_delay: int = 3) -> AxisFit:
    """Fit τ, g (and the start) to one record for each delay; keep the best delay."""
    if rec.commands.size < 10 or not np.any(rec.commands):
        raise CalibrationError(f"{AXES[rec.axis]}: too few commanded periods to identify")
    travel = float(np.ptp(rec.readings))
    if travel <= 0:
        raise CalibrationError(f"{AXES[rec.axis]}: the motor did not move (reading constant "
                               "during the velocity steps): is the drive enabled?")
    best: tuple[float, int, Any] | None = None
    for d in range(max_delay + 1):
        def resid(z: np.ndarray, d: int = d) -> np.ndarray:
            # τ in log form keeps it positive; x0 absorbs a reading offset
            return _response(math.exp(z[0]), z[1], d, rec) + z[2] - rec.readings

        sol = scipy.optimize.least_squares(resid, np.array([math.log(0.03), 1.0, 0.0]),
                                           x_scale=np.array([1.0, 0.1, travel * 0.01]))
        cost = float(np.sum(sol.fun**2))
        if best is None or cost < best[0]:
            best = (cost, d, sol)
    assert best is not None
    cost, d, sol = best
    n, k = rec.readings.size, 3
    s2 = cost / max(n - k, 1)
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2
        sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        sig = np.full(3, np.inf)
    tau = math.exp(sol.x[0])
    return AxisFit(rec.axis, tau, float(sol.x[1]), d, tau * float(sig[0]), float(sig[1]),
                   math.sqrt(cost / n), travel)


def collect_steps(finger: Finger, axis: int, centre: np.ndarray, speed: float,
                  hold_s: float = 0.4, settle_s: float = 1.0) -> StepRecord:
    """Run the velocity pattern on one motor from ``centre`` (see the module docstring).

    The motor travels ``speed · hold_s`` each way and comes back near ``centre``. Any
    failure stops the motors and re-raises.
    """
    T = finger.period
    try:
        finger.command_positions(np.asarray(centre, dtype=float))
        for _ in range(int(round(settle_s / T))):
            finger.sync()
        n = max(2, int(round(hold_s / T)))
        pattern = np.concatenate([np.full(n, speed), np.zeros(n), np.full(n, -speed),
                                  np.zeros(n)])
        start = float(finger.read_encoders()[axis])
        readings = np.empty(pattern.size)
        for i, u in enumerate(pattern):
            cmd = np.zeros(3)
            cmd[axis] = u
            finger.command_velocities(cmd)
            finger.sync()
            readings[i] = finger.read_encoders()[axis]
        finger.command_velocities(np.zeros(3))
        finger.sync()
    except BaseException:
        finger.stop()
        raise
    return StepRecord(axis, T, pattern, readings, start)


def identify_drives(finger: Finger, limits: np.ndarray, speed_limits: np.ndarray, *,
                    fraction: float = 0.25, hold_s: float = 0.4,
                    progress: Callable[[str], None] | None = None,
                    axes: Sequence[int] = (0, 1, 2)) -> DriveIdentification:
    """Identify all three velocity loops: steps at ``fraction`` of each speed limit from the
    middle of the motor box (the excursion, ``fraction·v_max·hold_s``, must fit inside the
    box)."""
    lim = np.asarray(limits, dtype=float)
    vmax = np.asarray(speed_limits, dtype=float)
    centre = lim.mean(axis=1)
    fits: dict[int, AxisFit] = {}
    for k in axes:
        excursion = fraction * vmax[k] * hold_s
        if excursion > 0.45 * (lim[k, 1] - lim[k, 0]):
            raise CalibrationError(f"{AXES[k]}: a {excursion:.3g} step does not fit in the "
                                   "motor box; lower the speed fraction or the hold time")
        if progress:
            progress(f"  {AXES[k]}: ±{fraction * vmax[k]:.3g}/s steps of {hold_s:g} s")
        fits[k] = identify_axis(collect_steps(finger, k, centre, fraction * vmax[k], hold_s))
    missing = [AXES[k] for k in range(3) if k not in fits]
    if missing:
        raise CalibrationError(f"axes {missing} were not identified")
    return DriveIdentification((fits[0], fits[1], fits[2]))

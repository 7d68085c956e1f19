"""What the controller knows about its drives: the backlash state of each joint and the
inverse of the identified velocity loops.

- :class:`BacklashState`: joint-side motor positions from motor-side readings (the play
  operator), with the Hall correction of the abduction reading, and the take-up of a dead
  band at a reversal;
- :class:`DriveInverse`: commands that make a lagging, weak velocity loop deliver the
  velocity the path needs on time;
- :func:`backlash_of`, :func:`hall_of`, :func:`drives_of`: those models from a parameter
  file's sections (:mod:`spfinger.kinematics.sections` owns their format).
"""

from __future__ import annotations

import numpy as np

from spfinger.kinematics.readings import hall_error
from spfinger.kinematics.sections import Backlash, DriveModel, HallError, section_of
from spfinger.planners.control import StepResult

__all__ = ["BacklashState", "DriveInverse", "DriveModel", "backlash_of", "drives_of",
           "hall_of"]


def drives_of(params: object) -> DriveModel | None:
    """The identified drive model in a parameter file (None when it has none).

    Raises
    ------
    spfinger.kinematics.errors.ParameterError
        When the file's ``drives`` entry is not a usable model.
    """
    return section_of(params, DriveModel)


def hall_of(params: object) -> tuple[float, np.ndarray] | None:
    """The calibrated Hall interpolation error of the abduction motor in a parameter file,
    (period, (sin, cos)), or None when it has none.

    Raises
    ------
    spfinger.kinematics.errors.ParameterError
        When the file's ``hall`` entry is malformed.
    """
    hall = section_of(params, HallError)
    return None if hall is None else (hall.period, hall.coefficients)


def backlash_of(params: object) -> np.ndarray:
    """The calibrated backlash (3,) in a parameter file (zeros when it has none).

    Raises
    ------
    spfinger.kinematics.errors.ParameterError
        When the file's ``backlash`` entry is malformed (never read as zeros).
    """
    bl = section_of(params, Backlash)
    return np.zeros(3) if bl is None else bl.values.copy()


class BacklashState:
    """Joint-side motor positions from motor-side readings: the play operator.

    The joint stays put while the motor crosses its dead band ``b`` and is dragged ``b/2``
    behind it beyond: ``y ← m − b/2`` when ``m − y > b/2``, ``y ← m + b/2`` when
    ``m − y < −b/2`` (the calibration's convention: approached from below, the joint sits at
    ``reading − b/2``). Fed every reading; starts centred until the motor has moved.

    With ``hall`` (period, (a, c)) the abduction reading is first corrected for the Hall
    interpolation error the calibration identified: the motor sits at
    ``r − a·sin(2πr/P) − c·cos(2πr/P)``.
    """

    def __init__(self, backlash: np.ndarray,
                 hall: tuple[float, np.ndarray] | None = None) -> None:
        self.b = np.asarray(backlash, dtype=float)
        self.hall = hall
        self.y: np.ndarray | None = None

    def motor(self, m: np.ndarray) -> np.ndarray:
        """Motor positions (3,) from readings (3,): the Hall correction, when there is one."""
        m = np.asarray(m, dtype=float)
        if self.hall is None:
            return m
        period, coef = self.hall
        out = m.copy()
        out[0] -= hall_error(m[0], period, coef)
        return out

    def take_up(self, step: StepResult, m: np.ndarray, vmax: np.ndarray,
                crossing_s: np.ndarray, engage: float = 0.02,
                directions: np.ndarray | None = None) -> StepResult:
        """Add to each motor's command the velocity that crosses what is left of its dead
        band in the direction the joint is to move, within ``crossing_s`` (3,) s. With
        ``directions`` (3,) of ±1/0, only towards those (an approach never takes up against
        its own direction when it corrects a hair of overshoot).

        Only motors commanded faster than ``engage`` × their speed limit take part, so a
        motor the path barely uses (the abduction in the flexion plane) is not driven back
        and forth across its dead band by the noise of its command. Each command stays
        within its speed limit; the feedback sees the joint move again once engaged.
        """
        if self.y is None or not np.any(self.b > 0):
            return step
        u = step.velocities
        d = np.where(np.abs(u) > engage * vmax, np.sign(u), 0.0)
        if directions is not None:
            d = np.where(d == directions, d, 0.0)
        # motor-side position the joint needs for moving in direction d, minus where it is
        gap = d * 0.5 * self.b - (self.motor(m) - self.y)
        gap = np.where(d * gap > 0, gap, 0.0)
        v = np.clip(u + gap / crossing_s, -vmax, vmax)
        return StepResult(v, step.scale, step.sigma_min, step.damped, step.guarded)

    def joint(self, m: np.ndarray) -> np.ndarray:
        """Joint-side motor positions (3,) from readings (3,)."""
        m = self.motor(m)
        if self.y is None:
            self.y = m.copy()
        half = 0.5 * self.b
        self.y = np.where(m - self.y > half, m - half,
                          np.where(m - self.y < -half, m + half, self.y))
        return self.y.copy()



class DriveInverse:
    """Commands that make the drives' velocity loops reach a target velocity at the end of
    the period the command takes effect in: the discrete inverse of the :class:`DriveModel`,
    ``u = (v* − α·v̂)/(g·(1 − α))`` with ``α = e^(−T/τ)``, where ``v̂`` is each motor's
    velocity when the command starts to act — predicted by the same model from the commands
    sent (the last ``d`` of which are still in flight). Clipped to the speed limits."""

    def __init__(self, model: DriveModel, period: float) -> None:
        tau = model.tau_s
        with np.errstate(divide="ignore"):
            self.alpha = np.where(tau > 0, np.exp(-period / np.where(tau > 0, tau, 1.0)), 0.0)
        self.g = model.velocity_gain
        self.delay = model.delay_periods
        self.v = np.zeros(3)                      # velocity now
        self.queue = np.zeros((int(self.delay.max()), 3))   # in flight, oldest first

    def _advance(self, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.g * u * (1.0 - self.alpha) + self.alpha * v

    def _at_effect(self) -> np.ndarray:
        """Velocity (3,) when a command sent now starts to act (after its delay)."""
        v = self.v.copy()
        n = self.queue.shape[0]
        for i in range(n):
            # motor k's command i of the queue acts before the new one iff i ≥ n − d_k
            acts = i >= n - self.delay
            v = np.where(acts, self._advance(v, self.queue[i]), v)
        return v

    def command(self, target: np.ndarray, vmax: np.ndarray) -> np.ndarray:
        """The command (3,) for ``target`` velocities at the end of the period in which it
        acts, within ``vmax``; call :meth:`sent` with what was finally sent."""
        u = (target - self.alpha * self._at_effect()) / (self.g * (1.0 - self.alpha))
        return np.clip(u, -vmax, vmax)

    def sent(self, u: np.ndarray) -> None:
        """Advance the model by one period after the command ``u`` was sent."""
        u = np.asarray(u, dtype=float)
        n = self.queue.shape[0]
        if n == 0:
            self.v = self._advance(self.v, u)
            return
        # what acts during this period: for motor k the command sent d_k periods ago
        acting = np.array([u[k] if self.delay[k] == 0 else self.queue[n - self.delay[k], k]
                           for k in range(3)])
        self.v = self._advance(self.v, acting)
        self.queue = np.vstack([self.queue[1:], u[None, :]])

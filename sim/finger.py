"""The simulated finger: true geometry + three simulated drives, behind the finger interface.

It satisfies ``spfinger.planners.interface.Finger`` (read encoders, command positions, command
velocities, stop, sync) without importing the planners. Time advances only in
:meth:`SimulatedFinger.sync`, one control period at a time, in physics substeps; the
joint-side motor positions of every step are kept so that a camera can film the run after
it (:meth:`SimulatedFinger.history`).
"""

from __future__ import annotations

import random
from collections.abc import Sequence

import numpy as np

from spfinger.drivers.units import FINGER_UNITS, AxisUnits
from spfinger.kinematics import FingerModel, FingerParams
from spfinger.sim.axes import AxisTilts, TiltedFinger, split_axes
from spfinger.sim.drive import AxisDrive, AxisDynamics, DriveEffects, default_dynamics
from spfinger.sim.truth import default_truth

__all__ = ["SimulatedFinger"]


class SimulatedFinger:
    """A finger to drive and measure, standing in for the hardware.

    Parameters
    ----------
    truth : FingerParams, optional
        The true geometry (default: :func:`spfinger.sim.truth.default_truth`, the finger behind the
        shipped datasets). Its limits and speed limits set the drives' hard stops and
        hardware speed limits.
    effects : DriveEffects
        Which imperfections to simulate (default: all).
    period : float
        Control period, s (the paper's controller ran at 100 Hz).
    substep : float
        Physics step, s.
    seed : int
        Seeds play and Hall noise.
    start : array_like (3,), optional
        Initial motor readings (default: the truth's offsets, the straight finger).
    dynamics, units : per-axis overrides.
    tilts : :class:`spfinger.sim.axes.AxisTilts`, optional
        Joint axes tilted away from the drawing (default: as drawn); the fingertip then
        comes from the simulator's own :class:`spfinger.sim.axes.TiltedFinger`.
    """

    def __init__(self, truth: FingerParams | None = None, *,
                 effects: DriveEffects | None = None, period: float = 0.01,
                 substep: float = 0.001, seed: int = 0, start: Sequence[float] | None = None,
                 dynamics: Sequence[AxisDynamics] | None = None,
                 units: Sequence[AxisUnits] = FINGER_UNITS,
                 tilts: AxisTilts | None = None) -> None:
        self.truth = truth if truth is not None else default_truth()
        # a truth file may tilt its joint axes (its axes section): the kinematic model
        # takes the drawn geometry, the simulator's own FK the tilts
        drawn, stated = split_axes(self.truth)
        tilts = tilts if tilts is not None else stated
        self.model = FingerModel(drawn)
        self.tips_model: FingerModel | TiltedFinger = (
            self.model if tilts is None else TiltedFinger(self.truth, tilts))
        self.effects = effects if effects is not None else DriveEffects()
        self._period = float(period)
        self._n_sub = max(1, int(round(period / substep)))
        self._h = self._period / self._n_sub
        dyn = dynamics or default_dynamics(self.truth.limits, self.truth.speed_limits)
        start_m = np.asarray(self.truth.offsets if start is None else start, dtype=float)
        rng = random.Random(seed)
        self.axes = [AxisDrive(dyn[i], units[i], self.effects, float(start_m[i]), rng)
                     for i in range(3)]
        self.t = 0.0
        self._times: list[float] = [0.0]
        self._joint_side: list[tuple[float, float, float]] = [self._y()]

    # -- the finger interface ----------------------------------------------------------
    @property
    def period(self) -> float:
        return self._period

    def read_encoders(self) -> np.ndarray:
        return np.array([ax.read() for ax in self.axes])

    # A drive takes its targets in whole counts (and counts/s): 0x607A and 0x60FF are
    # integers. With quantisation on, the bare simulator rounds commands so too, and then
    # runs the very numbers the CAN driver sends the simulated drives.
    def _in_counts(self, ax: AxisDrive, value: float) -> float:
        u = ax.units
        return u.from_counts(u.to_counts(value)) if self.effects.quantisation else value

    def command_positions(self, motors: Sequence[float]) -> None:
        for ax, m in zip(self.axes, motors, strict=True):
            ax.command_position(self._in_counts(ax, float(m)))

    def command_velocities(self, velocities: Sequence[float]) -> None:
        for ax, v in zip(self.axes, velocities, strict=True):
            ax.command_velocity(self._in_counts(ax, float(v)))

    def stop(self) -> None:
        for ax in self.axes:
            ax.quick_stop()

    def sync(self) -> float:
        h = self._h
        a0, a1, a2 = self.axes
        for _ in range(self._n_sub):
            a0.step(h)
            a1.step(h)
            a2.step(h)
        a0.sample_reading()
        a1.sample_reading()
        a2.sample_reading()
        self.t += self._period
        self._times.append(self.t)
        self._joint_side.append(self._y())
        return self.t

    # -- ground truth (what a measurement device sees) ---------------------------------
    def _y(self) -> tuple[float, float, float]:
        a0, a1, a2 = self.axes
        return (a0.y, a1.y, a2.y)

    def joint_side_motors(self) -> np.ndarray:
        """Motor positions on the joint side of the transmission now (3,): what moves the
        linkage (differs from the readings by backlash, play, Hall error, quantisation)."""
        return np.array(self._y())

    def tip(self) -> np.ndarray:
        """True fingertip now, base frame, mm."""
        return self.tips_model.tip_from_motors(self.joint_side_motors())

    def history(self) -> tuple[np.ndarray, np.ndarray]:
        """Times (k,) s and joint-side motor positions (k, 3) of every control step."""
        return np.asarray(self._times), np.asarray(self._joint_side)

    def tips_at(self, times: np.ndarray) -> np.ndarray:
        """True fingertip (n, 3) at the given times, from the recorded history (linear
        interpolation of the joint-side motors between control steps)."""
        t, y = self.history()
        Y = np.stack([np.interp(times, t, y[:, k]) for k in range(3)], axis=1)
        return self.tips_model.tip_from_motors(Y)

    def clear_history(self) -> None:
        self._times = [self.t]
        self._joint_side = [self._y()]

    # -- helpers -----------------------------------------------------------------------
    def move_to(self, motors: Sequence[float], *, tol: Sequence[float] = (5e-4, 2e-3, 2e-3),
                timeout: float = 10.0) -> float:
        """Position-mode move until every reading is within ``tol`` of its target and the
        motors have stopped; returns the time it took. Raises TimeoutError otherwise."""
        target = np.asarray(motors, dtype=float)
        t0 = self.t
        self.command_positions(target)
        tol_a = np.asarray(tol)
        while self.t - t0 < timeout:
            self.sync()
            still = all(abs(ax.v) < 1e-4 for ax in self.axes)
            if still and np.all(np.abs(self.read_encoders() - target) <= tol_a):
                return self.t - t0
        raise TimeoutError(f"simulated finger did not settle at {target.tolist()} within "
                           f"{timeout} s")

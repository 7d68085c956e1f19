"""Abduction state from Hall-only feedback: a Kalman filter (filterpy).

State ``[θ, ω]`` of the abduction motor. The drive's velocity loop is modelled as a
first-order lag towards the commanded velocity (``ω' = a ω + (1 − a) g u``,
``a = exp(−dt/τ)``), so the commanded velocity is the filter's control input; the Hall
reading is the measurement, with the variance of its quantisation and noise. The planners
use the filtered θ in place of the raw reading.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["AbductionEstimator"]


class AbductionEstimator:
    """Kalman filter of the abduction angle and rate.

    Parameters
    ----------
    dt : control period, s.
    tau : velocity-loop time constant assumed, s.
    gain : steady-state velocity gain assumed (actual / commanded).
    resolution : one Hall count, rad. noise_counts : reading noise σ, counts.
    accel_sigma : σ of unmodelled acceleration, rad/s².
    """

    def __init__(self, dt: float, *, tau: float = 0.06, gain: float = 1.0,
                 resolution: float = 2 * math.pi / 48000, noise_counts: float = 1.0,
                 accel_sigma: float = 2.0) -> None:
        from filterpy.kalman import KalmanFilter  # lazy: filterpy is heavy

        a = math.exp(-dt / tau)
        kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
        kf.F = np.array([[1.0, tau * (1 - a)], [0.0, a]])
        kf.B = np.array([[gain * (dt - tau * (1 - a))], [gain * (1 - a)]])
        kf.H = np.array([[1.0, 0.0]])
        kf.R = np.array([[resolution**2 / 12 + (noise_counts * resolution) ** 2]])
        q = accel_sigma**2
        kf.Q = q * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        kf.P = np.diag([1e-4, 1e-2])
        self.kf = kf
        self._started = False

    def reset(self, theta: float, omega: float = 0.0) -> None:
        self.kf.x = np.array([[theta], [omega]])
        self.kf.P = np.diag([self.kf.R[0, 0], 1e-2])
        self._started = True

    def step(self, reading: float, commanded_velocity: float) -> tuple[float, float]:
        """Fold in one reading after a period at ``commanded_velocity``; return (θ, ω)."""
        if not self._started:
            self.reset(reading)
            return reading, 0.0
        self.kf.predict(u=np.array([[commanded_velocity]]))
        self.kf.update(np.array([[reading]]))
        return float(self.kf.x[0, 0]), float(self.kf.x[1, 0])

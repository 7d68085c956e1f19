"""Motor and drive behaviour of one axis, as the MC3001 + motor + transmission behave.

Per axis: a velocity loop with first-order lag and a steady-state gain error (poorly tuned
on Hall feedback), speed limit, a proportional position loop for position mode, quick stop,
hard travel stops, backlash between the motor (where the encoder sits) and the joint, small
joint play, and the encoder reading: quantised counts, plus for Hall-only feedback a cyclic
interpolation error and noise. Each effect can be switched off (:class:`DriveEffects`).

Scalar floats throughout: three axes are far too small for numpy to pay off, and this runs
at every 1 ms physics substep.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, fields, replace

from spfinger.drivers.units import FINGER_UNITS, AxisUnits

__all__ = ["AxisDrive", "AxisDynamics", "DriveEffects", "default_dynamics"]


@dataclass(frozen=True)
class DriveEffects:
    """Which non-ideal effects are simulated (all on by default)."""

    lag: bool = True
    velocity_gain: bool = True
    speed_limit: bool = True
    quantisation: bool = True
    hall_error: bool = True
    backlash: bool = True
    play: bool = True

    @staticmethod
    def ideal() -> DriveEffects:
        """Every effect off: the joint goes exactly where it is told, encoders are exact."""
        return DriveEffects(**{f.name: False for f in fields(DriveEffects)})

    def without(self, *names: str) -> DriveEffects:
        return replace(self, **{n: False for n in names})


@dataclass(frozen=True)
class AxisDynamics:
    """Dynamics and imperfections of one axis (units: the axis' rad or mm).

    Parameters
    ----------
    tau_s : velocity-loop time constant, s.
    velocity_gain : steady-state ratio of actual to commanded velocity.
    position_gain : position-mode loop gain, 1/s. With the velocity lag the position loop
        is second order; ``position_gain ≤ 1 / (4 tau_s)`` keeps it from overshooting (a
        tuned drive does not overshoot a position target).
    speed_limit : hardware speed limit of the drive, unit/s.
    quick_stop_decel : deceleration of a quick stop, unit/s².
    backlash : total dead band between motor and joint, unit.
    play_sigma : joint play, σ of a random joint offset redrawn at each physics step, unit.
    hall_error : amplitude of the cyclic Hall-interpolation error at the output, unit.
    hall_period : output travel of one period of that error, unit.
    hall_noise_counts : σ of the Hall reading noise, counts.
    travel : hard stops (lo, hi) of the motor, unit.
    """

    tau_s: float
    velocity_gain: float
    position_gain: float
    speed_limit: float
    quick_stop_decel: float
    backlash: float
    play_sigma: float
    hall_error: float = 0.0
    hall_period: float = 1.0
    hall_noise_counts: float = 0.0
    travel: tuple[float, float] = (-math.inf, math.inf)


def default_dynamics(limits: object, speed_limits: object
                     ) -> tuple[AxisDynamics, AxisDynamics, AxisDynamics]:
    """The simulated finger's axes (documented estimates, see ``docs/sim.md``).

    Hard stops sit 2° / 0.5 mm beyond the declared motor limits, and the drives' own speed
    limits 20 % above the declared ones, so the software limits are what bind.
    """
    lim = [tuple(map(float, row)) for row in limits]  # type: ignore[attr-defined]
    vmax = [float(v) for v in speed_limits]  # type: ignore[attr-defined]
    abd = AxisDynamics(
        tau_s=0.060, velocity_gain=0.90, position_gain=1 / (4 * 0.060),
        speed_limit=1.2 * vmax[0],
        quick_stop_decel=20.0, backlash=math.radians(0.6), play_sigma=math.radians(0.02),
        # ±1.5° electrical of interpolation error, seen through the 16:1 gearhead, repeating
        # with the Hall signals (the drive units say how often)
        hall_error=math.radians(3.0) / 2 / FINGER_UNITS[0].gear_ratio,
        hall_period=float(FINGER_UNITS[0].hall_period or 1.0),
        hall_noise_counts=1.0, travel=(lim[0][0] - math.radians(2), lim[0][1] + math.radians(2)))
    flex = [AxisDynamics(
        tau_s=0.015, velocity_gain=0.99, position_gain=1 / (4 * 0.015),
        speed_limit=1.2 * vmax[k],
        quick_stop_decel=200.0, backlash=0.02, play_sigma=0.004,
        travel=(lim[k][0] - 0.5, lim[k][1] + 0.5)) for k in (1, 2)]
    return abd, flex[0], flex[1]


class AxisDrive:
    """One simulated axis: motor, drive loops, transmission and its encoder.

    State: motor position ``x`` (where an ideal encoder on the motor would read, in the
    axis' reading units), velocity ``v``, and joint-side position ``y`` (after backlash and
    play), which is what moves the linkage.
    """

    __slots__ = ("_noise", "_rng", "cap", "dyn", "effects", "mode", "stop_decel", "target",
                 "units", "v", "x", "y", "yb")

    def __init__(self, dyn: AxisDynamics, units: AxisUnits, effects: DriveEffects,
                 start: float, rng: random.Random) -> None:
        self.dyn = dyn
        self.units = units
        self.effects = effects
        self._rng = rng
        self.x = float(start)
        self.v = 0.0
        self.yb = float(start)   # joint side of the backlash, before play
        self.y = float(start)
        self.mode = "velocity"
        self.target = 0.0
        self.cap = math.inf          # a position move's speed (a profile's 0x6081)
        self.stop_decel = dyn.quick_stop_decel
        self._noise = 0.0        # the reading's random part, counts (sample_reading)

    # -- commands ----------------------------------------------------------------------
    def command_velocity(self, v: float) -> None:
        self.mode, self.target = "velocity", float(v)

    def command_position(self, p: float, speed: float = math.inf) -> None:
        """Go to ``p``, no faster than ``speed`` (unit/s; a profile move's velocity)."""
        self.mode, self.target, self.cap = "position", float(p), float(speed)

    def quick_stop(self, decel: float | None = None) -> None:
        """Brake to rest at ``decel`` (unit/s², the drive's 0x6085), at most at what the
        motor can do (the axis' ``quick_stop_decel``; default that)."""
        d = self.dyn.quick_stop_decel
        self.stop_decel = d if decel is None or decel <= 0 else min(float(decel), d)
        self.mode, self.target = "stop", 0.0

    # -- physics -----------------------------------------------------------------------
    def step(self, h: float) -> None:
        """Advance by ``h`` seconds (h of a millisecond or so)."""
        d, eff = self.dyn, self.effects
        if self.mode == "position":
            # the drive closes its loop on its own feedback, Hall error included
            err = self.target - self._feedback()
            v_cmd = d.position_gain * err
            # never overshoot the target within one substep
            cap = min(abs(err) / h, self.cap)
            v_cmd = max(-cap, min(cap, v_cmd))
        elif self.mode == "stop":
            dv = self.stop_decel * h
            v_cmd = 0.0 if abs(self.v) <= dv else self.v - math.copysign(dv, self.v)
        else:
            v_cmd = self.target
        v_ss = v_cmd * (d.velocity_gain if eff.velocity_gain and self.mode == "velocity"
                        else 1.0)
        if eff.speed_limit:
            v_ss = max(-d.speed_limit, min(d.speed_limit, v_ss))
        if eff.lag and self.mode != "stop":
            a = math.exp(-h / d.tau_s)
            self.x += v_ss * h + (self.v - v_ss) * d.tau_s * (1.0 - a)
            self.v = v_ss + (self.v - v_ss) * a
        else:
            self.x += v_ss * h
            self.v = v_ss
        lo, hi = d.travel
        if self.x < lo or self.x > hi:
            self.x = min(hi, max(lo, self.x))
            self.v = 0.0
        if eff.backlash and d.backlash > 0:
            half = 0.5 * d.backlash
            if self.x - self.yb > half:
                self.yb = self.x - half
            elif self.x - self.yb < -half:
                self.yb = self.x + half
        else:
            self.yb = self.x
        self.y = self.yb + (self._rng.gauss(0.0, d.play_sigma) if eff.play and d.play_sigma
                            else 0.0)

    def sample_reading(self) -> None:
        """Draw the reading's noise for the control period to come (the finger calls it
        once per period). Drawn here and not on each read: the drive reports one reading a
        period, and the simulation must not depend on how often a controller (or a
        drive's TPDO) asks for it — the bare simulator and the simulated drives on CAN
        then draw the same numbers."""
        d = self.dyn
        if self.units.feedback == "hall" and self.effects.quantisation and d.hall_noise_counts:
            self._noise = self._rng.gauss(0.0, d.hall_noise_counts)

    # -- feedback ----------------------------------------------------------------------
    def _feedback(self) -> float:
        """The systematic part of the reading (what the drive's position loop sees)."""
        d = self.dyn
        if self.units.feedback == "hall" and self.effects.hall_error and d.hall_error:
            return self.x + d.hall_error * math.sin(2 * math.pi * self.x / d.hall_period)
        return self.x

    def feedback(self) -> float:
        """The drive's own position feedback, without the reading's random noise (what its
        position loop and its software limits act on; drawing no random number, so asking
        does not change the simulation)."""
        return self._feedback()

    def read(self) -> float:
        """The encoder reading in the axis' unit (what the drive reports); its noise is the
        same until :meth:`sample_reading` draws anew."""
        d, eff = self.dyn, self.effects
        value = self._feedback()
        if self.units.feedback == "hall" and eff.quantisation and d.hall_noise_counts:
            value += self._noise * self.units.resolution
        if eff.quantisation:
            value = round(value * self.units.counts_per_unit) / self.units.counts_per_unit
        return value

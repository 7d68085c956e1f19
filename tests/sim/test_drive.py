"""One simulated axis: each effect does what it says, and vanishes when switched off."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from spfinger.drivers.units import FINGER_UNITS
from spfinger.sim.drive import AxisDrive, AxisDynamics, DriveEffects

DYN = AxisDynamics(tau_s=0.05, velocity_gain=0.9, position_gain=5.0, speed_limit=10.0,
                   quick_stop_decel=100.0, backlash=0.1, play_sigma=0.0,
                   travel=(-20.0, 20.0))


def run(ax: AxisDrive, seconds: float, h: float = 1e-3) -> None:
    for _ in range(int(round(seconds / h))):
        ax.step(h)


def make(effects=None, dyn=DYN, units=FINGER_UNITS[1]) -> AxisDrive:
    return AxisDrive(dyn, units, effects or DriveEffects(), 0.0, random.Random(1))


def test_velocity_lag_and_gain():
    ax = make(DriveEffects().without("backlash", "quantisation"))
    ax.command_velocity(2.0)
    run(ax, DYN.tau_s)
    assert ax.v == pytest.approx(0.9 * 2.0 * (1 - math.exp(-1)), rel=1e-6)
    run(ax, 1.0)
    assert ax.v == pytest.approx(1.8, rel=1e-6)
    ideal = make(DriveEffects.ideal())
    ideal.command_velocity(2.0)
    run(ideal, 0.5)
    assert ideal.v == 2.0 and ideal.x == pytest.approx(1.0, rel=1e-9)


def test_speed_limit_and_travel_stop():
    ax = make(DriveEffects(velocity_gain=False))
    ax.command_velocity(50.0)
    run(ax, 0.5)
    assert ax.v <= DYN.speed_limit + 1e-12
    run(ax, 5.0)
    assert ax.x == DYN.travel[1] and ax.v == 0.0


def test_backlash_is_hysteresis_and_vanishes_when_off():
    def arrive(effects, side):
        ax = make(effects)
        ax.command_position(5.0 - side * 1.0)
        run(ax, 2.0)
        ax.command_position(5.0)
        run(ax, 2.0)
        return ax

    on = DriveEffects().without("quantisation")
    up, down = arrive(on, +1), arrive(on, -1)
    assert up.read() == pytest.approx(5.0, abs=1e-6) == down.read()
    assert down.y - up.y == pytest.approx(DYN.backlash, rel=1e-3)
    off = on.without("backlash")
    assert arrive(off, -1).y - arrive(off, +1).y == pytest.approx(0.0, abs=1e-6)


def test_quantised_readings():
    ax = make(DriveEffects().without("backlash"))
    ax.command_velocity(0.3)
    run(ax, 0.37)
    res = FINGER_UNITS[1].resolution
    assert abs(ax.read() / res - round(ax.read() / res)) < 1e-6
    assert abs(ax.read() - ax.x) <= res / 2 + 1e-12


def test_hall_error_is_bounded_and_cyclic():
    dyn = AxisDynamics(tau_s=0.05, velocity_gain=1.0, position_gain=20.0, speed_limit=5.0,
                       quick_stop_decel=50.0, backlash=0.0, play_sigma=0.0,
                       hall_error=0.002, hall_period=0.2)
    ax = AxisDrive(dyn, FINGER_UNITS[0], DriveEffects().without("quantisation"), 0.0,
                   random.Random(0))
    errs = []
    for x in np.linspace(0, 0.4, 101):
        ax.x = float(x)
        errs.append(ax.read() - x)
    errs = np.array(errs)
    assert np.max(np.abs(errs)) == pytest.approx(0.002, rel=3e-3)
    np.testing.assert_allclose(errs[:51], errs[50:], atol=1e-12)   # period 0.2
    ax.effects = DriveEffects.ideal()
    assert ax.read() == ax.x


def test_quick_stop_decelerates_to_rest():
    ax = make(DriveEffects.ideal())
    ax.command_velocity(5.0)
    run(ax, 0.1)
    ax.quick_stop()
    run(ax, 0.049)
    assert 0 < ax.v < 5.0
    run(ax, 0.01)
    assert ax.v == 0.0


def test_asking_for_the_feedback_does_not_change_the_simulation():
    """The simulated drive's own checks (software limits) use ``feedback()``, which draws
    no random number, and a reading's noise is drawn once a period, not per read: the
    readings a run produces are the same whether or not, and how often, it is asked (a
    reading in its place changed every simulated run)."""
    def readings(ask: bool) -> list[float]:
        dyn = AxisDynamics(tau_s=0.05, velocity_gain=0.9, position_gain=5.0,
                           speed_limit=1.0, quick_stop_decel=10.0, backlash=0.0,
                           play_sigma=0.0, hall_noise_counts=1.0, travel=(-1.0, 1.0))
        ax = AxisDrive(dyn, FINGER_UNITS[0], DriveEffects(), 0.0, random.Random(3))
        ax.command_velocity(0.2)
        out = []
        for _ in range(50):
            run(ax, 0.01)
            ax.sample_reading()
            if ask:
                ax.feedback()
                ax.read()
            out.append(ax.read())
        return out

    assert readings(True) == readings(False)
    # at rest: the same reading until a new period's noise is drawn, then another
    dyn = AxisDynamics(tau_s=0.05, velocity_gain=1.0, position_gain=5.0, speed_limit=1.0,
                       quick_stop_decel=10.0, backlash=0.0, play_sigma=0.0,
                       hall_noise_counts=1.0)
    ax = AxisDrive(dyn, FINGER_UNITS[0], DriveEffects(), 0.0, random.Random(5))
    seen = set()
    for _ in range(20):
        ax.sample_reading()
        assert ax.read() == ax.read()
        seen.add(ax.read())
    assert len(seen) >= 3
    ax = make()
    run(ax, 0.1)
    assert ax.feedback() == pytest.approx(ax.x)

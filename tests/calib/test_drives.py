"""Drive identification on the simulated finger and on fakes with a known response."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spfinger.calib.drives import StepRecord, _response, identify_axis, identify_drives
from spfinger.calib.errors import CalibrationError
from spfinger.sim.drive import DriveEffects, default_dynamics
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.truth import default_truth

TRUTH = default_truth()


def test_recovers_the_simulated_velocity_loops():
    f = SimulatedFinger(TRUTH, seed=3)        # every drive effect on (Hall error, noise...)
    ident = identify_drives(f, TRUTH.limits, TRUTH.speed_limits)
    dyn = default_dynamics(TRUTH.limits, TRUTH.speed_limits)
    for a, d in zip(ident.axes, dyn, strict=True):
        assert a.tau_s == pytest.approx(d.tau_s, rel=0.03)
        assert a.velocity_gain == pytest.approx(d.velocity_gain, rel=0.01)
        assert a.delay_periods == 0
        assert a.tau_sigma_s < 0.05 * a.tau_s
    # the finger is back near the middle of the box, at rest
    m = f.read_encoders()
    assert np.all(np.abs(m - TRUTH.limits.mean(axis=1)) < 0.1 * np.ptp(TRUTH.limits, axis=1))
    extra = ident.to_extra("test")
    assert set(extra) >= {"tau_s", "velocity_gain", "delay_periods", "std"}


def test_finds_a_transport_delay_and_refuses_a_dead_motor():
    T, tau, g = 0.01, 0.04, 0.8
    u = np.concatenate([np.full(40, 0.5), np.zeros(40), np.full(40, -0.5), np.zeros(40)])
    rec = StepRecord(0, T, u, np.zeros(u.size), 0.2)
    truth = _response(tau, g, 2, rec)
    rng = np.random.default_rng(0)
    noisy = StepRecord(0, T, u, truth + rng.normal(0, 1e-5, u.size), 0.2)
    fit = identify_axis(noisy)
    assert fit.delay_periods == 2
    assert fit.tau_s == pytest.approx(tau, rel=0.02) and fit.velocity_gain == pytest.approx(g,
                                                                                          rel=0.005)
    with pytest.raises(CalibrationError, match="did not move"):
        identify_axis(StepRecord(1, T, u, np.full(u.size, 0.2), 0.2))


def test_step_too_large_for_the_box_is_refused():
    f = SimulatedFinger(TRUTH, effects=DriveEffects.ideal())
    with pytest.raises(CalibrationError, match="does not fit"):
        identify_drives(f, TRUTH.limits, TRUTH.speed_limits, fraction=1.0, hold_s=5.0)


def test_response_is_the_exact_first_order_solution():
    T, tau, g = 0.01, 0.05, 0.9
    rec = StepRecord(0, T, np.full(30, 1.0), np.zeros(30), 0.0)
    x = _response(tau, g, 0, rec)
    t = T * np.arange(1, 31)
    np.testing.assert_allclose(x, g * (t - tau * (1 - np.exp(-t / tau))), atol=1e-12)
    assert math.isclose(_response(tau, g, 3, rec)[2], 0.0)

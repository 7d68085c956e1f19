"""Property: whatever is commanded, no motor passes its limits — with every simulated drive
effect on (lag, velocity gain, backlash, play, Hall error), over the real driver."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spfinger.drivers.bus import open_bus
from spfinger.drivers.finger import CANFinger
from spfinger.sim.can_drives import SimulatedBusDrives
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.truth import default_truth

TRUTH = default_truth()
_channels = itertools.count()

# a command: velocity (as multiples of the speed limits, absurd ones included) or position
# (as fractions of the range, far outside it included), held for some cycles
command = st.tuples(
    st.sampled_from(["velocity", "position"]),
    st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=3, max_size=3),
    st.integers(1, 40))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(command, min_size=2, max_size=12), st.integers(0, 2**16))
def test_no_motor_passes_its_limits_whatever_is_commanded(commands, seed):
    ch = f"prop-{next(_channels)}"
    a, b = open_bus("synchronous", ch), open_bus("synchronous", ch)
    finger = SimulatedFinger(TRUTH, seed=seed)
    sim = SimulatedBusDrives(a, finger)
    cf = CANFinger(b, TRUTH.limits, TRUTH.speed_limits, heartbeat_timeout_s=1.0)
    lim, vmax = TRUTH.limits, TRUTH.speed_limits
    span = lim[:, 1] - lim[:, 0]
    try:
        cf.start()
        for kind, values, cycles in commands:
            x = np.asarray(values)
            for _ in range(cycles):
                if kind == "velocity":
                    cf.command_velocities(np.clip(x, -50, 50) * vmax)
                else:
                    cf.command_positions(lim[:, 0] + np.clip(x, -5, 5) * span)
                cf.sync()
                # the limits are on the readings; the Hall-only m1 reads its motor with an
                # interpolation error (1.6 mrad), which also tilts the speed the driver
                # estimates from readings: there twice that is allowed. The sliders'
                # encoders: a count. The joint side beyond the backlash jitters with the
                # play (σ 4 µm), which no command makes.
                hall = np.array([(2 * ax.dyn.hall_error if ax.units.feedback == "hall"
                                  else 0.0) + ax.units.resolution for ax in finger.axes])
                motor = np.array([ax.x for ax in finger.axes])
                assert np.all(motor >= lim[:, 0] - hall) and \
                    np.all(motor <= lim[:, 1] + hall), (kind, values, motor, lim)
                jitter = hall + np.array([5 * ax.dyn.play_sigma for ax in finger.axes])
                joint = finger.joint_side_motors()
                assert np.all(joint >= lim[:, 0] - jitter) and \
                    np.all(joint <= lim[:, 1] + jitter), (kind, values, joint, lim)
    finally:
        cf.close()
        sim.close()
        a.shutdown()
        b.shutdown()


def test_the_drive_model_of_a_parameter_file_sets_the_braking_lags():
    from spfinger.calib.drives import identify_drives
    from spfinger.workflows import drive_lags

    assert drive_lags(TRUTH) is None          # no drive model: the driver's defaults
    ident = identify_drives(SimulatedFinger(TRUTH), TRUTH.limits, TRUTH.speed_limits)
    lags = drive_lags(ident.applied_to(TRUTH, "test"))
    # the simulated loops: 60 ms (abduction), 15 ms (sliders), no delay; a quarter more
    np.testing.assert_allclose(lags, 1.25 * np.array([0.060, 0.015, 0.015]), rtol=0.05)

"""The CAN driver against simulated MC3001 drives on the in-process bus."""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from spfinger.drivers.bus import open_bus
from spfinger.drivers.errors import DriveError, DriveSilentError, EmergencyError, SdoError
from spfinger.drivers.finger import CANFinger
from spfinger.drivers.od import BusBudget
from spfinger.sim.can_drives import Faults, SimulatedBusDrives
from spfinger.sim.drive import DriveEffects
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.truth import default_truth

TRUTH = default_truth()
_channels = itertools.count()


@contextlib.contextmanager
def over_can(interface, finger, *, faults=None, sync_loss=0.0, seed=0, **finger_kwargs):
    """The simulated drives of ``finger`` and a CANFinger (``finger_kwargs``) on a fresh
    in-process channel, closed and shut down afterwards; the caller starts the finger."""
    ch = f"{interface}-{next(_channels)}"
    a, b = open_bus(interface, ch), open_bus(interface, ch)
    sim = SimulatedBusDrives(a, finger, faults=faults, sync_loss=sync_loss, seed=seed)
    cf = CANFinger(b, TRUTH.limits, TRUTH.speed_limits, **finger_kwargs)
    try:
        yield cf, sim
    finally:
        cf.close()
        sim.close()
        a.shutdown()
        b.shutdown()


@pytest.fixture(params=["virtual", "synchronous"])
def interface(request) -> str:
    """Both in-process buses: python-can's threaded one and the synchronous one."""
    return request.param


@pytest.fixture()
def rig(request, interface):
    """A started CANFinger and the simulated drives behind it (fresh bus per test)."""
    # a fresh copy per test: a test that changes a drive's faults (silent = True) must
    # not hand them to the next interface's run of the same parameters
    faults = {n: dataclasses.replace(f) for n, f in getattr(request, "param", {}).items()}
    ch = f"test-{next(_channels)}"
    sim_bus, drv_bus = open_bus(interface, ch), open_bus(interface, ch)
    finger = SimulatedFinger(TRUTH, effects=DriveEffects.ideal())
    sim = SimulatedBusDrives(sim_bus, finger, faults=faults)
    # in-process drives step only on SYNC (a dead host cannot leave them moving): a
    # second's heartbeat patience, as the in-process workflows use, so that a loaded
    # machine stalling the heartbeat thread for 100 ms does not fail a test on limits
    cf = CANFinger(drv_bus, TRUTH.limits, TRUTH.speed_limits, heartbeat_timeout_s=1.0)
    cf.start()
    yield cf, sim, finger
    cf.close()
    sim.close()
    sim_bus.shutdown()
    drv_bus.shutdown()


def test_enable_disable_and_states(rig):
    cf, sim, _ = rig
    assert [d.state for d in sim.drives] == ["operation enabled"] * 3
    for d in cf.drives:
        d.disable()
    assert [d.state for d in sim.drives] == ["ready to switch on"] * 3
    for d in cf.drives:
        d.enable()
    assert [d.state() for d in cf.drives] == ["operation enabled"] * 3


def test_velocity_and_position_reach_the_motors_in_units(rig):
    cf, sim, finger = rig
    m0 = cf.read_encoders()
    np.testing.assert_allclose(m0, TRUTH.offsets, atol=2e-4)    # jig-zero readings
    v = np.array([0.1, -2.0, 1.0])
    cf.command_velocities(v)
    for _ in range(100):
        cf.sync()
    assert [d.mode for d in sim.drives] == [9, 9, 9]            # cyclic sync. velocity
    res = [d.units.resolution for d in cf.drives]
    # 1 s at v, except where a limit comes first: a velocity held over many cycles is cut
    # at the limit on every cycle (m3 has 0.58 mm of room above its jig zero)
    expect = np.minimum(v * 1.0, TRUTH.limits[:, 1] - m0)
    np.testing.assert_allclose(finger.joint_side_motors() - m0, expect, atol=2 * max(res))
    assert expect[2] < 0.99
    target = np.array([-0.05, -6.0, -4.0])
    cf.command_positions(target)
    for _ in range(300):
        cf.sync()
    assert [d.mode for d in sim.drives] == [8, 8, 8]            # cyclic sync. position
    np.testing.assert_allclose(cf.read_encoders(), target, atol=2 * max(res))
    np.testing.assert_allclose(finger.joint_side_motors(), target, atol=2 * max(res))


def test_limits_hold_whatever_the_caller_asks(rig):
    cf, _, finger = rig
    lim = TRUTH.limits
    rng = np.random.default_rng(0)
    worst = 0.0
    for k in range(600):
        if k % 50 < 25:
            cf.command_velocities(rng.choice([-1, 1], 3) * 1e3)   # absurd speeds
        else:
            cf.command_positions(rng.uniform(-100, 100, 3))       # absurd targets
        cf.sync()
        y = finger.joint_side_motors()
        worst = max(worst, float(np.max(np.maximum(lim[:, 0] - y, y - lim[:, 1]))))
        speed = np.abs(np.array([ax.v for ax in finger.axes]))
        assert np.all(speed <= TRUTH.speed_limits * (1 + 1e-9))
    assert worst <= 1e-3      # at most a count or two of quantisation beyond a limit


def test_a_nan_command_is_refused_and_infinite_ones_clipped(rig):
    cf, _, finger = rig
    cf.command_velocities([0.0, -0.5, 0.0])
    cf.sync()
    for bad in ([float("nan"), 0.0, 0.0], [0.0, 0.0, float("nan")]):
        with pytest.raises(DriveError, match="not a number"):
            cf.command_velocities(bad)
        with pytest.raises(DriveError, match="not a number"):
            cf.command_positions(bad)
    # (both sliders away from their limits, which the start position is near)
    cf.command_velocities([0.0, -float("inf"), -float("inf")])
    for _ in range(3):
        cf.sync()
    speed = np.array([ax.v for ax in finger.axes])
    assert np.all(np.abs(speed) <= TRUTH.speed_limits * (1 + 1e-9))
    assert speed[1] < 0 and speed[2] < 0


@pytest.mark.parametrize("rig", [{2: Faults(silent=False)}], indirect=True)
def test_silent_drive_stops_everything(rig):
    cf, sim, finger = rig
    cf.command_velocities([0.2, -3.0, -2.0])
    for _ in range(20):
        cf.sync()
    sim.drive(2).faults.silent = True
    with pytest.raises(DriveSilentError, match="node 2"):
        for _ in range(10):
            cf.sync()
    assert cf.missed_total <= cf.watchdog_cycles
    time.sleep(0.05)
    sim_states = [d.state for d in sim.drives]
    assert sim_states[0] == sim_states[2] == "quick stop active"
    for _ in range(50):          # the healthy drives decelerate to rest
        finger.sync()
    assert abs(finger.axes[0].v) < 1e-9 and abs(finger.axes[2].v) < 1e-9


def test_emcy_stops_everything(rig):
    cf, sim, _finger = rig
    cf.command_velocities([0.2, -3.0, -2.0])
    for _ in range(10):
        cf.sync()
    sim.drive(3).send_emcy(0x2310)
    time.sleep(0.02)
    with pytest.raises(EmergencyError, match=r"node 3 \(m3\): motors stopped on EMCY 0x2310 "
                                             r"continuous "
                                             r"overcurrent \(error register 0x01: generic\): "
                                             r"a blocked"):
        cf.sync()
    time.sleep(0.05)
    # the faulty drive brakes on its quick-stop ramp ("fault reaction active", CiA 402
    # transition 13), then sits in "fault" (14)
    assert [d.state for d in sim.drives][:2] == ["quick stop active", "quick stop active"]
    assert sim.drive(3).state in ("fault reaction active", "fault")


def test_dropped_frames_are_tolerated_up_to_the_watchdog():
    finger = SimulatedFinger(TRUTH, effects=DriveEffects.ideal())
    with over_can("virtual", finger, faults={1: Faults(drop_probability=0.3, seed=1)},
                  watchdog_cycles=10, response_timeout=0.01) as (cf, _):
        cf.start()
        for _ in range(100):
            cf.sync()
        assert 0 < cf.missed_total < 60


def test_sdo_abort_is_a_clear_error(rig):
    cf, _, _ = rig
    with pytest.raises(SdoError, match=r"node 1: SDO write 10 to 0x6060:00 aborted: "
                                       r"0x06090030 value range"):
        cf.drives[0].sdo_write(0x6060, 0, 10)     # cyclic torque: not supported here


def test_bus_budget():
    b = BusBudget(1_000_000)
    # 5-byte RPDOs (target + mode), 6-byte TPDOs, 1-byte heartbeats, worst-case stuffing
    assert b.cycle_bits == 55 + 3 * (105 + 115 + 65)
    assert b.cycle_seconds() == pytest.approx(0.91e-3)
    assert BusBudget(1_000_000, heartbeats=False).cycle_bits == 55 + 3 * (105 + 115)
    assert BusBudget(250_000).cycle_seconds() == pytest.approx(4 * b.cycle_seconds())
    assert b.check(b.min_period() * 1.0001) <= 0.70
    with pytest.raises(ValueError, match="shortest allowed period"):
        b.check(0.0008)
    with pytest.raises(DriveError, match="70 %"):
        CANFinger(open_bus("virtual", "budget"), TRUTH.limits, TRUTH.speed_limits,
                  period=0.001, bitrate=250_000)


def test_planner_runs_unchanged_over_can(rig):
    from spfinger.kinematics import FingerModel
    from spfinger.planners.control import Kinematics
    from spfinger.planners.paths import paper_path
    from spfinger.planners.task import run_path

    cf, _, finger = rig
    path = paper_path("step", "flexion")
    log = run_path(cf, Kinematics(FingerModel(TRUTH)), path, 5.0, mode="follow")
    assert log.waypoints_reached == len(path.waypoints) - 1
    assert np.linalg.norm(finger.tip() - path.waypoints[-1]) < 0.3


def test_drives_in_a_separate_process(multicast):
    ch, port = multicast
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "spfinger.cli", "sim-drives", "--interface",
                             "udp_multicast", "--channel", ch, "--bus-kwargs", f"port={port}",
                             "--ideal", "--seconds", "60"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout.readline().strip() == "ready"
        bus = open_bus("udp_multicast", ch, port=port)
        # drives in another process move on wall-clock time: the loop is paced as on hardware
        cf = CANFinger(bus, TRUTH.limits, TRUTH.speed_limits, response_timeout=0.2,
                       realtime=True, heartbeat_timeout_s=0.3, overrun_budget=(60, 100),
                       sync_watch=False)
        try:
            cf.start()
            cf.command_velocities([0.0, -2.0, 0.0])
            for _ in range(10):               # the drive at its speed
                cf.sync()
            m0, t0 = cf.read_encoders(), time.monotonic()
            for _ in range(50):
                cf.sync()
            m1, t1 = cf.read_encoders(), time.monotonic()
            # 2 mm/s over however long the 50 cycles took: the drives move on the wall
            # clock, and a loaded host stretches the loop's periods (the speed, not a
            # distance per cycle count, is what holds)
            assert (m1[1] - m0[1]) / (t1 - t0) == pytest.approx(-2.0, rel=0.15)
        finally:
            cf.close()
            bus.shutdown()
    finally:
        proc.terminate()
        proc.wait(10)


def test_cia402_drive_errors(rig):
    from spfinger.drivers.cia402 import MC3001

    cf, sim, _ = rig
    drive: MC3001 = cf.drives[1]
    with pytest.raises(ValueError, match="unknown mode"):
        drive.set_mode("turbo")
    drive.set_mode("profile_position")
    assert sim.drive(2).mode == 1
    sim.drive(2).faults.silent = True           # a dead node: SDO times out, clearly
    drive.node.sdo.RESPONSE_TIMEOUT = 0.05
    with pytest.raises(SdoError, match=r"node 2: SDO read 0x6041:00 failed"):
        drive.state()


def test_udp_multicast_runs_on_other_ports_do_not_hear_each_other(multicast):
    """The isolation the tests rely on: same group, another port → nothing arrives."""
    import can

    group, port = multicast
    other = port + 1 if port < 65535 else port - 1
    tx = open_bus("udp_multicast", group, port=port)
    same = open_bus("udp_multicast", group, port=port)
    elsewhere = open_bus("udp_multicast", group, port=other)
    try:
        tx.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        got = same.recv(2.0)
        assert got is not None and got.arbitration_id == 0x123
        assert elsewhere.recv(0.3) is None
    finally:
        for b in (tx, same, elsewhere):
            b.shutdown()


def test_the_drive_enforces_its_software_limits(rig):
    """0x607D is the last line of defence: a raw velocity RPDO that bypasses the finger's
    own clipping still stops at the limit the finger wrote."""
    from spfinger.drivers.od import SYNC_ID

    cf, _, finger = rig
    d = cf.drives[1]
    hi = TRUTH.limits[1, 1]
    for _ in range(400):                       # 4 s at full speed outwards, far past hi
        d.send_velocity(int(TRUTH.speed_limits[1] * d.units.counts_per_unit))
        cf.network.send_message(SYNC_ID, b"")
        time.sleep(0.0005)
    m2 = finger.axes[1].read()
    assert m2 <= hi + TRUTH.speed_limits[1] * 0.011, (m2, hi)
    assert m2 > hi - 0.5                       # it did drive out to the limit


def _square_over_can(faults, seed=0, sync_loss=0.0):
    """The flexion square, path following, over CAN with ``faults`` on the drives: the max
    distance of the true tip from where it should be (mm), and the finger's loss counts."""
    from spfinger.kinematics import FingerModel
    from spfinger.planners.control import Kinematics
    from spfinger.planners.paths import paper_path
    from spfinger.planners.task import run_path

    finger = SimulatedFinger(TRUTH, seed=seed)
    path = paper_path("square", "flexion")
    # the synchronous bus: every frame delivered at once, so what is lost is what the
    # faults drop, not what a loaded host delivers after the response timeout
    with over_can("synchronous", finger, faults=faults, sync_loss=sync_loss, seed=seed,
                  response_timeout=0.01, heartbeat_timeout_s=1.0) as (cf, _):
        cf.start()
        log = run_path(cf, Kinematics(FingerModel(TRUTH)), path, 10.0, mode="follow",
                       dwell_s=0.0)
    # the finger's clock and the simulator's run together: one SYNC, one physics step
    t0 = finger.t - (log.t[-1] - log.task_start) - cf.period
    ts = np.arange(0.0, log.path_done - log.task_start, 1 / 30)
    err = np.linalg.norm(finger.tips_at(t0 + ts) - path.point_at(ts * 10.0), axis=1)
    return float(np.max(err)), cf.missed_total


def test_ten_percent_tpdo_loss_completes_the_square_without_a_false_stop():
    clean, missed0 = _square_over_can(None)
    lossy, missed = _square_over_can({n: Faults(drop_probability=0.1, seed=n)
                                      for n in (1, 2, 3)})
    # frames were really lost, and the run finished: no false stop
    assert missed > 100 and missed0 < 0.1 * missed, (missed0, missed)
    assert lossy <= 1.1 * clean, (lossy, clean)


def test_ten_percent_sync_loss_completes_the_square_without_a_false_stop():
    clean, missed0 = _square_over_can(None)
    lossy, missed = _square_over_can(None, sync_loss=0.1)
    # a lost SYNC is a cycle with no answer from any drive: three missed readings
    assert missed > 100 and missed0 < 0.1 * missed, (missed0, missed)
    assert lossy <= 1.1 * clean, (lossy, clean)


def test_a_late_reading_is_used_with_its_age():
    """A TPDO that missed its cycle and arrives before the next SYNC goes out (the drive's
    next one lost) is the previous SYNC's answer: used one period old, carried forward at
    the measured speed, so the finger's position never lags a cycle behind. (On the
    synchronous bus the late frame lands exactly between the host's RPDOs and its SYNC; a
    late frame arriving after the SYNC cannot be told by time.)"""
    finger = SimulatedFinger(TRUTH, effects=DriveEffects.ideal())
    worst = 0.0
    with over_can("synchronous", finger, faults={2: Faults(late_probability=0.1, seed=3)},
                  heartbeat_timeout_s=1.0, response_timeout=0.01) as (cf, _):
        cf.start()
        cf.command_velocities(np.array([0.0, -1.0, 0.0]))
        for _ in range(30):                       # up to speed (the first readings' speed)
            cf.sync()
        for _ in range(400):
            cf.sync()
            worst = max(worst, abs(cf.read_encoders()[1] - finger.axes[1].feedback()))
    # a late reading taken as fresh would be one period (0.01 mm at 1 mm/s) behind
    assert worst < 0.002, worst
    assert cf.stale_total > 20


def test_an_implausible_reading_is_refused_not_used():
    """Corrupted TPDOs (a high bit of the position flipped) are refused like lost ones: the
    run completes and no reading the finger accepted jumps further than the motor can go."""
    finger = SimulatedFinger(TRUTH, effects=DriveEffects.ideal())
    readings = []
    with over_can("virtual", finger, faults={2: Faults(corrupt_probability=0.05, seed=4)},
                  response_timeout=0.01) as (cf, _):
        cf.start()
        cf.command_velocities([0.0, -5.0, 0.0])
        for _ in range(300):
            cf.sync()
            readings.append(cf.read_encoders()[1])
    assert cf.rejected_total > 5
    steps = np.abs(np.diff(readings))
    assert steps.max() < 2 * 5.0 * cf.period * 3, steps.max()   # mm; a flip is ≥ 8 mm
    assert readings[-1] == pytest.approx(finger.axes[1].read(), abs=1e-3)


def test_a_loop_over_its_overrun_budget_stops_the_motors():
    from spfinger.drivers.errors import DriveTimeoutError

    finger = SimulatedFinger(TRUTH, effects=DriveEffects.ideal(), period=0.02)
    with over_can("virtual", finger, period=0.02, realtime=True,
                  heartbeat_timeout_s=1.0) as (cf, sim):
        cf.start()
        cf.command_velocities(np.array([0.0, -0.5, 0.0]))
        for _ in range(10):
            cf.sync()
        # a loaded machine may overrun by itself: the budget is what it did, the three
        # forced here and room for five of its own meanwhile
        natural = len(cf.overruns)
        cf.overrun_budget = (natural + 3 + 5, 50)
        for _ in range(3):                     # within the budget: counted, no stop
            time.sleep(0.05)
            cf.sync()
        assert len(cf.overruns) >= natural + 3
        # (fewer than 50 cycles so far: every overrun is in the window) at the budget, one
        # more overrun is one too many
        cf.overrun_budget = (len(cf.overruns), 50)
        time.sleep(0.05)
        with pytest.raises(DriveTimeoutError, match="of the last 50 cycles"):
            cf.sync()
        deadline = time.monotonic() + 2.0          # the quick stop crosses the threaded bus
        while any(d.state == "operation enabled" for d in sim.drives):
            assert time.monotonic() < deadline, [d.state for d in sim.drives]
            time.sleep(0.005)
        assert {d.state for d in sim.drives} <= {"quick stop active", "switch on disabled"}

"""The paced cycle's own rules: silence, restarts, loss, a stalled host, the drives' stops.

In-process drives (python-can's ``virtual`` bus, the drives stepping on SYNC) under a
paced ``CANFinger``: the drives' heartbeats and the host's run in their own threads as
they would on a real bus. Counts of cycles are bounded from above only (a loaded host runs
fewer, later cycles in the same time, never more).
"""

from __future__ import annotations

import contextlib
import itertools
import time

import numpy as np
import pytest

from spfinger.drivers.bus import open_bus
from spfinger.drivers.config import Stopping
from spfinger.drivers.errors import DriveError, DriveSilentError
from spfinger.drivers.finger import CANFinger
from spfinger.drivers.od import OD
from spfinger.sim.can_drives import Faults, SimulatedBusDrives
from spfinger.sim.drive import DriveEffects
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.truth import default_truth

TRUTH = default_truth()
_channels = itertools.count()


@contextlib.contextmanager
def paced(faults=None, effects=None, clock="sync", **kwargs):
    """A started, paced CANFinger over in-process drives; (finger, drives, a third bus)."""
    ch = f"cycle-{next(_channels)}"
    a, b, c = (open_bus("virtual", ch) for _ in range(3))
    finger = SimulatedFinger(TRUTH, effects=effects or DriveEffects.ideal())
    sim = SimulatedBusDrives(a, finger, faults=faults, clock=clock)
    kwargs.setdefault("heartbeat_timeout_s", 1.0)
    kwargs.setdefault("sync_watch", False)
    kwargs.setdefault("overrun_budget", (100, 100))
    cf = CANFinger(b, TRUTH.limits, TRUTH.speed_limits, realtime=True, **kwargs)
    try:
        cf.start()
        yield cf, sim, c
    finally:
        cf.close()
        sim.close()
        for bus in (a, b, c):
            bus.shutdown()


def _run(cf, cycles, velocity=(0.0, -1.0, 0.0)):
    cf.command_velocities(np.asarray(velocity))
    for _ in range(cycles):
        cf.sync()


def test_a_silent_drive_stops_the_finger_within_its_silent_periods():
    with paced(faults={2: Faults()}, silent_periods=3, watchdog_cycles=20) as (cf, sim, _):
        _run(cf, 20)
        sim.drive(2).fall_silent()
        n = 0
        with pytest.raises(DriveSilentError, match=r"node 2: silent for \d+ ms while the "
                                                   r"others answer"):
            while n < 50:
                n += 1
                cf.sync()
        # three periods of silence, and the cycle it is seen in (not the 20-cycle watchdog)
        assert n <= 3 + 2, n
        # the others quick-stopped (RPDO1 on the threaded bus: a moment to arrive)
        deadline = time.monotonic() + 2.0
        while any(sim.drive(k).state == "operation enabled" for k in (1, 3)):
            assert time.monotonic() < deadline, "nodes 1 and 3 were not stopped"
            time.sleep(0.01)
        assert {sim.drive(k).state for k in (1, 3)} <= {"quick stop active",
                                                       "switch on disabled"}


def test_a_rebooted_drive_stops_the_finger():
    """An NMT reset of node 3 from a third node: its boot-up frame ends the run (its PDO
    mapping and limits are gone with the reset)."""
    with paced() as (cf, _, third):
        _run(cf, 10)
        import can

        third.send(can.Message(arbitration_id=0, data=[0x81, 3], is_extended_id=False))
        with pytest.raises(DriveSilentError, match=r"node 3 restarted \(boot-up frame\)"):
            for _ in range(20):
                cf.sync()


def test_a_lossy_bus_stops_on_the_share_of_lost_readings():
    lossy = {n: Faults(drop_probability=0.6, seed=n) for n in (1, 2, 3)}
    with paced(faults=lossy, watchdog_cycles=1000, silent_periods=0) as (cf, _, _):
        with pytest.raises(DriveSilentError, match=r"\d+ % of the drives' answers to the "
                                                   r"last 100 SYNCs lost"):
            _run(cf, 400, (0.0, 0.0, 0.0))
        assert cf.cycles >= 100


def test_after_a_stalled_host_no_drive_is_resumed_by_the_routine_controlword():
    """0x605A = 6 holds "quick stop active", from where "enable operation" (the word every
    cyclic RPDO carries) resumes (CiA 402 transition 16). The host's heartbeat stops for
    longer than the drives' watch (a frozen process): they stop themselves; when the loop
    comes back it must look before it commands, and then stop."""
    import can

    with paced(quick_stop_option=6, heartbeat_timeout_s=0.06) as (cf, sim, third):
        _run(cf, 20)
        cf._heartbeat.stop()                   # what SIGSTOP does to the heartbeat thread
        time.sleep(0.4)
        assert [d.state for d in sim.drives] == ["quick stop active"] * 3
        # these drives step on SYNC: a few from another node run their braking ramps out
        for _ in range(20):
            third.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
            time.sleep(0.005)
        time.sleep(0.1)
        here = [ax.x for ax in sim.finger.axes]
        # the drives' EMCY (heartbeat lost) or their statusword ends the run
        with pytest.raises(DriveError, match="EMCY 0x8130|left 'operation enabled' "
                                             r"\(quick stop active\)"):
            for _ in range(5):
                cf.sync()
        # not one cycle resumed: an "enable operation" would have run m2 for a period
        assert [ax.x for ax in sim.finger.axes] == here
        assert all(d.state != "operation enabled" for d in sim.drives)
        cf._heartbeat = None


def test_the_drives_brake_by_the_deceleration_the_driver_wrote():
    """Quick stop of m2 from 8 mm/s at two set decelerations (no lag: the ramp alone): the
    distance is v²/2a of each, read back from the drive as written."""
    distances = []
    for decel in (50.0, 200.0):
        stopping = [None, Stopping(quick_stop_decel=decel), None]
        ch = f"brake-{next(_channels)}"
        a, b = open_bus("synchronous", ch), open_bus("synchronous", ch)
        finger = SimulatedFinger(TRUTH, effects=DriveEffects.ideal())
        sim = SimulatedBusDrives(a, finger)
        cf = CANFinger(b, TRUTH.limits, TRUTH.speed_limits, heartbeat_timeout_s=1.0,
                       stopping=stopping)
        try:
            cf.start()
            d = cf.drives[1]
            assert d.sdo_read(OD.QUICK_STOP_DECEL) == round(decel * d.units.counts_per_unit)
            assert d.sdo_read(OD.QUICK_STOP_OPTION) == 2
            _run(cf, 60, (0.0, -8.0, 0.0))
            here = finger.axes[1].x
            cf.stop()
            for _ in range(100):
                cf.network.send_message(0x80, b"")      # SYNC: the physics steps
            distances.append(abs(finger.axes[1].x - here))
            assert sim.drive(2).state == "switch on disabled"      # option 2: then off
        finally:
            cf.started = False
            cf.close()
            sim.close()
            a.shutdown()
            b.shutdown()
    expected = [64.0 / (2 * 50.0), 64.0 / (2 * 200.0)]
    assert distances == pytest.approx(expected, rel=0.1), (distances, expected)


def test_the_stopping_defaults_follow_the_speed_limits():
    s = Stopping().resolved(10.0, rotary=False)
    assert (s.quick_stop_decel, s.profile_velocity, s.profile_accel) == (200.0, 10.0, 100.0)
    assert s.braking(10.0) == pytest.approx((0.25, 0.05))
    assert Stopping(stop_margin=1.0).resolved(1.0, rotary=True).stop_margin == 1.0
    with pytest.raises(DriveError, match="quick-stop option 3"):
        CANFinger(open_bus("virtual", "qs"), TRUTH.limits, TRUTH.speed_limits,
                  quick_stop_option=3)


def test_a_paced_loop_keeps_full_collections_out_and_gives_the_collector_back():
    """What existed at start is frozen out of the collector while the loop runs (a full
    collection walks it all, tens of ms: whole periods late), and handed back at close, the
    loop's own short-lived garbage collected as usual meanwhile."""
    import gc
    import weakref

    assert gc.get_freeze_count() == 0
    with paced() as (cf, _sim, _):
        assert gc.get_freeze_count() > 1000   # the interpreter's and the finger's objects
        class Node:
            pass

        refs = []
        for _ in range(5):
            a, b = Node(), Node()
            a.other, b.other = b, a          # a cycle only the collector frees
            refs.append(weakref.ref(a))
        del a, b
        _run(cf, 5)
        gc.collect()
        assert all(r() is None for r in refs)
        assert gc.get_freeze_count() > 1000        # a collection does not thaw them
    assert gc.get_freeze_count() == 0


def test_after_a_silence_they_all_shared_the_first_to_answer_again_do_not_condemn_the_last():
    """All three drives quiet for five periods (a stall of their process, the adapter's),
    then nodes 1 and 3 answer a cycle before node 2: no stop. Node 2 never answering again
    is still stopped, once the others have answered for its three periods."""
    for node_2_returns in (True, False):
        with paced(faults={k: Faults() for k in (1, 2, 3)}, silent_periods=3,
                   watchdog_cycles=20) as (cf, sim, _):
            _run(cf, 20)
            for k in (1, 2, 3):
                sim.drive(k).fall_silent()
            _run(cf, 5)
            sim.drive(1).fall_silent(False)
            sim.drive(3).fall_silent(False)
            _run(cf, 1)
            if node_2_returns:
                sim.drive(2).fall_silent(False)
                _run(cf, 10)                      # no stop
                continue
            n = 0
            with pytest.raises(DriveSilentError, match="node 2: silent for"):
                while n < 20:
                    n += 1
                    cf.sync()
            assert n <= 3 + 2, n


def test_after_this_host_stalled_the_distance_the_drives_moved_meanwhile_is_believed():
    """The plausibility check on a reading (no further than twice the top speed allows)
    counts the time since the last reading, not the cycles: a host that stalled for eight
    periods ran no cycles while the drives (on their own clock) moved on at 90 % of the
    top speed; their readings afterwards are real, not refused as impossible jumps."""
    with paced(clock="wall") as (cf, _sim, _):
        v = -0.9 * float(TRUTH.speed_limits[1])      # away from m2's upper limit
        _run(cf, 10, velocity=(0.0, v, 0.0))
        time.sleep(0.08)
        _run(cf, 1, velocity=(0.0, v, 0.0))
        assert cf.rejected_total == 0    # (counting cycles, 1 refused here, 5 in all)
        _run(cf, 5, velocity=(0.0, v, 0.0))
        assert cf.rejected_total == 0

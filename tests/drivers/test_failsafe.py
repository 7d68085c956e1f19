"""The drives stop on their own when the host dies.

The controller (``spfinger run-path`` over udp_multicast) is SIGKILLed mid-path while the
simulated drives run in a process of their own on wall-clock time. The test watches the bus
with nothing but upstream canopen/python-can: the heartbeat-loss EMCY of every drive, and
afterwards each drive's state and position by SDO through ``canopen.RemoteNode``.
"""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import time

import pytest

from spfinger.drivers.od import object_dictionary
from tests.drivers.helpers import wait_until_moving


@pytest.mark.skipif(sys.platform != "linux", reason="udp_multicast and SIGKILL as on Linux")
def test_sigkill_of_the_controller_stops_every_drive(tmp_path, multicast):
    import can
    import canopen

    group, port = multicast
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    server = subprocess.Popen(
        [sys.executable, "-m", "spfinger.cli", "sim-drives", "--interface", "udp_multicast",
         "--channel", group, "--bus-kwargs", f"port={port}", "--seconds", "90"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    controller = None
    watcher = can.Bus(interface="udp_multicast", channel=group, port=port)
    try:
        assert server.stdout.readline().strip() == "ready"
        controller = subprocess.Popen(
            [sys.executable, "-m", "spfinger.cli", "run-path", "--path", "square",
             "--trials", "1", "--backend", "can", "--interface", "udp_multicast",
             "--channel", group, "--bus-kwargs", f"port={port}", "--out",
             str(tmp_path / "run")], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            env=env)
        wait_until_moving(watcher, controller)   # enabled and moving
        time.sleep(0.5)                               # well inside the path
        t_kill = time.monotonic()
        controller.send_signal(signal.SIGKILL)
        controller.wait(10)
        lost: dict[int, float] = {}
        while len(lost) < 3 and time.monotonic() < t_kill + 10.0:
            msg = watcher.recv(0.1)
            if msg is not None and 0x81 <= msg.arbitration_id <= 0x83 and \
                    struct.unpack_from("<H", msg.data, 0)[0] == 0x8130:
                lost.setdefault(msg.arbitration_id - 0x80, time.monotonic() - t_kill)
        # every drive reacted on its own (how fast is benchmarks/bench_failsafe.py's: a
        # loaded test machine stalls the drives' watch threads too)
        assert sorted(lost) == [1, 2, 3], lost
        time.sleep(0.4)                               # the quick-stop ramp ends
        net = canopen.Network(watcher)
        net.NOTIFIER_CYCLE = 0.05
        net.connect()
        try:
            for nid in (1, 2, 3):
                node = canopen.RemoteNode(nid, object_dictionary(nid))
                net.add_node(node)
                node.sdo.RESPONSE_TIMEOUT = 1.0
                sw = node.sdo["Statusword"].raw
                assert sw & 0x6F != 0x27, f"node {nid} still operation enabled (0x{sw:04X})"
                # at standstill: the drive's velocity actual (0x606C) is zero. On a loaded
                # machine the drives' wall-clock physics fall behind and the quick-stop
                # ramp may take longer: up to five looks, 0.3 s apart
                speeds = [node.sdo[0x606C].raw]
                while speeds[-1] != 0 and len(speeds) < 5:
                    time.sleep(0.3)
                    speeds.append(node.sdo[0x606C].raw)
                assert speeds[-1] == 0, f"node {nid} still moving: {speeds} counts/s"
                # and nowhere past its limits (0x607D, set from the parameter file)
                pos = node.sdo[0x6064].raw
                lo, hi = node.sdo[0x607D][1].raw, node.sdo[0x607D][2].raw
                assert lo <= pos <= hi, (nid, lo, pos, hi)
        finally:
            net.disconnect()
            watcher = None
        print(f"heartbeat loss seen {1000 * min(lost.values()):.0f}-"
              f"{1000 * max(lost.values()):.0f} ms after SIGKILL")
    finally:
        if controller is not None and controller.poll() is None:
            controller.kill()
        server.terminate()
        server.wait(10)
        if watcher is not None:
            watcher.shutdown()


def test_a_hung_control_loop_stops_the_drives_while_the_heartbeat_lives():
    """The host's process is alive (its heartbeat thread goes on) but the control loop
    hangs: the drives watch SYNC (0x1006, written by the paced driver) and stop."""
    import numpy as np

    from spfinger.drivers.bus import open_bus
    from spfinger.drivers.errors import DriveError
    from spfinger.drivers.finger import CANFinger
    from spfinger.sim.can_drives import SimulatedBusDrives
    from spfinger.sim.drive import DriveEffects
    from spfinger.sim.finger import SimulatedFinger
    from spfinger.sim.truth import default_truth

    truth = default_truth()
    ch = f"hang-{os.getpid()}"
    a, b = open_bus("virtual", ch), open_bus("virtual", ch)
    finger = SimulatedFinger(truth, effects=DriveEffects.ideal())
    sim = SimulatedBusDrives(a, finger, clock="wall")
    # the host heartbeat's watch at 1 s: within the 0.5 s hang only the SYNC watch may
    # act (at the 60 ms default a machine stalled by other work once let the heartbeat
    # watch fire first, 0x8130, which is a safe stop but not what this test is about)
    cf = CANFinger(b, truth.limits, truth.speed_limits, realtime=True,
                   heartbeat_timeout_s=1.0)
    try:
        cf.start()
        cf.command_velocities(np.array([0.0, -0.5, 0.5]))
        for _ in range(30):
            cf.sync()
        assert [d.state for d in sim.drives] == ["operation enabled"] * 3
        time.sleep(0.5)                                   # the loop hangs; heartbeat on
        assert [d.state for d in sim.drives] == ["switch on disabled"] * 3
        assert all(abs(ax.v) < 1e-9 for ax in finger.axes)
        codes = [hex(d.error_code) for d in sim.drives]
        assert codes == ["0x8100"] * 3, codes                       # SYNC lost
        with pytest.raises(DriveError, match="EMCY 0x8100"):      # and the host hears it
            cf.sync()
    finally:
        cf.close()
        sim.close()
        a.shutdown()
        b.shutdown()

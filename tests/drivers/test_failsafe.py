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
        # wait until the drives are enabled and moving: velocity RPDOs with a nonzero target
        deadline = time.monotonic() + 60
        moving = 0
        while moving < 50:
            msg = watcher.recv(1.0)
            assert time.monotonic() < deadline and controller.poll() is None, \
                "the controller never got the finger moving"
            if msg is not None and 0x401 <= msg.arbitration_id <= 0x403 and \
                    struct.unpack_from("<i", msg.data, 2)[0] != 0:
                moving += 1
        time.sleep(0.5)                               # well inside the path
        t_kill = time.monotonic()
        controller.send_signal(signal.SIGKILL)
        controller.wait(10)
        lost: dict[int, float] = {}
        while len(lost) < 3 and time.monotonic() < t_kill + 3.0:
            msg = watcher.recv(0.1)
            if msg is not None and 0x81 <= msg.arbitration_id <= 0x83 and \
                    struct.unpack_from("<H", msg.data, 0)[0] == 0x8130:
                lost.setdefault(msg.arbitration_id - 0x80, time.monotonic() - t_kill)
        assert sorted(lost) == [1, 2, 3], lost
        # every drive reacted within its 100 ms watch (plus slack for a loaded machine)
        assert max(lost.values()) < 0.6, lost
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
                # at rest but for the reading's own noise (the Hall-only m1 flickers by a
                # count or two); a drive running on would move tens of counts every time.
                # On a loaded machine the drives' wall-clock physics fall behind and the
                # quick-stop ramp may take longer: up to five looks, 0.3 s apart
                steps = []
                p1 = node.sdo["Position actual value"].raw
                for _ in range(5):
                    time.sleep(0.3)
                    p2 = node.sdo["Position actual value"].raw
                    steps.append(p2 - p1)
                    if abs(p2 - p1) <= 3:
                        break
                    p1 = p2
                assert abs(steps[-1]) <= 3, f"node {nid} still moving: steps {steps} counts"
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

"""A bus log of ``run-path --backend can``, captured by python-can's own logger.

The drives (``spfinger sim-drives``), the controller (``spfinger run-path``) and the logger
(``python -m can.logger``) are three processes on one udp_multicast group and port of this
test's own; the log is read back with python-can's ``LogReader``. What is checked is what a
bus analyser would show, by frame order rather than by the (loaded) host's receive times:
each cycle's frames and bits against the budget, one SYNC per cycle the run reports, the
PDOs in use.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from spfinger.drivers.od import BusBudget, frame_bits


@pytest.mark.skipif(sys.platform != "linux", reason="udp_multicast and signals as on Linux")
def test_captured_bus_log_shows_the_budgeted_cycle_and_a_sync_per_cycle(
        tmp_path, multicast, patient_drives):
    import can

    group, port = multicast
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    bus_args = ["--interface", "udp_multicast", "--channel", group,
                "--bus-kwargs", f"port={port}"]
    drives = subprocess.Popen([sys.executable, "-m", "spfinger.cli", "sim-drives", *bus_args,
                               "--seconds", "120"], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env)
    log = tmp_path / "bus.asc"
    logger = None
    try:
        assert drives.stdout.readline().strip() == "ready"
        logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "udp_multicast",
                                   "-c", group, "--bus-kwargs", f"port={port}", "-f",
                                   str(log)], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, env=env)
        # the logger's socket is bound once it says so (its first line)
        assert logger.stdout.readline().startswith("Connected to")
        run = subprocess.run([sys.executable, "-m", "spfinger.cli", "run-path", "--path",
                              "square", "--trials", "1", "--backend", "can", *bus_args,
                              "--drives", patient_drives, "--out", str(tmp_path / "run"),
                              "--no-plots"],
                             capture_output=True, text=True, env=env, timeout=120)
        assert run.returncode == 0, run.stderr
        time.sleep(0.3)
    finally:
        if logger is not None:
            logger.send_signal(signal.SIGINT)
            logger.wait(10)
        drives.send_signal(signal.SIGTERM)
        drives.wait(10)
    frames = [m for m in can.LogReader(str(log)) if not m.is_error_frame]
    is_sync = np.array([m.arbitration_id == 0x080 for m in frames])
    assert is_sync.sum() > 300
    # what each cycle puts on the bus, by frame order, not by time (the timestamps are
    # the logger's receive times, a loaded host's): between two SYNCs, the three drives'
    # RPDO and TPDO2 and heartbeat, and now and then the host's heartbeat
    starts = np.flatnonzero(is_sync)
    cycles = [frames[a + 1:b] for a, b in itertools.pairwise(starts)]
    budget = BusBudget(250_000)
    bits = np.array([frame_bits(0) + sum(frame_bits(len(m.data)) for m in c
                                         if m.arbitration_id != 0x77F) for c in cycles])
    assert float(np.median(bits)) == budget.cycle_bits
    # every drive's TPDO2 and one of its RPDOs once a cycle, counted over the whole run
    # (on a loaded host a frame may land beyond the next SYNC: then in the next interval)
    ids = [m.arbitration_id for m in frames[starts[0]:starts[-1]]]
    n = len(starts) - 1
    for node in (1, 2, 3):
        tpdo = ids.count(0x280 + node)
        rpdo = ids.count(0x300 + node) + ids.count(0x400 + node)
        assert 0.9 * n <= tpdo <= n + 2 and 0.9 * n <= rpdo <= n + 2, (node, tpdo, rpdo, n)
    # one SYNC per control cycle the run reports (and the few of the start-up)
    loop = json.loads((tmp_path / "run" / "metrics.json").read_text())["control_loop"]
    cycles = sum(t["cycles"] for t in loop["per_trial"])
    assert loop["per_trial"][0]["paced"] is True
    assert cycles <= is_sync.sum() <= cycles + 200, (cycles, int(is_sync.sum()))
    inside = frames[starts[0]:starts[-1] + 1]
    ids = {m.arbitration_id for m in inside}
    assert {0x181, 0x182, 0x183, 0x381, 0x382, 0x383}.isdisjoint(ids)   # TPDO1/3 off
    assert {0x281, 0x282, 0x283} <= ids

"""A bus log of ``run-path --backend can``, captured by python-can's own logger.

The drives (``spfinger sim-drives``), the controller (``spfinger run-path``) and the logger
(``python -m can.logger``) are three processes on one udp_multicast group and port of this
test's own; the log is read back with python-can's ``LogReader``. What is checked is what a
bus analyser would show: the SYNC rate against the configured period, and the bus load at
250 kbit/s against the budget.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from spfinger.drivers.od import BusBudget, frame_bits


@pytest.mark.skipif(sys.platform != "linux", reason="udp_multicast and signals as on Linux")
def test_captured_bus_log_shows_the_configured_period_and_the_budgeted_load(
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
                                   str(log)], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, env=env)
        time.sleep(1.0)                      # the logger's socket is bound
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
    sync = np.array([m.timestamp for m in frames if m.arbitration_id == 0x080])
    assert sync.size > 300
    # the cyclic part of the run: from the first to the last SYNC
    period = float(np.median(np.diff(sync)))
    mean_period = (sync[-1] - sync[0]) / (sync.size - 1)
    assert period == pytest.approx(0.01, rel=0.01)
    assert mean_period == pytest.approx(0.01, rel=0.01)
    inside = [m for m in frames if sync[0] <= m.timestamp <= sync[-1]]
    bits = sum(frame_bits(len(m.data)) for m in inside)
    load = bits / ((sync[-1] - sync[0]) * 250_000)
    budget = BusBudget(250_000).load(0.01)          # 29.8 %: SYNC + 3 RPDO + 3 TPDO
    # the budget plus the host's 10 ms heartbeat (and a few SDO/mode switches)
    assert budget - 0.01 < load < budget + 0.03, (load, budget)
    ids = {m.arbitration_id for m in inside}
    assert {0x181, 0x182, 0x183, 0x381, 0x382, 0x383}.isdisjoint(ids)   # TPDO1/3 off
    assert {0x281, 0x282, 0x283} <= ids

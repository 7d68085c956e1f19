"""The driver on an imperfect transport, the drives in another process.

``spfinger run-path`` on the host's side of ``spfinger can-bridge``, ``spfinger
sim-drives`` on the other (:class:`spfinger.sim.bridge.BridgedDrives`): what a USB adapter
and a real bus add — lost frames by class, latency, a babbler, a pulled cable — between
two processes that know nothing of each other. How much each costs is
``benchmarks/bench_can_faults.py``'s; here, what must happen.
"""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import time

import pytest

from spfinger.sim.bridge import BridgedDrives, frame_class, parse_loss
from tests.drivers.helpers import wait_until_moving

pytestmark = pytest.mark.skipif(sys.platform != "linux",
                                reason="udp_multicast and signals as on Linux")


def _run_path(lab, out, *extra, timeout=180):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.run(
        [sys.executable, "-m", "spfinger.cli", "run-path", "--path", "square", "--trials",
         "1", "--backend", "can", *lab.host_args, "--out", str(out), "--no-plots", *extra],
        capture_output=True, text=True, env=env, timeout=timeout)


def test_frame_classes_and_loss_tables():
    assert [frame_class(i) for i in (0, 0x80, 0x82, 0x182, 0x282, 0x302, 0x402, 0x582,
                                     0x602, 0x702, 0x7F0)] == [
        "nmt", "sync", "emcy", "tpdo", "tpdo", "rpdo", "rpdo", "sdo", "sdo", "heartbeat",
        "other"]
    assert parse_loss("all=0.1,sdo=0.02") == {"sync": 0.1, "emcy": 0.1, "tpdo": 0.1,
                                              "rpdo": 0.1, "heartbeat": 0.1, "sdo": 0.02}
    with pytest.raises(ValueError, match="unknown frame class 'pdo'"):
        parse_loss("pdo=0.1")
    with pytest.raises(ValueError, match=r"must be in 0\.\.1"):
        parse_loss("sync=2")


def test_one_percent_loss_with_an_adapters_latency_completes(tmp_path, multicast_pair,
                                                             patient_drives):
    host, drives = multicast_pair
    imp = ["--loss", "sync=0.01,rpdo=0.01,tpdo=0.01", "--latency-ms", "2", "--jitter-ms", "3"]
    with BridgedDrives(host, drives, imp) as lab:
        run = _run_path(lab, tmp_path / "run", "--drives", patient_drives)
    assert run.returncode == 0, run.stderr[-2000:]
    # the bridge did lose frames of every class it was told to
    for cls in ("sync", "rpdo", "tpdo"):
        assert f" {cls} lost: " in lab.bridge_report, lab.bridge_report


def test_thirty_percent_loss_is_a_safe_stop_that_names_the_loss(tmp_path, multicast_pair):
    host, drives = multicast_pair
    with BridgedDrives(host, drives, ["--loss", "all=0.3"]) as lab:
        run = _run_path(lab, tmp_path / "run")
    assert run.returncode == 1
    line = run.stderr.strip().splitlines()[-1]
    assert "motors stopped" in line and "lost" in line, line


@pytest.mark.parametrize("how", ["unplug", "cut"])
def test_a_pulled_cable_stops_the_run_naming_the_drive(tmp_path, multicast_pair,
                                                      patient_drives, how):
    """Node 2 unplugged in the drives' process (it hears and sends nothing), or its
    frames cut by the bridge: the run stops and names node 2."""
    host, drives = multicast_pair
    bridge, sim = (["--cut", "2@3"], []) if how == "cut" else ([], ["--unplug", "2@3"])
    with BridgedDrives(host, drives, bridge, sim) as lab:
        run = _run_path(lab, tmp_path / "run", "--drives", patient_drives)
    assert run.returncode == 1
    line = run.stderr.strip().splitlines()[-1]
    # (the patient configuration's 10 silent periods outlast the 8-cycle watchdog: the
    # silence rule itself is test_cycle's)
    assert "node 2: silent for" in line or "node 2: no answer to SYNC" in line, line
    if how == "cut":
        assert "drives→host cut" in lab.bridge_report


def test_a_drive_in_fault_stops_every_motor_naming_it(tmp_path, multicast_pair,
                                                     patient_drives):
    """Node 2 faults in the drives' process (``sim-drives --fault``, i.e.
    ``spfinger.sim.can_server.serve(fault=...)``: a following error, EMCY 0x8611) while the
    square runs: the run stops naming node 2's fault, and by the drives' own positions
    every motor is at rest afterwards (how fast is bench_can_faults.py's)."""
    from spfinger.sim.lab import read_world

    host, drives = multicast_pair
    world = tmp_path / "world.csv"
    with BridgedDrives(host, drives, [], ["--fault", "2@3", "--world", str(world)]) as lab:
        run = _run_path(lab, tmp_path / "run", "--drives", patient_drives)
        time.sleep(0.5)                      # the drives go on recording at rest
    assert run.returncode == 1
    line = run.stderr.strip().splitlines()[-1]
    assert "node 2" in line and "following error" in line, line
    w = read_world(world)
    late = w.t >= w.t[-1] - 0.3
    assert late.sum() > 5
    spread = w.motors[late].max(axis=0) - w.motors[late].min(axis=0)
    # at rest: within the simulated joint play's noise (σ 0.35 mrad, 4 µm)
    assert spread[0] < 3e-3 and spread[1] < 0.03 and spread[2] < 0.03, spread


def test_after_sigstop_no_drive_moves_again_until_recovery(tmp_path, multicast):
    """0x605A = 6 holds "quick stop active", from where the routine "enable operation"
    resumes a drive (transition 16). The controller is frozen for 1 s (SIGSTOP: its
    heartbeat thread too), the drives stop themselves; after SIGCONT it must look, not
    command: no drive's statusword shows "operation enabled" again."""
    import can

    group, port = multicast
    drives_yaml = tmp_path / "drives.yaml"
    drives_yaml.write_text(
        f"bus: {{interface: udp_multicast, channel: {group}, kwargs: {{port: {port}}}}}\n"
        "quick_stop_option: 6\nsilent_periods: 10\n")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    server = subprocess.Popen(
        [sys.executable, "-m", "spfinger.cli", "sim-drives", "--drives", str(drives_yaml),
         "--seconds", "90"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=env)
    watcher = can.Bus(interface="udp_multicast", channel=group, port=port)
    controller = None
    try:
        assert server.stdout.readline().strip() == "ready"
        controller = subprocess.Popen(
            [sys.executable, "-m", "spfinger.cli", "run-path", "--path", "square", "--trials",
             "1", "--backend", "can", "--drives", str(drives_yaml), "--out",
             str(tmp_path / "run"), "--no-plots"], stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True, env=env)
        wait_until_moving(watcher, controller)   # enabled and moving
        controller.send_signal(signal.SIGSTOP)
        time.sleep(1.0)
        while watcher.recv(0.0) is not None:        # what was said while it was frozen
            pass
        controller.send_signal(signal.SIGCONT)
        enabled_again = []
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            msg = watcher.recv(0.1)
            if msg is not None and 0x281 <= msg.arbitration_id <= 0x283:
                sw = struct.unpack_from("<H", msg.data, 0)[0]
                if sw & 0x6F == 0x27:
                    enabled_again.append((msg.arbitration_id - 0x280, hex(sw)))
        _, err = controller.communicate(timeout=30)
        assert controller.returncode == 1, err[-1500:]
        assert not enabled_again, enabled_again
        assert "motors stopped" in err.strip().splitlines()[-1]
    finally:
        if controller is not None and controller.poll() is None:
            controller.kill()
        server.terminate()
        server.wait(10)
        watcher.shutdown()

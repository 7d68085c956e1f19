"""`spfinger identify-drives` writes a drive model that run-path then uses."""

from __future__ import annotations

import json
import re

import pytest

from spfinger.cli import main
from spfinger.kinematics import load_params
from spfinger.planners.task import drives_of


def test_identify_drives_on_the_simulator(tmp_path, capsys):
    out = tmp_path / "p.json"
    assert main(["params", "nominal", "--out", str(tmp_path / "n.json")]) == 0
    assert main(["identify-drives", "--params", str(tmp_path / "n.json"), "--backend", "sim",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "m1" in text and "tau" in text
    dm = drives_of(load_params(out))
    assert dm is not None and 0.05 < dm.tau_s[0] < 0.07 and 0.88 < dm.velocity_gain[0] < 0.92
    d = json.loads(out.read_text())
    assert d["drives"]["identified_from"].startswith("spfinger identify-drives, sim")


def test_identify_drives_bad_arguments(tmp_path, capsys):
    assert main(["params", "nominal", "--out", str(tmp_path / "n.json")]) == 0
    out = tmp_path / "p.json"
    with pytest.raises(SystemExit) as exc:   # a usage error: argparse's exit 2
        main(["identify-drives", "--params", str(tmp_path / "n.json"), "--fraction", "3",
              "--backend", "sim", "--out", str(out)])
    assert exc.value.code == 2
    assert "--fraction" in capsys.readouterr().err and not out.exists()


def test_can_check_passes_on_the_simulated_drives(capsys):
    assert main(["can-check"]) == 0
    out = capsys.readouterr()
    lines = out.out.strip().splitlines()
    assert len(lines) == 25 and all(line.startswith("PASS") for line in lines)
    names = {line[21:37].strip() for line in lines}
    assert names == {"identity", "device type", "modes", "factor group", "software limits",
                     "heartbeat watch", "stopping", "jog", "control loop"}
    assert "all 25 checks passed" in out.err
    # no expect configured: identity passes for any vendor, and says so
    assert all("WARNING: no expect" in line for line in lines if "identity" in line)
    stops = [line for line in lines if " stopping " in line]
    assert "0x605A = 2, 0x6085 = " in stops[1]
    assert "a quick stop from 10 mm/s travels 0.25 mm in 50 ms, room to the hard stop " \
           "0.5 mm" in stops[1], stops[1]


def test_can_check_fails_a_braking_distance_past_the_hard_stop(tmp_path, capsys):
    cfg = tmp_path / "drives.yaml"
    cfg.write_text("axes: {m2: {quick_stop_decel: 50, stop_margin: 0.5}}\n")
    assert main(["can-check", "--drives", str(cfg)]) == 1
    fails = [line for line in capsys.readouterr().out.splitlines() if line.startswith("FAIL")]
    assert len(fails) == 1 and " stopping " in fails[0] and "travels 1 mm" in fails[0] \
        and "TOO FAR" in fails[0], fails


def test_can_check_fails_on_an_unexpected_identity(tmp_path, capsys):
    cfg = tmp_path / "drives.yaml"
    cfg.write_text("expect: {vendor_id: 0x1234}\n")
    assert main(["can-check", "--drives", str(cfg)]) == 1
    out = capsys.readouterr()
    fails = [line for line in out.out.splitlines() if line.startswith("FAIL")]
    assert len(fails) == 3 and all("vendor_id 0x1234 expected" in f for f in fails)
    err = out.err.strip().splitlines()
    assert err[-1].endswith("3 of 25 checks failed (first: m1 (node 1) identity)")


def test_can_check_over_udp_against_sim_drives_in_another_process(multicast, patient_drives):
    import os
    import signal
    import subprocess
    import sys

    group, port = multicast
    bus = ["--interface", "udp_multicast", "--channel", group, "--bus-kwargs", f"port={port}"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    drives = subprocess.Popen([sys.executable, "-m", "spfinger.cli", "sim-drives", *bus,
                               "--seconds", "60"], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert drives.stdout.readline().strip() == "ready"
        run = subprocess.run([sys.executable, "-m", "spfinger.cli", "can-check", *bus,
                              "--drives", patient_drives],
                             capture_output=True, text=True, env=env, timeout=60)
    finally:
        drives.send_signal(signal.SIGINT)
        _, err = drives.communicate(timeout=10)
    assert run.returncode == 0, run.stdout + run.stderr
    loop = next(line for line in run.stdout.splitlines() if "control loop" in line)
    # the loop ran, at the configured period; how many cycles came late is the machine's
    # load, not the product's (benchmarks/ measure it)
    assert "for 100.00 Hz" in loop and re.search(r"\b\d+ overruns\b", loop), loop
    assert drives.returncode == 0 and "served" in err


def test_can_check_writes_and_reads_back_a_configured_homing_method(tmp_path, capsys):
    cfg = tmp_path / "drives.yaml"
    cfg.write_text("axes:\n  m2: {homing_method: -1}\n  m3: {homing_method: 99}\n")
    assert main(["can-check", "--drives", str(cfg)]) == 1       # 99 is no MC3001 method
    lines = [x for x in capsys.readouterr().out.splitlines() if "homing method" in x]
    assert len(lines) == 2
    assert lines[0].startswith("PASS") and "0x6098 = -1" in lines[0]
    assert lines[1].startswith("FAIL") and "0x06090030" in lines[1]


def test_two_drives_with_one_node_id_are_named(multicast):
    """Two sets of simulated drives on one bus: every node id answers twice."""
    import os
    import signal
    import subprocess
    import sys

    group, port = multicast
    bus = ["--interface", "udp_multicast", "--channel", group, "--bus-kwargs", f"port={port}"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    servers = [subprocess.Popen([sys.executable, "-m", "spfinger.cli", "sim-drives", *bus,
                                 "--seconds", "120"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    try:
        for s in servers:
            assert s.stdout.readline().strip() == "ready"
        run = subprocess.run([sys.executable, "-m", "spfinger.cli", "can-check", *bus],
                             capture_output=True, text=True, env=env, timeout=120)
    finally:
        for s in servers:
            s.send_signal(signal.SIGINT)
            s.communicate(timeout=20)
    assert run.returncode == 1
    assert "two devices with node id" in run.stdout + run.stderr

"""A hand of 16 drives on one simulated bus: one SYNC, every drive commanded each period,
the fingers following, the bus load what the budget says."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spfinger.drivers.od import BusBudget
from spfinger.hand import load_hand, sim_fingers
from spfinger.hand_run import coordinated_targets, hand_axes, run_simulated_hand
from spfinger.sim.hand import draw_hand_truth

HANDS = Path(__file__).parents[2] / "datasets" / "hand"


def _truth(hand, seed=3):
    return draw_hand_truth(sim_fingers(hand), seed)


@pytest.fixture(scope="module")
def hand():
    return load_hand(HANDS / "hand.yaml")


def test_the_coordinated_motion_moves_every_axis_inside_its_limits(hand):
    ax = hand_axes(hand)
    assert len(ax.node_ids) == 16 and ax.slices["thumb"] == slice(12, 16)
    T = coordinated_targets(hand)
    lo, hi = ax.limits[:, 0], ax.limits[:, 1]
    assert (T >= lo - 1e-12).all() and (T <= hi + 1e-12).all()
    assert (np.ptp(T, axis=0) >= 0.35 * (hi - lo)).all()       # every axis really moves
    # no step faster than the axis may go (the slowest axis sets every segment)
    speed = np.abs(np.diff(T, axis=0)) / hand.period_s
    assert (speed <= ax.speed_limits * (1 + 1e-9)).all()
    # every finger starts and ends at its zeros, all together
    np.testing.assert_allclose(T[0], T[-1])


def test_sixteen_drives_follow_one_sync_and_load_the_bus_as_budgeted(hand):
    run = run_simulated_hand(hand, _truth(hand), realtime=False)
    cycles = run.timing["cycles"]
    # one SYNC per cycle, one RPDO and one TPDO per drive and cycle: nothing else cyclic
    assert run.frames["sync"] == cycles
    assert run.frames["rpdo"] == run.frames["tpdo"] == 16 * cycles
    assert run.bus_load == pytest.approx(
        BusBudget(1_000_000, drives=16, heartbeats=False).load(0.01), rel=0.02)
    for name, f in run.fingers.items():
        # following a minimum-jerk motion; at the end the drives hold the zeros to within
        # their backlash and play
        assert f["max_mm"] < 25.0 and f["final_mm"] < 1.5, name
        assert f["rms_mm"] > 0.05, name        # the run really moved the fingers


def test_cli_run_hand_checks_the_bus_first(tmp_path, hand):
    slow = tmp_path / "slow.yaml"
    text = (HANDS / "hand.yaml").read_text().replace("bitrate: 1000000", "bitrate: 250000")
    slow.write_text(text)
    bad = subprocess.run([sys.executable, "-m", "spfinger", "run-hand", str(slow)],
                         capture_output=True, text=True)
    assert bad.returncode == 1 and "does not fit" in bad.stderr, bad.stderr
    ok = subprocess.run([sys.executable, "-m", "spfinger", "run-hand", str(HANDS / "hand.yaml"),
                         "--no-pace", "--out", str(tmp_path / "run.json")],
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr[-2000:]
    assert "16 drives on one 1000 kbit/s bus" in ok.stdout and "budgeted" in ok.stdout
    got = json.loads((tmp_path / "run.json").read_text())
    assert set(got["fingers"]) == {"index", "middle", "ring", "little", "thumb"}


def test_the_hand_runs_against_drives_in_another_process(hand, multicast):
    """``sim-drives --hand`` serves all 16 drives behind udp_multicast; the host's run sees
    each of them answer every SYNC (the short run: two seconds of the motion)."""
    group, port = multicast
    drives = subprocess.Popen(
        [sys.executable, "-m", "spfinger", "sim-drives", "--hand", str(HANDS / "hand.yaml"),
         "--channel", group, "--bus-kwargs", f"port={port}", "--seconds", "120"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert drives.stdout.readline().strip() == "ready", drives.stderr.read()
        from spfinger.hand_run import run_hand_on_bus

        T = coordinated_targets(hand)[:200]
        run = run_hand_on_bus(hand, "udp_multicast", group, {"port": port},
                              heartbeat_timeout_s=1.0, targets=T)
    finally:
        drives.terminate()
        _out, err = drives.communicate(timeout=30)
    assert run.fingers == {} and run.timing["cycles"] == 200
    # what a listening node hears of it: a lost UDP datagram is a frame missed, none is heard
    # twice; the host's frames are exactly the window's, the drives' answers may include
    # those to the start-up's last SYNC, late on a loaded machine (seen: 3213 of 16 × 200)
    for kind, per_cycle in (("sync", 1), ("rpdo", 16)):
        assert 0.95 * per_cycle * 200 <= run.frames[kind] <= per_cycle * 200, (kind, run.frames)
    assert 0.95 * 16 * 200 <= run.frames["tpdo"] <= 16 * 201, run.frames
    assert "served" in err


def test_fingers_that_exist_only_as_files_run_too():
    """The 2-DoF finger (m2, m3 on the bus, no abduction drive) and the side-hinged thumb
    (its base a fourth drive) run with no code of their own."""
    variants = load_hand(HANDS / "variants.yaml")
    ax = hand_axes(variants)
    assert ax.node_ids == (1, 2, 3, 4, 5, 6) and ax.slices["flexor"] == slice(0, 2)
    run = run_simulated_hand(variants, _truth(variants, seed=4), realtime=False, trials=2)
    assert run.frames["rpdo"] == run.frames["tpdo"] == 6 * run.timing["cycles"]
    assert run.timing["cycles"] == 2 * len(coordinated_targets(variants))
    for name, f in run.fingers.items():
        assert f["rms_mm"] > 0.05 and f["final_mm"] < 1.5, name
        # two trials of one motion end where they ended before, to within the drives'
        # play: far closer than the end error itself
        assert len(f["end_mm"]) == 2 and f["repeatability_mm"] < 0.5 * max(f["end_mm"])

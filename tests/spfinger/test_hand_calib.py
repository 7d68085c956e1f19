"""``spfinger sim-hand`` and ``calibrate-hand``: a take in, a calibrated hand out."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spfinger.hand import load_hand
from spfinger.hand_calib import read_take
from spfinger.kinematics import InputError

HANDS = Path(__file__).parents[2] / "datasets" / "hand"


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "spfinger", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True)


def test_a_simulated_session_of_description_only_fingers_calibrates(tmp_path):
    """The 2-DoF finger and the side-hinged thumb exist only as files: simulated, fitted,
    written; the written hand reproduces the held-out take through the fit's registration."""
    hand = HANDS / "variants.yaml"
    sim = _cli("sim-hand", hand, "--out", "take.csv", "--validation-out", "held.csv",
               "--truth-out", "truth.json", "--poses", "40", cwd=tmp_path)
    assert sim.returncode == 0, sim.stderr
    cal = _cli("calibrate-hand", hand, "take.csv", "--out", "cal", "--validate", "held.csv",
               cwd=tmp_path)
    assert cal.returncode == 0, cal.stderr
    assert "flexor" in cal.stdout and "held-out" in cal.stdout
    summary = json.loads((tmp_path / "cal" / "hand_calibration.json").read_text())
    R, t = np.array(summary["registration"]["R"]), np.array(summary["registration"]["t"])
    calibrated = load_hand(tmp_path / "cal" / "hand.yaml")
    held = read_take(tmp_path / "held.csv", calibrated)
    for f in calibrated.fingers:
        M, P, _ = held[f.name]
        err = np.linalg.norm(f.tip_from_motors(M) @ R.T + t - P, axis=1)
        assert np.sqrt(np.mean(err**2)) < 0.15, f.name
        assert summary["fingers"][f.name]["heldout_rms_mm"] < 0.15
        # the drawing itself is millimetres off: the fit did the work
        drawn = load_hand(hand).finger(f.name)
        err0 = np.linalg.norm(drawn.tip_from_motors(M) @ R.T + t - P, axis=1)
        assert np.sqrt(np.mean(err0**2)) > 3 * np.sqrt(np.mean(err**2))
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert set(truth["fingers"]) == {"flexor", "thumb"}


def _take(tmp_path, text):
    p = tmp_path / "take.csv"
    p.write_text(text)
    return p


HEAD = "finger,m0,m1,m2,m3,x,y,z\n"


@pytest.mark.parametrize("body, line, column, value", [
    ("flexor,,,1,2,3,4,5\npinky,,,1,2,3,4,5\n", 3, "finger", "pinky"),
    ("flexor,,,1,,3,4,5\n", 2, "m3", ""),
    ("thumb,0.1,0,1,2,3,x4,5\n", 2, "y", "x4"),
])
def test_a_bad_take_names_its_line_column_and_value(tmp_path, body, line, column, value):
    hand = load_hand(HANDS / "variants.yaml")
    with pytest.raises(InputError) as exc:
        read_take(_take(tmp_path, HEAD + body), hand)
    assert (exc.value.line, exc.value.column, exc.value.value) == (line, column, value)


def test_a_take_without_a_finger_or_a_column_is_refused(tmp_path):
    hand = load_hand(HANDS / "variants.yaml")
    with pytest.raises(InputError, match="no rows for finger thumb"):
        read_take(_take(tmp_path, HEAD + "flexor,,,1,2,3,4,5\n"), hand)
    with pytest.raises(InputError) as exc:
        read_take(_take(tmp_path, "finger,m2,m3,x,y,z\nflexor,1,2,3,4,5\n"), hand)
    assert exc.value.column == "m0"


def test_a_failed_fit_writes_nothing(tmp_path):
    """Points of one finger swapped with the other's: refused, and no output folder."""
    hand = HANDS / "variants.yaml"
    assert _cli("sim-hand", hand, "--out", "take.csv", "--poses", "20",
                cwd=tmp_path).returncode == 0
    rows = (tmp_path / "take.csv").read_text().splitlines()
    head, body = rows[0], rows[1:]
    flexor = [r for r in body if r.startswith("flexor")]
    thumb = [r for r in body if r.startswith("thumb")]
    pairs = list(zip(flexor, thumb, strict=True))
    swapped = [",".join(a.split(",")[:5] + b.split(",")[5:]) for a, b in pairs]
    swapped += [",".join(b.split(",")[:5] + a.split(",")[5:]) for a, b in pairs]
    (tmp_path / "bad.csv").write_text("\n".join([head, *swapped]) + "\n")
    bad = _cli("calibrate-hand", hand, "bad.csv", "--out", "cal", cwd=tmp_path)
    assert bad.returncode == 1 and "paired" in bad.stderr, bad.stderr
    assert "Traceback" not in bad.stderr and "error:" in bad.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "cal").exists()

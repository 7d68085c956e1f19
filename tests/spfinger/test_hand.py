"""A hand file: fingers and a thumb on one bus, their mounts, the bus schedule."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

from spfinger.drivers.od import BusBudget
from spfinger.hand import bus_plan, load_hand
from spfinger.kinematics import FingerModel, InputError, save_params
from spfinger.sim.truth import draw_truth


def _hand(tmp_path, bitrate=250_000, period=0.01, spacing=22.0, **change):
    fingers = {}
    for k, name in enumerate(("index", "middle", "ring", "little")):
        save_params(draw_truth(seed=40 + k).replace(registration=None), tmp_path / f"{name}.json")
        fingers[name] = {"mechanism": "paper_finger", "params": f"{name}.json",
                         "node_ids": [3 * k + 1, 3 * k + 2, 3 * k + 3],
                         "mount": {"xyz_mm": [spacing * (k - 1.5), 0, 0],
                                   "rpy_deg": [0, 0, 5 * k]}}
    save_params(draw_truth(seed=50).replace(registration=None), tmp_path / "thumb.json")
    fingers["thumb"] = {"mechanism": "thumb", "params": "thumb.json",
                        "node_ids": [13, 14, 15, 16],
                        "mount": {"xyz_mm": [-25, -40, -30], "rpy_deg": [0, -40, 10]}}
    d = {"schema": "spfinger.hand/1", "bus": {"bitrate": bitrate, "period_s": period},
         "fingers": fingers}
    for path, value in change.items():
        *head, last = path.split("__")
        node = d
        for h in head:
            node = node[h]
        node[last] = value
    f = tmp_path / "hand.yaml"
    f.write_text(yaml.safe_dump(d))
    return f


def test_the_bus_plan_of_sixteen_drives(tmp_path):
    hand = load_hand(_hand(tmp_path))
    assert hand.drives == 16 and len(hand.fingers) == 5
    plan = bus_plan(hand)
    want = BusBudget(250_000, drives=16).load(0.01)
    assert plan.load == pytest.approx(want) and plan.load > 1.0      # over the whole bus
    # 185 % with every drive's heartbeat each period (the paced driver's); 800 kbit/s is
    # the slowest standard rate that keeps the load under 70 %
    assert not plan.ok and plan.fits_at == 800_000
    load = {r: BusBudget(r, drives=16).load(0.01) for r in (500_000, 800_000)}
    assert load[500_000] > 0.7 >= load[800_000]
    assert "does not fit: use 800 kbit/s or a period of" in plan.text()
    assert bus_plan(load_hand(_hand(tmp_path, bitrate=1_000_000))).ok


def test_tips_in_the_palm_frame_follow_the_mounts(tmp_path):
    hand = load_hand(_hand(tmp_path))
    ring = hand.finger("ring")
    model = FingerModel(draw_truth(seed=42).replace(registration=None))
    m = np.array([0.1, -8.0, -4.0])
    yaw = math.radians(10)
    R = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0],
                  [0, 0, 1]])
    np.testing.assert_allclose(ring.tip_from_motors(m),
                               R @ model.tip_from_motors(m) + [11, 0, 0], atol=1e-9)
    tips = hand.tips_from_motors({"index": m, "thumb": np.array([0.3, *m])})
    assert set(tips) == {"index", "thumb"} and tips["thumb"].shape == (3,)


@pytest.mark.parametrize("change, key", [
    ({"fingers__middle__node_ids": [1, 5, 6]}, "fingers.middle.node_ids"),
    ({"fingers__thumb__node_ids": [13, 14, 15]}, "fingers.thumb.node_ids"),
    ({"fingers__index__node_ids": [127, 2, 3]}, "fingers.index.node_ids"),
    ({"fingers__ring__mount": {"xyz_mm": [0, 0]}}, "fingers.ring.mount.xyz_mm"),
    ({"bus__bitrate": 300_000}, "bus.bitrate"),
    ({"fingers__little__grip": 1}, "fingers.little"),
])
def test_a_bad_hand_names_its_key(tmp_path, change, key):
    with pytest.raises(InputError) as exc:
        load_hand(_hand(tmp_path, **change))
    assert exc.value.column == key


def test_swept_links_neighbours_that_abduct_into_each_other_collide(tmp_path):
    from spfinger.hand import clearances

    close = {(c.a, c.b): c for c in clearances(load_hand(_hand(tmp_path)))}
    # 22 mm apart, ±20° of abduction at ~95 mm: each sweeps ±32 mm sideways
    assert not close[("index", "middle")].clear
    far = {(c.a, c.b): c for c in clearances(load_hand(_hand(tmp_path, spacing=120.0)))}
    assert far[("index", "middle")].clear and far[("index", "middle")].distance_mm > 18
    # the distance is the swept points' own: recomputed by brute force for one pair
    hand = load_hand(_hand(tmp_path, spacing=120.0))
    a, b = hand.finger("index").swept_links(3), hand.finger("middle").swept_links(3)
    brute = np.min(np.linalg.norm(a[:, None, :] - b[None, ::7, :], axis=2))
    coarse = {(c.a, c.b): c for c in clearances(hand, grid=3)}[("index", "middle")]
    assert coarse.distance_mm <= brute + 1e-9


def test_cli_hand_check(tmp_path):
    ok = subprocess.run([sys.executable, "-m", "spfinger", "hand-check",
                         str(_hand(tmp_path, bitrate=1_000_000, spacing=120.0,
                                   fingers__thumb__mount={"xyz_mm": [0, 300, 0]}))],
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert "5 fingers, 16 drives" in ok.stdout and "fits" in ok.stdout
    assert "index–middle: swept links come within" in ok.stdout
    bad = subprocess.run([sys.executable, "-m", "spfinger", "hand-check",
                          str(_hand(tmp_path, spacing=120.0))], capture_output=True, text=True)
    assert bad.returncode == 1 and "does not fit: use 800 kbit/s" in bad.stderr
    hit = subprocess.run([sys.executable, "-m", "spfinger", "hand-check",
                          str(_hand(tmp_path, bitrate=1_000_000))], capture_output=True,
                         text=True)
    assert hit.returncode == 1 and "can collide" in hit.stderr

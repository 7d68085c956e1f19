"""`spfinger track` with no frame options: the rest and the moving frames found on the
video itself, the tracked point fixed on the prism through its turns, and videos it
cannot measure refused rather than scored. The videos are the simulator's renderings; the
tracker never sees their truth (the sidecar of `simulate` holds the true frames)."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from spfinger.calib.tracking import despiked, track_video
from spfinger.cli import main
from spfinger.sim.video import render_prism_video

pytest.importorskip("cv2")


def _score(path) -> dict:
    out = path.with_name(path.stem + "_m.json")
    assert main(["score", str(path), "--out", str(out)]) == 0
    return json.loads(out.read_text())


@pytest.mark.parametrize("path,planner,dwell", [("square", "follow", "0"),
                                                ("circle", "paper", "1"),
                                                ("step", "follow", "0.3"),
                                                ("square", "paper", "2")])
def test_unattended_frames_score_as_the_true_frames(tmp_path, path, planner, dwell):
    sim = tmp_path / "sim.csv"
    video = tmp_path / "v.avi"
    assert main(["simulate", "--kind", "trajectory", "--path", path, "--plane", "flexion",
                 "--planner", planner, "--dwell", dwell, "--video", str(video),
                 "--out", str(sim)]) == 0
    truth = json.loads(sim.with_suffix(".json").read_text())
    auto, given = tmp_path / "auto.csv", tmp_path / "given.csv"
    assert main(["track", str(video), "--plane", "flexion", "--path", path,
                 "--out", str(auto)]) == 0
    rest = ",".join(str(r) for r in truth["rest_frames"])
    assert main(["track", str(video), "--plane", "flexion", "--path", path, "--rest-frames",
                 rest, "--moving-frames", str(truth["moving_frames"]),
                 "--out", str(given)]) == 0
    found = json.loads(auto.with_suffix(".json").read_text())
    assert abs(found["rest_frames"][0] - truth["rest_frames"][0]) <= 2
    assert abs(found["moving_frames"] - truth["moving_frames"]) <= 2
    assert found["jumps"] == 0
    a, b = _score(auto), _score(given)
    for key in ("traj_max_mm", "path_max_mm", "start_end_mm"):
        if a[key] is not None:
            assert abs(a[key] - b[key]) <= 0.02, (key, a[key], b[key])


def _square_run(n_rest: int, turn_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of a 200 px square run at 3 px a frame with ``n_rest`` frames at rest at
    each end, the prism turning smoothly over ±``turn_deg``."""
    corners = np.array([[100, 300], [300, 300], [300, 100], [100, 100], [100, 300]], float)
    pts = [corners[0]]
    for a, b in itertools.pairwise(corners):
        k = int(np.linalg.norm(b - a) / 3)
        pts += list(a + (b - a) * (np.arange(1, k + 1) / k)[:, None])
    move = np.array(pts)
    px = np.vstack([np.repeat(move[:1], n_rest, 0), move, np.repeat(move[-1:], n_rest, 0)])
    s = np.linspace(0, 1, len(px))
    angles = np.radians(turn_deg) * np.sin(2 * math.pi * s)
    return px, angles


def test_the_left_edge_is_followed_through_turns_past_45_degrees(tmp_path):
    px, angles = _square_run(10, 60.0)
    r = render_prism_video(tmp_path / "turn.avi", px, angles, side_px=30.0,
                           point="left_edge", noise=2.0, seed=3)
    tr = despiked(track_video(tmp_path / "turn.avi", point="left_edge"))
    assert tr.jumps == 0 and not tr.lost.any()
    err = np.hypot(tr.u - r.truth_px[:, 0], tr.v - r.truth_px[:, 1])
    # (the leftmost edge of each frame would be 21 px off past ±45°)
    assert err.max() < 1.0 and np.sqrt(np.mean(err**2)) < 0.3


def test_a_truncated_video_is_refused(tmp_path, capsys):
    px, angles = _square_run(10, 10.0)
    render_prism_video(tmp_path / "full.avi", px, angles, side_px=30.0, point="left_edge",
                       seed=1)
    data = (tmp_path / "full.avi").read_bytes()
    (tmp_path / "cut.avi").write_bytes(data[: len(data) * 6 // 10])
    out = tmp_path / "t.csv"
    assert main(["track", str(tmp_path / "cut.avi"), "--plane", "flexion",
                 "--out", str(out)]) == 1
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "truncated" in line and f"of the {len(px)} frames" in line
    assert not out.exists()


def test_a_lossy_reencode_never_reports_a_zero_sigma(tmp_path):
    import cv2

    px, angles = _square_run(15, 10.0)
    render_prism_video(tmp_path / "v.avi", px, angles, side_px=30.0, point="left_edge",
                       noise=1.0, seed=2)
    cap = cv2.VideoCapture(str(tmp_path / "v.avi"))
    w = None
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        if w is None:
            h, wd = frame.shape[:2]
            w = cv2.VideoWriter(str(tmp_path / "v.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30,
                                (wd, h))
        w.write(frame)
    w.release()
    out = tmp_path / "t.csv"
    assert main(["track", str(tmp_path / "v.mp4"), "--plane", "flexion", "--out",
                 str(out)]) == 0
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["pixel_sigma"] >= 0.02


def test_a_dark_link_touching_the_prism_is_not_measured_as_the_prism(tmp_path):
    """A dark bar (the end of a finger link) touching the prism's face on some frames, small
    enough that the blob's area stays within the area check: those frames are lost (the
    blob is no square), never measured with the bar pulling the centre off."""
    import cv2

    px, angles = _square_run(10, 5.0)
    render_prism_video(tmp_path / "v.avi", px, angles, side_px=30.0, point="centroid",
                       noise=2.0, seed=5)
    cap = cv2.VideoCapture(str(tmp_path / "v.avi"))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    writer = None
    touched = range(40, 60)
    for i, f in enumerate(frames):
        if i in touched:
            # the bar starts at the prism's right side and runs 20 px on (+18 % area)
            c = (px[i] - px.min(axis=0) + 2 * 30 + 10).astype(int)
            cv2.rectangle(f, (c[0] + 14, c[1] - 4), (c[0] + 34, c[1] + 4), (30, 30, 30), -1)
        if writer is None:
            h, w = f.shape[:2]
            writer = cv2.VideoWriter(str(tmp_path / "bar.avi"), cv2.VideoWriter_fourcc(*"FFV1"),
                                     30, (w, h))
        writer.write(f)
    writer.release()
    tr = despiked(track_video(tmp_path / "bar.avi", point="centroid"))
    seen = ~tr.lost
    truth = px - px.min(axis=0) + 2 * 30 + 10
    err = np.hypot(tr.u[seen] - truth[seen, 0], tr.v[seen] - truth[seen, 1])
    assert err.max() < 1.0
    assert tr.lost[list(touched)].mean() > 0.9


def test_frames_the_container_skipped_keep_their_place_on_the_time_base():
    from spfinger.calib.tracking import _frame_numbers

    fps = 30.0
    kept = np.array([0, 1, 2, 5, 6, 7, 9])                  # 3, 4 and 8 dropped
    np.testing.assert_array_equal(_frame_numbers(kept / fps, fps), kept)
    # a container without usable times: the decoding order
    np.testing.assert_array_equal(_frame_numbers(np.zeros(5), fps), np.arange(5))
    jitter = np.arange(6) / fps + np.array([0, 0.3, 0, 0, 0, 0]) / fps
    np.testing.assert_array_equal(_frame_numbers(jitter, fps), np.arange(6))


def test_a_finger_still_settling_when_the_rest_begins_is_not_taken_for_the_start(tmp_path):
    """The simulated abduction drive creeps ~2.5 px in the first frames of its dwell as it
    settles from the approach: the rest is the still frames after the creep, and the
    motion's first frame is the last of them (the old search took the creep's second
    frame for the path's start and `score` reported 4 mm for a 0.4 mm run)."""
    from spfinger.calib.tracking import rest_frames

    px, angles = _square_run(12, 5.0)
    creep = px[0] + np.array([[2.5, 0.4], [1.4, 0.2], [0.8, 0.1], [0.3, 0.0]])
    px = np.vstack([creep, px])
    angles = np.concatenate([np.full(4, angles[0]), angles])
    render_prism_video(tmp_path / "v.avi", px, angles, side_px=30.0, point="centroid",
                       noise=2.0, seed=4)
    tr = despiked(track_video(tmp_path / "v.avi", point="centroid"))
    r0, r1 = rest_frames(tr, step_px=3.0)
    # (the path's first and last points are where it rests: 12 + 1 frames at each end)
    assert (r0, r1) == (4 + 12, 12)

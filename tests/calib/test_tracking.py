"""The video tracker on rendered videos of the prism (the rendered truth never reaches the
tracker), and `simulate --video` → `track` → `score` against the simulator's own track."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spfinger.calib.tracking import track_video
from spfinger.cli import main
from spfinger.kinematics import InputError
from spfinger.sim.measure import Camera
from spfinger.sim.truth import default_truth
from spfinger.sim.video import render_prism_video

pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A prism wandering and turning, with three frames hidden, in both tracked points."""
    d = tmp_path_factory.mktemp("video")
    t = np.arange(120) / 30.0
    px = np.stack([300 + 90 * np.cos(0.9 * t), 240 + 70 * np.sin(1.7 * t)], axis=1)
    angles = 0.5 * np.sin(0.8 * t)
    lost = np.zeros(len(t), dtype=bool)
    lost[[30, 31, 77]] = True
    out = {}
    for point in ("centroid", "left_edge"):
        r = render_prism_video(d / f"{point}.avi", px, angles, side_px=30.73, point=point,
                               lost=lost, blur_px=2.5, noise=3.0, seed=4)
        out[point] = (d / f"{point}.avi", r)
    return out


@pytest.mark.parametrize("point", ["centroid", "left_edge"])
def test_the_tracked_point_is_sub_pixel(rendered, point):
    path, r = rendered[point]
    tr = track_video(path, point=point)
    np.testing.assert_array_equal(tr.lost, r.lost)          # the hidden frames, exactly
    ok = ~tr.lost
    err = np.hypot(tr.u[ok] - r.truth_px[ok, 0], tr.v[ok] - r.truth_px[ok, 1])
    assert np.sqrt(np.mean(err**2)) <= 0.3
    k, sk = tr.px_per_mm(3.0)
    assert abs(k * 3.0 / r.side_px - 1) <= 0.005             # the ratio within 0.5 %
    assert 0 < sk < 0.01 * k


def test_a_seed_off_the_prism_and_a_file_that_is_no_video_fail_with_one_line(rendered,
                                                                           tmp_path):
    path, _ = rendered["centroid"]
    with pytest.raises(InputError, match="lost on") as exc:
        track_video(path, seed_px=(5.0, 5.0), window_px=40)
    assert "\n" not in str(exc.value)
    (tmp_path / "x.avi").write_bytes(b"not a video" * 100)
    with pytest.raises(InputError, match=r"not a video OpenCV can read|no frames"):
        track_video(tmp_path / "x.avi")


@pytest.mark.parametrize("plane,path", [("flexion", "step"), ("abduction", "square")])
def test_scores_of_a_tracked_video_match_the_simulators_own_track(tmp_path, plane, path):
    sim = tmp_path / "sim.csv"
    assert main(["simulate", "--kind", "trajectory", "--path", path, "--plane", plane,
                 "--noise-px", "0.01", "--video", str(tmp_path / "v.avi"),
                 "--out", str(sim)]) == 0
    meta = json.loads(sim.with_suffix(".json").read_text())
    # the simulator's own track scored with the camera's true ratio (its sidecar's ratio
    # is the simulated manual measurement, a few % off), the tracked one with the ratio
    # the tracker measured on the prism
    meta["px_per_mm"] = Camera.of(default_truth(), plane).px_per_mm
    meta["px_per_mm_sigma"] = 1e-3
    sim.with_suffix(".json").write_text(json.dumps(meta))
    # the rest and the moving frames as the run's log tells them (on a real run: from
    # run-path's logs); the tracker's own guesses are for when nothing else is known
    rest = ",".join(str(r) for r in meta["rest_frames"])
    assert main(["track", str(tmp_path / "v.avi"), "--plane", plane, "--path", path,
                 "--rest-frames", rest, "--moving-frames", str(meta["moving_frames"]),
                 "--out", str(tmp_path / "trk.csv")]) == 0
    scores = {}
    for name in ("sim", "trk"):
        assert main(["score", str(tmp_path / f"{name}.csv"), "--out",
                     str(tmp_path / f"{name}_m.json")]) == 0
        scores[name] = json.loads((tmp_path / f"{name}_m.json").read_text())
    for key in ("traj_max_mm", "path_max_mm", "start_end_mm"):
        a, b = scores["sim"][key], scores["trk"][key]
        assert (a is None) == (b is None)
        if a is not None:
            assert abs(a - b) <= 0.02, (key, a, b)


def test_a_video_of_a_collect_run_becomes_a_planar_dataset(tmp_path):
    """collect (the simulated finger) → its video → track (no path) → import → a planar
    calibration set whose pixels are the camera's true pixels of the poses."""
    from spfinger.calib.datasets import load_dataset
    from spfinger.calib.recordings import read_motor_log
    from spfinger.collect import CollectOptions, collect
    from spfinger.sim.collect import plane_poses
    from spfinger.sim.finger import SimulatedFinger
    from spfinger.sim.video import film_tips

    truth = default_truth()
    finger = SimulatedFinger(truth, seed=4)
    poses = plane_poses(truth.limits, 6, "flexion", np.random.default_rng(5))
    collect(finger, poses, tmp_path / "log.csv", limits=truth.limits,
            options=CollectOptions(window_s=0.4, dwell_s=0.3))
    cam = Camera.of(truth, "flexion")
    cam.px_per_mm = 4.0                       # a wide view keeps the test's video small
    start = 0.2                               # the camera started after the finger
    ts = start + np.arange(int((finger.t - start) * cam.fps)) / cam.fps
    r = film_tips(tmp_path / "run.avi", truth, cam, finger.tips_at(ts), seed=1)
    assert main(["track", str(tmp_path / "run.avi"), "--plane", "flexion", "--out",
                 str(tmp_path / "run.csv")]) == 0
    assert main(["import", str(tmp_path / "run.csv"), "--from", "track", "--motor-log",
                 str(tmp_path / "log.csv"), "--out", str(tmp_path / "static.csv")]) == 0
    ds = load_dataset(tmp_path / "static.csv")
    assert ds.kind == "planar" and len(ds) == 6
    assert abs(ds.meta["px_per_mm"] / 4.0 - 1) < 0.01
    log = read_motor_log(tmp_path / "log.csv")
    true = np.array([cam.project(finger.tips_at(np.linspace(a, b, 12))).mean(axis=0)
                     for a, b in zip(log.t_start, log.t_end, strict=True)]) - r.origin_px
    assert np.max(np.hypot(*(ds.points - true).T)) < 0.3


def test_a_lens_model_from_a_checkerboard_video_undoes_the_distortion(tmp_path):
    from spfinger.calib.lens import lens_from_checkerboard_video, load_lens
    from spfinger.sim.video import render_checkerboard_video

    t = np.arange(90) / 30.0
    px = np.stack([300 + 200 * np.cos(0.9 * t), 240 + 150 * np.sin(1.7 * t)], axis=1)
    r = render_prism_video(tmp_path / "p.avi", px, 0.4 * np.sin(t), side_px=30.7,
                           lens_k1=-0.2, blur_px=2.0, seed=2)
    render_checkerboard_video(tmp_path / "cb.avi", r.lens, r.size, views=25, seed=3)
    assert main(["lens", str(tmp_path / "cb.avi"), "--pattern", "8x6", "--square-mm", "10",
                 "--out", str(tmp_path / "lens.json")]) == 0
    lens = load_lens(tmp_path / "lens.json")
    assert lens.rms_px < 0.3 and lens.views >= 20
    tr = track_video(tmp_path / "p.avi")
    seen = np.column_stack([tr.u, tr.v])
    raw = np.sqrt(np.mean(np.sum((seen - r.truth_px) ** 2, axis=1)))
    fixed = np.sqrt(np.mean(np.sum((lens.undistort_px(seen) - r.truth_px) ** 2, axis=1)))
    assert raw > 2.0                      # the lens bends the track by pixels
    assert fixed <= 0.3                   # the model takes it back to sub-pixel
    side = np.median(tr.side_px * lens.local_scale(seen))
    assert abs(side / r.side_px - 1) < 0.005
    with pytest.raises(InputError, match="board was found on 0 frames"):
        lens_from_checkerboard_video(tmp_path / "p.avi", (8, 6), 10.0)

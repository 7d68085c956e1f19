"""Device recordings: the parsers on files in the formats' own layouts (C3D written by the
c3d library), the clock alignment on a run the code under test never saw the clock of, and
the pairing into a dataset that calibrates like perfectly paired data."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from spfinger.calib.datasets import Dataset
from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.calib.recordings import (
    Recording,
    align,
    align_by_motion,
    pair,
    read_motor_log,
    read_motor_trace,
    read_recording,
)
from spfinger.collect import CollectOptions, collect
from spfinger.kinematics import InputError, nominal_params
from spfinger.sim.collect import random_poses
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.mocap import (
    MocapRecording,
    record_mocap,
    write_c3d,
    write_generic_csv,
    write_motive_csv,
)
from spfinger.sim.truth import draw_truth
from tests.calib.helpers import heldout_rms

TRUTH = draw_truth(seed=404)       # not the default truth: nothing here was tuned on it
OFFSET, DRIFT_PPM, RATE = 1.7, 100.0, 120.0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A collect run of 40 poses on the simulated finger and a tracker's recording of it
    with its own clock (1.7 s ahead, 100 ppm fast)."""
    d = tmp_path_factory.mktemp("run")
    finger = SimulatedFinger(TRUTH, seed=5)
    poses = random_poses(TRUTH.limits, 40, np.random.default_rng(8))
    collect(finger, poses, d / "log.csv", limits=TRUTH.limits)
    rec = record_mocap(finger, rate=RATE, sigma_mm=0.1, offset_s=OFFSET,
                       drift_ppm=DRIFT_PPM, seed=2, occlusion=0.02)
    return d, as_recording(rec), rec, read_motor_log(d / "log.csv")


def as_recording(rec: MocapRecording) -> Recording:
    """The simulated tracker's samples as a recording read from a file would give them."""
    return Recording(rec.t, rec.points, "simulated tracker", rec.rate)


def test_the_three_formats_read_back_the_same_samples(run, tmp_path):
    _, _, rec, _ = run
    write_generic_csv(tmp_path / "g.csv", rec)
    write_motive_csv(tmp_path / "m.csv", rec, units="Meters")
    write_motive_csv(tmp_path / "rb.csv", rec, rigid_body=True)
    write_c3d(tmp_path / "c.c3d", rec)
    g = read_recording(tmp_path / "g.csv", "generic")
    np.testing.assert_allclose(g.t, rec.t, atol=1e-6)
    np.testing.assert_allclose(g.points, rec.points, atol=1e-6, equal_nan=True)
    for name, fmt, atol in (("m.csv", "motive", 1e-3), ("rb.csv", "motive", 1e-6),
                            ("c.c3d", "c3d", 1e-4)):
        r = read_recording(tmp_path / name, fmt)
        # Motive's time and C3D's frames count from the first frame: the clock differs
        np.testing.assert_allclose(np.diff(r.t), np.diff(rec.t), atol=1e-6)
        np.testing.assert_allclose(r.points, rec.points, atol=atol, equal_nan=True)
    assert np.isnan(g.points[:, 0]).sum() == np.isnan(rec.points[:, 0]).sum() > 0


def test_malformed_files_are_refused_with_one_line(tmp_path):
    (tmp_path / "bad.csv").write_text("t,x,y,z\n0.0,1,2,3\n0.1,1,abc,3\n")
    with pytest.raises(InputError, match=r"bad.csv, line 3, column 'y': not a number"):
        read_recording(tmp_path / "bad.csv", "generic")
    (tmp_path / "back.csv").write_text("t,x,y,z\n0.0,1,2,3\n0.0,1,2,3\n")
    with pytest.raises(InputError, match="time does not increase at sample 1"):
        read_recording(tmp_path / "back.csv", "generic")
    (tmp_path / "nox.csv").write_text("time,y,z\n0,1,2\n")
    with pytest.raises(InputError, match="column 'x': missing column"):
        read_recording(tmp_path / "nox.csv", "generic")
    (tmp_path / "plain.csv").write_text("t,x,y,z\n0,1,2,3\n")
    with pytest.raises(InputError, match="not a Motive CSV export"):
        read_recording(tmp_path / "plain.csv", "motive")
    (tmp_path / "junk.c3d").write_bytes(b"\x00\x01not a c3d file" * 10)
    with pytest.raises(InputError, match="not a readable C3D file"):
        read_recording(tmp_path / "junk.c3d", "c3d")
    for err in (lambda: read_recording(tmp_path / "none.csv", "generic"),
                lambda: read_recording(tmp_path / "bad.csv", "trc")):
        with pytest.raises(InputError) as exc:
            err()
        assert "\n" not in str(exc.value)


def test_a_motive_export_with_two_markers_needs_one_named(run, tmp_path):
    _, _, rec, _ = run
    write_motive_csv(tmp_path / "a.csv", rec, marker="tip")
    lines = (tmp_path / "a.csv").read_text().splitlines()
    # a second marker beside the first, as Motive lays out several (same header rows)
    two = lines[:2] + [ln + "," + ",".join(ln.split(",")[-3:]) for ln in lines[2:4]]
    two += [lines[4] + ",2,2,2", lines[5] + ",Position,Position,Position",
            lines[6] + ",X,Y,Z"]
    two += [ln + ",1,1,1" for ln in lines[7:]]
    (tmp_path / "two.csv").write_text("\n".join(two).replace(
        ",Name,tip,tip,tip,tip,tip,tip", ",Name,tip,tip,tip,base,base,base") + "\n")
    with pytest.raises(InputError, match="several markers/rigid bodies"):
        read_recording(tmp_path / "two.csv", "motive")
    base = read_recording(tmp_path / "two.csv", "motive", marker="base")
    assert np.all(base.points == 1.0)
    tip = read_recording(tmp_path / "two.csv", "motive", marker="tip")
    np.testing.assert_allclose(tip.points, rec.points, atol=1e-6, equal_nan=True)


def test_the_clock_is_found_from_the_rests(run):
    _, rec, _, log = run
    a = align(rec, log)
    frame = 1.0 / RATE
    # at the run's middle (where the line is pinned down best) the device time of a log
    # instant is found to within one frame
    t_mid = a.t_mid
    true_mid = OFFSET + (1 + DRIFT_PPM * 1e-6) * t_mid
    assert abs(a.to_device(t_mid) - true_mid) < frame
    assert abs(a.offset - OFFSET) < 2 * frame
    assert abs(a.drift_ppm - DRIFT_PPM) < 60           # a clock assumed not to drift fails
    assert a.poses >= 35


def test_the_clock_from_the_motion_is_sub_frame(run):
    d, rec, _, log = run
    from spfinger.collect import trace_path
    from spfinger.kinematics import FingerModel

    trace = read_motor_trace(trace_path(d / "log.csv"))
    # the controller's model, not the truth: speed shapes differ by the geometry errors
    tips = FingerModel(nominal_params()).tip_from_motors(trace.motors)
    a = align_by_motion(rec, trace, log, tips)
    true = OFFSET + (1 + DRIFT_PPM * 1e-6) * a.t_mid
    assert abs(a.to_device(a.t_mid) - true) < 0.25 / RATE      # a quarter of a frame
    assert abs(a.offset - OFFSET) < 0.5 / RATE
    assert abs(a.drift_ppm - DRIFT_PPM) < 20


def _calibrated_heldout(ds: Dataset) -> float:
    return heldout_rms(calibrate([ds], nominal_params(), CalibrationOptions(folds=0)), TRUTH)


def _dataset(p, name: str) -> Dataset:
    return Dataset("3d", p.motors, p.points, None, {}, name,
                   {"pose": p.pose, "approach": p.approach}, "")


def test_paired_data_calibrate_like_perfectly_paired_data(run):
    _, rec, _, log = run
    found = pair(rec, log)
    truth_clock = dataclasses.replace(found.alignment, offset=OFFSET,
                                      scale=1 + DRIFT_PPM * 1e-6)
    perfect = pair(rec, log, truth_clock)
    assert len(found.points) == len(perfect.points) >= 38
    h_found = _calibrated_heldout(_dataset(found, "found clock"))
    h_perfect = _calibrated_heldout(_dataset(perfect, "true clock"))
    assert h_found <= 1.05 * h_perfect, (h_found, h_perfect)


def test_a_take_with_a_per_pose_error_calibrates_with_its_window_sigma(tmp_path):
    """The window σ (the spread of the samples at rest / √samples) is what `import`
    writes; a tracker's error between poses (the marker's view) is not in it. Stated as it
    is, it is a floor: the fit puts the between-pose σ on top instead of refusing ("14.7×
    the stated σ: wrong units?") and calibrates as the exact pairing without a σ column."""
    finger = SimulatedFinger(TRUTH, seed=5)
    collect(finger, random_poses(TRUTH.limits, 40, np.random.default_rng(8)),
            tmp_path / "log.csv", limits=TRUTH.limits)
    log = read_motor_log(tmp_path / "log.csv")
    take = record_mocap(finger, rate=RATE, sigma_mm=0.05, pose_error_mm=0.1,
                        offset_s=OFFSET, drift_ppm=DRIFT_PPM, seed=3)
    rec = as_recording(take)
    found = pair(rec, log)
    exact = pair(rec, log, dataclasses.replace(found.alignment, offset=OFFSET,
                                               scale=1 + DRIFT_PPM * 1e-6))
    assert float(np.median(found.sigma)) < 0.03          # the window's spread only
    stated = dataclasses.replace(_dataset(found, "take"), sigma=found.sigma)
    res = calibrate([stated], nominal_params(), CalibrationOptions(folds=0))
    info = res.summary["noise"]["datasets"][0]
    assert info["sigma_pose"][0] == pytest.approx(0.1, rel=0.3)
    assert heldout_rms(res, TRUTH) <= 1.2 * _calibrated_heldout(_dataset(exact, "exact"))


def test_a_point_that_moves_during_its_window_is_left_out(run):
    _, rec, _, log = run
    a = align(rec, log)
    t0, t1 = a.to_device(log.t_start[7]), a.to_device(log.t_end[7])
    pts = rec.points.copy()
    inside = (rec.t >= t0) & (rec.t <= t1)
    pts[inside] += np.linspace(0, 0.5, inside.sum())[:, None] * np.array([1.0, 0, 0])
    moved = pair(dataclasses.replace(rec, points=pts), log, a)
    assert len(moved.points) == len(pair(rec, log, a).points) - 1
    assert any("pose 7" in r and "moved" in r for r in moved.rejected)


def test_pose_ids_pair_without_a_clock(run, tmp_path):
    _, rec, _, log = run
    a = align(rec, log)
    pose = np.full(len(rec.t), -1.0)
    for p, s, e in zip(log.pose, log.t_start, log.t_end, strict=True):
        pose[(rec.t >= a.to_device(s)) & (rec.t <= a.to_device(e))] = p
    lines = ["t,x,y,z,pose"] + [f"{t},{x},{y},{z},{int(q)}"
                                for t, (x, y, z), q in zip(rec.t, np.nan_to_num(rec.points),
                                                           pose, strict=True)]
    (tmp_path / "ids.csv").write_text("\n".join(lines) + "\n")
    ids = pair(read_recording(tmp_path / "ids.csv", "generic"), log)
    assert ids.alignment is None and len(ids.points) == len(log.pose)


def test_collect_resumes_after_an_interruption_and_stops_the_motors(tmp_path):
    finger = SimulatedFinger(TRUTH, seed=1)
    stopped = []
    original = finger.stop
    finger.stop = lambda: (stopped.append(True), original())  # type: ignore[method-assign]
    poses = random_poses(TRUTH.limits, 6, np.random.default_rng(0))

    def interrupt(pose: int, repeat: int, approach: int) -> None:
        if pose == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect(finger, poses, tmp_path / "log.csv", trigger=interrupt)
    assert stopped
    assert len(read_motor_log(tmp_path / "log.csv").pose) == 3
    # a new session: the drives re-enabled (a fresh finger)
    rows = collect(SimulatedFinger(TRUTH, seed=2), poses, tmp_path / "log.csv", resume=True,
                   options=CollectOptions(approach="below"))
    log = read_motor_log(tmp_path / "log.csv")
    assert list(log.pose) == [0, 1, 2, 3, 4, 5] and len(rows) == 6
    np.testing.assert_allclose(log.motors, poses, atol=3e-3)


def test_a_recording_of_another_run_is_refused(run):
    _, rec, _, log = run
    with pytest.raises(InputError, match="rests of the 40 in the log found"):
        align(dataclasses.replace(rec, points=np.ones_like(rec.points)), log)


def _write_dlc(path, frames, px, likelihood, part="fingertip"):
    """A DeepLabCut CSV as DeepLabCut writes one (single animal): scorer, bodyparts and
    coords header rows, then the frame index and x, y, likelihood per body part."""
    scorer = "DLC_resnet50_fingerDec15shuffle1_100000"
    lines = [",".join(["scorer"] + [scorer] * 3), ",".join(["bodyparts"] + [part] * 3),
             ",".join(["coords", "x", "y", "likelihood"])]
    lines += [f"{f},{u:.3f},{v:.3f},{p:.4f}" for f, (u, v), p in
              zip(frames, px, likelihood, strict=True)]
    path.write_text("\n".join(lines) + "\n")


def test_a_deeplabcut_track_pairs_into_a_planar_dataset(tmp_path):
    from spfinger.calib.datasets import load_dataset
    from spfinger.cli import main
    from spfinger.collect import trace_path
    from spfinger.sim.collect import plane_poses
    from spfinger.sim.measure import Camera

    rng = np.random.default_rng(21)
    finger = SimulatedFinger(TRUTH, seed=9)
    poses = plane_poses(TRUTH.limits, 25, "flexion", rng)
    collect(finger, poses, tmp_path / "log.csv", limits=TRUTH.limits)
    cam = Camera.of(TRUTH, "flexion", pixel_sigma=2.0)
    start = 0.37                               # the video started a little after the run
    frames = np.arange(int((finger.t - start) * 30))
    px = cam.measure(finger.tips_at(start + frames / 30), rng)
    like = np.where(rng.random(len(frames)) < 0.05, 0.3, 0.99)   # 5 % unsure frames
    _write_dlc(tmp_path / "dlc.csv", frames, px, like)
    rec = read_recording(tmp_path / "dlc.csv", "dlc", fps=30.0)
    assert np.isnan(rec.points[like < 0.9]).all()
    log = read_motor_log(tmp_path / "log.csv")
    from spfinger.kinematics import FingerModel

    trace = read_motor_trace(trace_path(tmp_path / "log.csv"))
    a = align_by_motion(rec, trace, log, FingerModel(nominal_params()).tip_from_motors(
        trace.motors))
    assert abs(a.offset + start) < 0.5 / 30             # the video's start, to half a frame
    p = pair(rec, log, a)
    assert len(p.points) == 25, p.rejected
    # against the camera's true pixels of the poses (the mean over each window)
    true = np.array([cam.project(finger.tips_at(np.linspace(s, e, 20))).mean(axis=0)
                     for s, e in zip(log.t_start, log.t_end, strict=True)])
    # each row a mean of its window's samples: 2 px per axis per frame leaves 2σ²/n on
    # the squared error of a row; this one draw (1.2× that here) is allowed 1.5×
    rms = np.sqrt(np.mean(np.sum((p.points - true) ** 2, axis=1)))
    expected = np.sqrt(np.mean(2 * 2.0**2 / p.samples))
    assert rms < 1.5 * expected, (rms, expected)
    out = tmp_path / "planar.csv"
    assert main(["import", str(tmp_path / "dlc.csv"), "--from", "dlc", "--fps", "30",
                 "--plane", "flexion", "--px-per-mm", f"{cam.px_per_mm:.4f}",
                 "--px-per-mm-sigma", "0.05", "--motor-log", str(tmp_path / "log.csv"),
                 "--out", str(out)]) == 0
    ds = load_dataset(out)
    assert ds.kind == "planar" and len(ds) == 25 and ds.meta["plane"] == "flexion"
    assert main(["import", str(tmp_path / "dlc.csv"), "--from", "dlc", "--motor-log",
                 str(tmp_path / "log.csv"), "--out", str(tmp_path / "x.csv")]) == 1


def test_a_resumed_collect_is_imported_take_by_take(tmp_path, capsys):
    """Each collect run is a take of its own (a tracker records each on its own clock):
    the log says which rows came from which, each take has its own trace, and import pairs
    a recording with its take only."""
    from spfinger.cli import main
    from spfinger.collect import trace_path
    from spfinger.sim.mocap import record_mocap, write_generic_csv

    poses = random_poses(TRUTH.limits, 10, np.random.default_rng(3))
    log = tmp_path / "log.csv"

    def interrupt(pose: int, repeat: int, approach: int) -> None:
        if pose == 5:
            raise KeyboardInterrupt

    first = SimulatedFinger(TRUTH, seed=1)
    with pytest.raises(KeyboardInterrupt):
        collect(first, poses, log, trigger=interrupt)
    second = SimulatedFinger(TRUTH, seed=2)
    collect(second, poses, log, resume=True)
    motor_log = read_motor_log(log)
    assert list(motor_log.take) == [0] * 5 + [1] * 5 and motor_log.takes() == [0, 1]
    assert os.path.exists(trace_path(log)) and os.path.exists(trace_path(log, 1))
    for k, finger in enumerate((first, second)):
        write_generic_csv(tmp_path / f"take{k}.csv",
                          record_mocap(finger, offset_s=3.0 + k, seed=k))
    out = tmp_path / "d.csv"
    assert main(["import", str(tmp_path / "take0.csv"), "--from", "generic", "--motor-log",
                 str(log), "--out", str(out)]) == 1
    assert "holds 2 takes" in capsys.readouterr().err and not out.exists()
    poses_seen = []
    for k in (0, 1):
        out = tmp_path / f"d{k}.csv"
        assert main(["import", str(tmp_path / f"take{k}.csv"), "--from", "generic",
                     "--motor-log", str(log), "--take", str(k), "--out", str(out)]) == 0
        rows = np.genfromtxt(out, delimiter=",", names=True)
        poses_seen += list(rows["pose"].astype(int))
    assert sorted(poses_seen) == list(range(10))

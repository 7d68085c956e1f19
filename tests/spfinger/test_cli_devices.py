"""`spfinger collect` and `spfinger import`: collect on simulated CAN, import the simulated
tracker's Motive export, calibrate, and compare with the direct `simulate --kind 3d` route
on the same poses."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spfinger.calib.datasets import load_dataset
from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.cli import main
from spfinger.kinematics import nominal_params
from spfinger.sim.truth import default_truth
from tests.calib.helpers import heldout_rms


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    d = tmp_path_factory.mktemp("collect")
    rng = np.random.default_rng(11)
    lim = nominal_params().limits
    span = lim[:, 1] - lim[:, 0]
    poses = lim[:, 0] + 0.05 * span + rng.random((40, 3)) * 0.9 * span
    lines = ["m1,m2,m3"] + [",".join(f"{v:.6f}" for v in p) for p in poses]
    (d / "poses.csv").write_text("\n".join(lines) + "\n")
    assert main(["collect", "--poses", str(d / "poses.csv"), "--backend", "can",
                 "--sim-device", f"motive:{d / 'take.csv'}", "--sim-device-offset", "1.7",
                 "--sim-device-drift-ppm", "100", "--out", str(d / "log.csv")]) == 0
    assert main(["import", str(d / "take.csv"), "--from", "motive", "--motor-log",
                 str(d / "log.csv"), "--out", str(d / "data.csv")]) == 0
    return d


def test_collect_then_import_write_a_dataset_with_its_clock(collected, capsys):
    data = load_dataset(collected / "data.csv")
    assert len(data) == 40 and data.sigma is not None
    meta = json.loads((collected / "data.json").read_text())
    # Motive's time counts from its first exported frame, the first frame at or after the
    # device clock's 1.7 s into the finger's: against the log the offset is that frame's
    # distance from 1.7 s, under a frame (1/120 s); found from the motor trace's motion
    clock = meta["clock"]
    assert clock["method"] == "motion"
    assert -1 / 120 - 1e-3 < clock["offset_s"] < 1e-3
    assert abs(clock["drift_ppm"] - 100) < 20
    assert meta["format"] == "motive"


def test_the_imported_route_calibrates_as_the_direct_one(collected, tmp_path):
    # the direct route: the same poses, one reading and one point per pose, the point's
    # noise set to what the import's averaging over a window leaves (its σ column). One
    # draw of either route's noise is one sample of its held-out error (0.17-0.23 mm over
    # eight direct draws here): the imported route is held to the median of five
    imported = load_dataset(collected / "data.csv")
    sigma = float(np.median(imported.sigma))
    truth = default_truth()
    opts = CalibrationOptions(folds=0)
    h_direct = []
    for seed in range(3, 8):
        out = tmp_path / f"direct{seed}.csv"
        assert main(["simulate", "--kind", "3d", "--pose-list", str(collected / "poses.csv"),
                     "--approach", "below", "--noise-mm", f"{sigma:.6f}", "--seed", str(seed),
                     "--out", str(out)]) == 0
        direct = load_dataset(out)
        np.testing.assert_allclose(direct.motors, imported.motors, atol=5e-3)  # same poses
        h_direct.append(heldout_rms(calibrate([direct], nominal_params(), opts), truth))
    h_imported = heldout_rms(calibrate([imported], nominal_params(), opts), truth)
    assert h_imported <= 1.1 * float(np.median(h_direct)), (h_imported, h_direct)


def test_a_malformed_recording_is_refused_with_one_line_and_nothing_written(collected,
                                                                           tmp_path, capsys):
    bad = tmp_path / "take.csv"
    bad.write_text((collected / "take.csv").read_text().replace("Length Units,Millimeters",
                                                                "Length Units,Furlongs"))
    out = tmp_path / "data.csv"
    assert main(["import", str(bad), "--from", "motive", "--motor-log",
                 str(collected / "log.csv"), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Length Units" in err[0] and "furlongs" in err[0]
    assert not out.exists()


def test_the_log_carries_the_can_adapters_times(collected):
    import csv

    with open(collected / "log.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    start = np.array([float(r["can_start"]) for r in rows])
    end = np.array([float(r["can_end"]) for r in rows])
    # python-can's receive times of the readings (the host's clock on this bus): each
    # window after its start, the windows in order
    assert np.all(end > start) and np.all(np.diff(start) > 0)


def _poses_file(path, poses):
    path.write_text("m1,m2,m3\n" + "".join(",".join(f"{v:.9g}" for v in p) + "\n"
                                           for p in poses))
    return str(path)


@pytest.mark.parametrize("approach", ["below", "above", "both", "direct"])
def test_collect_over_can_reaches_designed_poses_on_the_limits(tmp_path, approach, capsys):
    """Designed poses sit on the motor limits, where the driver's guard never lets a
    motor settle (and an approach from below has no room): each is moved inside, by the
    guard's margin and the pre-approach distance at most, and every pose is recorded."""
    lim = nominal_params().limits
    poses = np.array([[lim[0, 0], lim[1, 0], lim[2, 1]], [lim[0, 1], lim[1, 1], lim[2, 0]],
                      [0.0, -9.0, -5.0]])
    log = tmp_path / "log.csv"
    assert main(["collect", "--poses", _poses_file(tmp_path / "p.csv", poses), "--backend",
                 "can", "--approach", approach, "--out", str(log)]) == 0
    rows = np.genfromtxt(log, delimiter=",", names=True)
    assert len(rows) == (6 if approach == "both" else 3)
    target = np.column_stack([rows[f"target_m{j}"] for j in (1, 2, 3)])
    room = np.array([0.02, 0.5, 0.5]) * (approach != "direct") + np.array([4e-3, 0.01, 0.01])
    assert np.all(np.abs(target - poses[rows["pose"].astype(int)]) <= room)
    assert np.all((target >= lim[:, 0]) & (target <= lim[:, 1]))
    np.testing.assert_array_equal(target[rows["pose"] == 2][0], [0.0, -9.0, -5.0])
    err = capsys.readouterr().err
    assert "2 of 3 poses moved inside the reachable box" in err


def test_collect_resume_refuses_a_log_of_other_poses(tmp_path, capsys):
    poses = np.array([[0.0, -9.0, -5.0], [0.1, -8.0, -4.0]])
    log = tmp_path / "log.csv"
    assert main(["collect", "--poses", _poses_file(tmp_path / "a.csv", poses),
                 "--backend", "sim", "--out", str(log)]) == 0
    before = log.read_text()
    other = _poses_file(tmp_path / "b.csv", poses[::-1])
    assert main(["collect", "--poses", other, "--backend", "sim", "--resume",
                 "--out", str(log)]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"{log}, line 2" in err and "recorded with other poses (pose 0" in err
    assert log.read_text() == before and "kept" not in err


def test_a_failed_collect_names_what_it_kept_and_leaves_no_trace_of_nothing(tmp_path,
                                                                          capsys):
    poses = np.array([[0.0, -9.0, -5.0], [0.1, -8.0, -4.0], [0.05, -7.0, -3.0]])
    p = _poses_file(tmp_path / "p.csv", poses)
    fail = tmp_path / "fail.sh"
    fail.write_text("#!/bin/sh\n[ \"$1\" -lt \"$2\" ]\n")
    fail.chmod(0o755)
    log = tmp_path / "log.csv"
    # the trigger fails at the first pose: nothing recorded, nothing written
    assert main(["collect", "--poses", p, "--backend", "sim", "--trigger",
                 f"command:{fail} {{pose}} 0", "--out", str(log)]) == 1
    assert not log.exists() and not (tmp_path / "log.trace.csv").exists()
    assert "kept" not in capsys.readouterr().err
    # fails at pose 2: the log of poses 0, 1 and its trace kept, and the line says so
    assert main(["collect", "--poses", p, "--backend", "sim", "--trigger",
                 f"command:{fail} {{pose}} 2", "--out", str(log)]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "trigger" in err and f"kept {log} (2 poses recorded: --resume carries on)" in err
    assert (tmp_path / "log.trace.csv").exists()

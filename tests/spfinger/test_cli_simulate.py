"""`spfinger simulate`: files, truth handling, exactness without noise, errors."""

from __future__ import annotations

import numpy as np

from spfinger.calib.datasets import load_dataset
from spfinger.cli import main
from spfinger.kinematics import FingerModel, load_params


def test_ideal_zero_noise_3d_set_is_truth_fk(tmp_path):
    out, truth = tmp_path / "d.csv", tmp_path / "truth.json"
    assert main(["simulate", "--kind", "3d", "--poses", "12", "--noise-mm", "0", "--ideal",
                 "--truth-seed", "11", "--truth-out", str(truth), "--out", str(out)]) == 0
    t = load_params(truth)
    d = load_dataset(out, limits=t.limits)
    X = t.registration.apply(FingerModel(t).tip_from_motors(d.motors))
    np.testing.assert_array_equal(X, d.points)
    assert d.meta["truth_sha256"] and "geometry" not in d.meta
    # --truth reuses it
    out2 = tmp_path / "e.csv"
    assert main(["simulate", "--poses", "3", "--truth", str(truth), "--out", str(out2)]) == 0


def test_planar_sets_and_repeats(tmp_path):
    out = tmp_path / "f.csv"
    assert main(["simulate", "--kind", "flexion", "--poses", "8", "--repeats", "2",
                 "--approach", "both", "--out", str(out)]) == 0
    d = load_dataset(out)
    assert d.kind == "planar" and len(d) == 32 and d.plane == "flexion"
    assert set(d.extra["approach"].tolist()) == {-1.0, 1.0}
    assert np.all(np.abs(d.motors[:, 0]) < 6e-4)         # abduction held at its zero


def test_bad_options_one_line(tmp_path, capsys):
    out = tmp_path / "g.csv"
    assert main(["simulate", "--without", "gremlins", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "gremlins" in err and len(err.strip().splitlines()) == 1 and not out.exists()
    pl = tmp_path / "poses.csv"
    pl.write_text("m1,m2,m3\n0,0,0\n0,-40,0\n")
    assert main(["simulate", "--pose-list", str(pl), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "line 3" in err and "m2" in err and not out.exists()


def test_simulate_with_tilted_axes(tmp_path, capsys):
    import json

    from spfinger.kinematics.fileio import read_table

    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    base = ["simulate", "--kind", "3d", "--poses", "20", "--ideal", "--noise-mm", "0",
            "--seed", "4"]
    assert main([*base, "--out", str(a)]) == 0
    assert main([*base, "--axis-tilt-deg", "1", "--out", str(b)]) == 0
    ta, tb = read_table(str(a), ("m1", "x")), read_table(str(b), ("m1", "x"))
    np.testing.assert_array_equal(ta["m1"], tb["m1"])          # the same poses
    assert 0.01 < np.max(np.abs(ta["x"] - tb["x"])) < 5.0       # another finger's tips
    assert json.loads((tmp_path / "b.json").read_text())["axis_tilt_deg"] == 1.0
    capsys.readouterr()
    assert main(["simulate", "--kind", "trajectory", "--axis-tilt-deg", "1", "--out",
                 str(tmp_path / "t.csv")]) == 1
    assert "static sets only" in capsys.readouterr().err


def test_video_options_without_a_video_are_refused(tmp_path, capsys):
    for extra in (["--checkerboard-video", str(tmp_path / "cb.avi")], ["--video-k1", "0.1"]):
        assert main(["simulate", "--kind", "trajectory", *extra, "--out",
                     str(tmp_path / "t.csv")]) == 1
        assert "goes with --video" in capsys.readouterr().err
        assert not any(tmp_path.iterdir())

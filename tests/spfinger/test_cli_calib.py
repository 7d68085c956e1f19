"""`spfinger calibrate|export|design-poses` on files: success, and every failure leaves no
output and one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spfinger.calib.datasets import load_dataset, write_dataset
from spfinger.cli import main
from spfinger.kinematics import load_params

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "datasets"


def test_calibrate_shipped_3d_with_report(tmp_path, capsys):
    out, rep = tmp_path / "cal.json", tmp_path / "rep"
    rc = main(["calibrate", str(DATA / "static_3d.csv"), "--validate",
               str(DATA / "static_3d_validation.csv"), "--out", str(out), "--report",
               str(rep), "--folds", "3"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "calibrated" in text and "Cramér–Rao floor" in text
    cal = load_params(out)
    assert cal.registration is not None and "covariance" in cal.extra
    for f in ("report.json", "summary.txt", "residuals.png", "residuals_by_motor_1.png",
              "corrections.png", "uncertainty_map.png"):
        assert (rep / f).stat().st_size > 0
    r = json.loads((rep / "report.json").read_text())
    assert r["validation"]["heldout"]["calibrated"]["rms"] < 0.3
    assert r["validation"]["heldout"]["nominal"]["rms"] > 1.0
    # export it three ways
    for fmt, name in (("json", "a.json"), ("yaml", "a.yaml"), ("c", "a.h")):
        assert main(["export", "--params", str(out), "--format", fmt,
                     "--out", str(tmp_path / name)]) == 0
    assert "spfinger_fk_jac_f" in (tmp_path / "a.h").read_text()


def _fails(tmp_path, capsys, args, needle):
    out = tmp_path / "cal.json"
    rc = main(["calibrate", *args, "--out", str(out), "--quiet", "--folds", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and not out.exists()
    assert len(err) == 1 and needle in err[0], err


def test_too_few_poses(tmp_path, capsys):
    ds = load_dataset(DATA / "static_3d.csv")
    small = tmp_path / "small.csv"
    write_dataset(small, "3d", points=ds.points[:6], motors=ds.motors[:6],
                  meta={"sigma_mm": 0.1})
    _fails(tmp_path, capsys, [str(small)], "poses are needed")


def test_degenerate_poses(tmp_path, capsys):
    ds = load_dataset(DATA / "static_3d.csv")
    M = np.tile(ds.motors[:1], (60, 1))
    rng = np.random.default_rng(0)
    P = np.tile(ds.points[:1], (60, 1)) + rng.normal(0, 0.1, (60, 3))
    f = tmp_path / "same.csv"
    write_dataset(f, "3d", points=P, motors=M, meta={"sigma_mm": 0.1})
    _fails(tmp_path, capsys, [str(f)], "degenerate")


def test_fit_that_cannot_explain_the_data(tmp_path, capsys):
    ds = load_dataset(DATA / "static_3d.csv")
    rng = np.random.default_rng(1)
    f = tmp_path / "scrambled.csv"     # the points of other poses: no finger fits that
    write_dataset(f, "3d", points=ds.points[rng.permutation(60)], motors=ds.motors,
                  meta={"sigma_mm": 0.1})
    _fails(tmp_path, capsys, [str(f)], "diverged")
    # the units are right (checked on reading): the message does not blame them
    _fails(tmp_path, capsys, [str(f)], "paired with the wrong points")


def test_bad_dataset_is_an_input_error(tmp_path, capsys):
    f = tmp_path / "deg.csv"
    f.write_text("m1,m2,m3,x,y,z\n20,-5,-3,1,2,3\n")
    _fails(tmp_path, capsys, [str(f)], "degrees")


def test_design_poses(tmp_path, capsys):
    out = tmp_path / "poses.csv"
    assert main(["design-poses", "--poses", "12", "--candidates", "800", "--out", str(out)]) == 0
    assert "log det" in capsys.readouterr().out
    sim = tmp_path / "d.csv"
    assert main(["simulate", "--pose-list", str(out), "--out", str(sim)]) == 0
    assert len(load_dataset(sim)) == 12
    pv = tmp_path / "paths.csv"
    assert main(["design-poses", "--poses", "8", "--candidates", "400", "--criterion", "paths",
                 "--planes", "flexion", "--out", str(pv)]) == 0
    assert "along the paths" in capsys.readouterr().out
    assert len(pv.read_text().splitlines()) == 9
    bad = tmp_path / "bad.csv"
    assert main(["design-poses", "--poses", "8", "--criterion", "paths", "--planes", "sagittal",
                 "--out", str(bad)]) == 1
    assert "sagittal" in capsys.readouterr().err and not bad.exists()


def test_export_refuses_a_finger_that_does_not_close(tmp_path, capsys):
    d = json.loads((ROOT / "kinematics" / "data" / "nominal.json").read_text())
    d["geometry"]["l3"] = 40.0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    out = tmp_path / "x.h"
    assert main(["export", "--params", str(bad), "--format", "c", "--out", str(out)]) == 1
    assert "does not close" in capsys.readouterr().err and not out.exists()


def test_hall_period_option(tmp_path, capsys):
    src = str(DATA / "static_3d.csv")
    auto, off = tmp_path / "auto.json", tmp_path / "off.json"
    assert main(["calibrate", src, "--out", str(auto), "--quiet", "--folds", "0"]) == 0
    assert main(["calibrate", src, "--out", str(off), "--quiet", "--folds", "0",
                 "--hall-period", "off"]) == 0
    assert "Hall interpolation error" in capsys.readouterr().out
    hall = json.loads(auto.read_text())["hall"]
    assert hall["period"] == pytest.approx(2 * np.pi / 32) and hall["amplitude"] > 0
    assert "hall" not in json.loads(off.read_text())
    with pytest.raises(SystemExit) as exc:          # a usage error
        main(["calibrate", src, "--hall-period", "soon", "--out", str(tmp_path / "x.json")])
    assert exc.value.code == 2 and "--hall-period" in capsys.readouterr().err


def test_report_without_plots(tmp_path):
    rep = tmp_path / "rep"
    assert main(["calibrate", str(DATA / "static_3d.csv"), "--out", str(tmp_path / "c.json"),
                 "--report", str(rep), "--no-plots", "--quiet", "--folds", "0"]) == 0
    assert sorted(p.name for p in rep.iterdir()) == ["report.html", "report.json", "summary.txt"]


def test_units_are_detected_and_can_be_stated(tmp_path, capsys):
    ds = load_dataset(DATA / "static_3d.csv")
    m = tmp_path / "metres.csv"          # a plain tracker export in metres, no σ column
    write_dataset(m, "3d", points=ds.points / 1000.0, motors=ds.motors)
    _fails(tmp_path, capsys, [str(m)], "--length-unit m")
    out = tmp_path / "ok.json"
    assert main(["calibrate", str(m), "--length-unit", "m", "--out", str(out), "--quiet",
                 "--folds", "0"]) == 0
    # σ estimated, in mm, and said so
    text = capsys.readouterr().out
    assert "σ" in text and "estimated" in text
    d = tmp_path / "deg.csv"             # m1 in degrees: inside ±π, outside the limits
    write_dataset(d, "3d", points=ds.points, motors=ds.motors * [180 / np.pi, 1, 1])
    _fails(tmp_path, capsys, [str(d)], "--angle-unit deg")
    assert main(["calibrate", str(d), "--angle-unit", "deg", "--out", str(out), "--quiet",
                 "--folds", "0"]) == 0


def test_m1_in_degrees_inside_the_limits_is_named(tmp_path, capsys):
    ds = load_dataset(DATA / "static_3d.csv")
    small = ds.motors.copy()
    small[:, 0] *= 0.05                  # a finger abducted by a few tenths of a degree…
    from spfinger.kinematics import FingerModel, nominal_params

    truth = load_params(DATA / "truth" / "default_truth.json") \
        if (DATA / "truth" / "default_truth.json").exists() else nominal_params()
    P = FingerModel(truth).tip_from_motors(small)
    f = tmp_path / "small_deg.csv"       # …logged in degrees: every value inside ±0.35
    write_dataset(f, "3d", points=P, motors=small * [180 / np.pi, 1, 1])
    _fails(tmp_path, capsys, [str(f)], "m1 looks like degrees")


def test_refit_after_a_rezero_and_compare(tmp_path, capsys):
    cal = tmp_path / "cal.json"
    assert main(["calibrate", str(DATA / "static_3d.csv"), "--out", str(cal), "--quiet",
                 "--folds", "0"]) == 0
    poses = tmp_path / "re.csv"
    assert main(["design-poses", "--from", str(cal), "--only", "offsets", "--poses", "10",
                 "--candidates", "600", "--out", str(poses)]) == 0
    sim = tmp_path / "re_data.csv"
    assert main(["simulate", "--pose-list", str(poses), "--out", str(sim)]) == 0
    re = tmp_path / "re.json"
    assert main(["calibrate", str(sim), "--from", str(cal), "--only", "offsets", "--out",
                 str(re), "--quiet", "--folds", "0"]) == 0
    capsys.readouterr()
    plot = tmp_path / "d.png"
    assert main(["compare", str(cal), str(re), "--plot", str(plot)]) == 0
    text = capsys.readouterr().out
    assert "o1 (rad)" in text and "fingertip difference" in text
    assert plot.stat().st_size > 0
    # the same finger measured again: nothing moved beyond its uncertainty
    rows = [ln for ln in text.splitlines() if ln.startswith(("o1 ", "o2 ", "o3 "))]
    assert rows and all(abs(float(r.split()[-1])) < 3 for r in rows)
    assert main(["calibrate", str(sim), "--from", str(cal), "--params", str(cal), "--out",
                 str(tmp_path / "x.json")]) == 1



def test_calibrate_with_a_marker_writes_the_tip_and_the_marker(tmp_path, capsys):
    """--marker: the data are a marker's 3 mm from the tip (the truth's marker point);
    the file written drives the tip (GI less the offset) and keeps the marker section."""
    from spfinger.kinematics import load_params
    from spfinger.sim.collect import ideal_3d
    from spfinger.sim.truth import draw_truth

    truth = draw_truth(seed=11)
    offset = np.array([0.0, 2.0, 3.0])
    marked = truth.replace(vectors={**truth.vectors, "GI": truth.vectors["GI"] + offset})
    M, P, _ = ideal_3d(marked, 60, 2, 0.05)
    f = tmp_path / "marker.csv"
    write_dataset(f, "3d", points=P, motors=M)
    out = tmp_path / "cal.json"
    assert main(["calibrate", str(f), "--marker", "0,2,3", "--marker-tolerance", "0.05",
                 "--folds", "0", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "the measured point is the marker (+0, +2, +3 mm from the tip" in err
    cal = load_params(out)
    assert cal.extra["marker"]["offset_mm"] == [0.0, 2.0, 3.0]
    assert cal.extra["marker"]["tolerance_mm"] == 0.05
    # the tip's GI is the truth's tip, not the marker (3.6 mm apart)
    assert np.linalg.norm(cal.vectors["GI"] - truth.vectors["GI"]) < 1.0
    with pytest.raises(SystemExit):
        main(["calibrate", str(f), "--marker", "0,2", "--out", str(out)])
    assert "--marker: must be X,Y,Z in mm (got 0,2)" in capsys.readouterr().err

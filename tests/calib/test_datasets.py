"""The dataset loader: every form, and the table of bad inputs with their messages."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spfinger.calib.datasets import load_dataset, write_dataset
from spfinger.kinematics import InputError, nominal_params

LIM = nominal_params().limits
GOOD_3D = "m1,m2,m3,x,y,z\n0.1,-5,-3,10,20,30\n0.2,-6,-4,11,21,31\n"
CAM_META = {"kind": "planar", "plane": "flexion", "px_per_mm": 10.0,
            "px_per_mm_sigma": 0.1, "pixel_sigma": 2.0, "fps": 30}
TRAJ_META = {"kind": "trajectory", "plane": "flexion", "px_per_mm": 10.0,
             "px_per_mm_sigma": 0.1, "pixel_sigma": 2.0, "fps": 30,
             "path": {"name": "square", "waypoints": [[0, -40, 60], [0, -50, 60]],
                      "speed_mm_s": 10}}


def put(tmp_path, text, meta=None, name="d.csv"):
    f = tmp_path / name
    f.write_text(text)
    if meta is not None:
        f.with_suffix(".json").write_text(json.dumps(meta))
    return f


def test_round_trip_all_forms(tmp_path):
    rng = np.random.default_rng(0)
    M = rng.uniform(-1, 1, (5, 3)) * [0.3, 5, 5]
    P = rng.uniform(-50, 50, (5, 3))
    write_dataset(tmp_path / "a.csv", "3d", points=P, motors=M, meta={"sigma_mm": 0.1},
                  extra={"pose": np.arange(5)})
    d = load_dataset(tmp_path / "a.csv", limits=None)
    np.testing.assert_array_equal(d.motors, M)
    np.testing.assert_array_equal(d.points, P)
    assert d.kind == "3d" and d.sigma.tolist() == [0.1] * 5 and len(d.sha256) == 64
    write_dataset(tmp_path / "b.csv", "planar", points=P[:, :2] + 500, motors=M,
                  meta={k: v for k, v in CAM_META.items() if k != "kind"})
    d = load_dataset(tmp_path / "b.csv")
    assert d.kind == "planar" and d.points.shape == (5, 2) and d.plane == "flexion"
    write_dataset(tmp_path / "c.csv", "trajectory", points=P[:, :2] + 500,
                  meta={k: v for k, v in TRAJ_META.items() if k != "kind"},
                  extra={"frame": np.arange(5)})
    d = load_dataset(tmp_path / "c.csv")
    assert d.kind == "trajectory" and d.motors is None
    assert d.extra["frame"].tolist() == [0, 1, 2, 3, 4]


BAD = [
    # (name, csv text, sidecar, expected message fragments)
    ("missing column", "m1,m2,m3,x,y\n0,0,0,1,2\n", None, ["column 'z'", "missing column"]),
    ("not a number", GOOD_3D + "0.1,x,0,1,2,3\n", None, ["line 4", "column 'm2'", "'x'"]),
    ("nan", GOOD_3D + "0.1,0,0,nan,2,3\n", None, ["line 4", "column 'x'", "finite"]),
    ("inf", GOOD_3D + "0.1,0,0,1,inf,3\n", None, ["line 4", "column 'y'", "finite"]),
    ("m1 in degrees", "m1,m2,m3,x,y,z\n12.5,-5,-3,10,20,30\n", None,
     ["line 2", "column 'm1'", "degrees", "12.5"]),
    ("slider implausible", "m1,m2,m3,x,y,z\n0.1,-500,-3,10,20,30\n", None,
     ["column 'm2'", "implausible"]),
    ("points in metres", "m1,m2,m3,x,y,z\n0.1,-5,-3,0.01,0.02,0.03\n0.1,-4,-3,0.01,0.02,"
     "0.04\n", None, ["metres"]),
    ("duplicate row", GOOD_3D + "0.1,-5,-3,10,20,30\n", None, ["line 4", "duplicates line 2"]),
    ("outside limits", "m1,m2,m3,x,y,z\n0.1,-30,-3,10,20,30\n", None,
     ["line 2", "column 'm2'", "outside the limits", "-30"]),
    ("bad sigma", "m1,m2,m3,x,y,z,sigma\n0.1,-5,-3,10,20,30,0\n", None,
     ["column 'sigma'", "positive"]),
    ("planar without sidecar key", "m1,m2,m3,u,v\n0,-5,-3,100,200\n",
     {k: v for k, v in CAM_META.items() if k != "px_per_mm"}, ["px_per_mm", "sidecar"]),
    ("bad plane", "m1,m2,m3,u,v\n0,-5,-3,100,200\n", {**CAM_META, "plane": "sagittal"},
     ["plane", "sagittal"]),
    ("bad ratio", "m1,m2,m3,u,v\n0,-5,-3,100,200\n", {**CAM_META, "px_per_mm": -1},
     ["px_per_mm", "positive"]),
    ("frames out of order", "frame,u,v\n0,1,2\n2,1,2\n1,1,2\n", TRAJ_META,
     ["line 4", "frame", "increase"]),
    ("fractional frame", "frame,u,v\n0,1,2\n1.5,1,2\n", TRAJ_META, ["line 3", "whole"]),
    ("path without waypoints", "frame,u,v\n0,1,2\n", {**TRAJ_META, "path": {"speed_mm_s": 5}},
     ["waypoints"]),
    ("bad rest frames", "frame,u,v\n0,1,2\n1,1,2\n2,1,2\n", {**TRAJ_META, "rest_frames": [1]},
     ["rest_frames", "two whole numbers"]),
    ("rest leaves no motion", "frame,u,v\n0,1,2\n1,1,2\n2,1,2\n",
     {**TRAJ_META, "rest_frames": [1, 1]}, ["rest_frames", "fewer than two frames"]),
    ("bad moving frames", "frame,u,v\n0,1,2\n1,1,2\n2,1,2\n",
     {**TRAJ_META, "moving_frames": 9}, ["moving_frames", "9"]),
    ("unknown kind", GOOD_3D, {"kind": "video"}, ["kind", "video"]),
    ("extra value in a row", GOOD_3D + "0.1,0,0,1,2,3,4\n", None,
     ["line 4", "too many values", "7"]),
    ("short row", GOOD_3D + "0.1,0,0,1,2\n", None, ["line 4", "too few values"]),
    ("empty cell", GOOD_3D + "0.1,,0,1,2,3\n", None, ["line 4", "column 'm2'", "empty"]),
    ("blank lines keep editor numbering", "m1,m2,m3,x,y,z\n\n0.1,-5,-3,10,20,30\n\n"
     "0.1,q,0,1,2,3\n", None, ["line 5", "column 'm2'"]),
    ("sidecar sigma zero", GOOD_3D, {"sigma_mm": 0}, ["sigma_mm", "positive"]),
    ("sidecar sigma negative", GOOD_3D, {"sigma_mm": -0.1}, ["sigma_mm", "positive"]),
    ("sidecar sigma text", GOOD_3D, {"sigma_mm": "abc"}, ["sigma_mm", "positive", "abc"]),
    ("sidecar sigma NaN", GOOD_3D, {"sigma_mm": float("nan")}, ["sigma_mm", "positive"]),
    ("semicolon file missing column", "m1;m2;m3;x;y\n0;0;0;1;2\n", None,
     ["column 'z'", "missing"]),
    ("comma header, semicolon rows", "m1,m2,m3,x,y,z\n0.1;-5;-3;10;20;30\n", None,
     ["line 2", "too few values"]),
]


@pytest.mark.parametrize("name,text,meta,needles", BAD, ids=[b[0] for b in BAD])
def test_bad_inputs(tmp_path, name, text, meta, needles):
    f = put(tmp_path, text, meta)
    with pytest.raises(InputError) as exc:
        load_dataset(f, limits=LIM)
    msg = str(exc.value)
    assert "\n" not in msg and "d." in msg
    for n in needles:
        assert n in msg, (n, msg)


def test_bad_sidecar_json(tmp_path):
    f = put(tmp_path, GOOD_3D)
    f.with_suffix(".json").write_text("{oops")
    with pytest.raises(InputError, match=r"d\.json.*not valid JSON"):
        load_dataset(f)


def test_repeated_pose_is_not_a_duplicate(tmp_path):
    f = put(tmp_path, GOOD_3D + "0.1,-5,-3,10.1,20,30\n")
    assert len(load_dataset(f, limits=LIM)) == 3


@pytest.mark.parametrize("dialect", ["bom", "crlf", "semicolon", "tab", "semicolon-decimal-comma",
                                     "bom-crlf-semicolon"])
def test_spreadsheet_dialects_read_the_same(tmp_path, dialect):
    plain = load_dataset(put(tmp_path, GOOD_3D, name="plain.csv"), limits=LIM)
    text = GOOD_3D
    if "semicolon" in dialect:
        text = text.replace(",", ";")
    if dialect == "tab":
        text = text.replace(",", "\t")
    if "decimal-comma" in dialect:
        text = text.replace(".", ",")
    if "crlf" in dialect:
        text = text.replace("\n", "\r\n")
    raw = text.encode("utf-8")
    if "bom" in dialect:
        raw = b"\xef\xbb\xbf" + raw
    f = tmp_path / "d.csv"
    f.write_bytes(raw)
    d = load_dataset(f, limits=LIM)
    np.testing.assert_array_equal(d.motors, plain.motors)
    np.testing.assert_array_equal(d.points, plain.points)


def test_a_file_pandas_wrote_loads(tmp_path):
    import pandas as pd

    df = pd.DataFrame({"m1": [0.1, 0.2], "m2": [-5.0, -6.0], "m3": [-3.0, -4.0],
                       "x": [10.0, 11.0], "y": [20.0, 21.0], "z": [30.0, 31.0]})
    df.to_csv(tmp_path / "pd.csv", index=False, sep=";", decimal=",", encoding="utf-8-sig")
    d = load_dataset(tmp_path / "pd.csv", limits=LIM)
    np.testing.assert_allclose(d.points, df[["x", "y", "z"]].to_numpy())


def test_not_utf8_names_the_line(tmp_path):
    f = tmp_path / "d.csv"
    f.write_bytes(GOOD_3D.encode() + "0.1,0,0,1,2,3 # café\n".encode("latin-1"))
    with pytest.raises(InputError, match=r"d\.csv, line 4: not UTF-8"):
        load_dataset(f, limits=LIM)


def test_lines_follow_rows(tmp_path):
    d = load_dataset(put(tmp_path, "m1,m2,m3,x,y,z\n\n" + GOOD_3D.split("\n", 1)[1]),
                     limits=LIM)
    assert d.lines.tolist() == [3, 4]

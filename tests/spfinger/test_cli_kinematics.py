"""`spfinger params|fk|ik`: the file contract and its errors."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from spfinger.cli import main
from spfinger.kinematics import FingerModel, nominal_params


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture()
def pfile(tmp_path):
    f = tmp_path / "P.json"
    assert main(["params", "nominal", "--out", str(f)]) == 0
    return f


def test_fk_then_ik(tmp_path, pfile):
    model = FingerModel(nominal_params())
    M = np.array([[0.1, -9.0, -6.0], [-0.2, -3.0, -1.0], [0.0, -15.0, -10.0]])
    src = tmp_path / "m.csv"
    src.write_text("m1,m2,m3\n" + "\n".join(",".join(map(str, r)) for r in M) + "\n")
    out = tmp_path / "fk.csv"
    assert main(["fk", "--params", str(pfile), "--motors", str(src), "--out", str(out)]) == 0
    rows = _rows(out)
    X = np.array([[float(r[c]) for c in "xyz"] for r in rows])
    np.testing.assert_allclose(X, model.tip_from_motors(M), atol=1e-12)
    assert all(r["error"] == "" for r in rows)
    pts = tmp_path / "x.csv"
    pts.write_text("x,y,z\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in X) + "\n")
    out2 = tmp_path / "ik.csv"
    assert main(["ik", "--params", str(pfile), "--points", str(pts), "--out", str(out2)]) == 0
    M2 = np.array([[float(r[c]) for c in ("m1", "m2", "m3")] for r in _rows(out2)])
    np.testing.assert_allclose(M2, M, atol=1e-9)


def test_failed_rows_get_error_entries_and_exit_3(tmp_path, pfile, capsys):
    src = tmp_path / "m.csv"
    src.write_text("m1,m2,m3\n0,0,0\n0,50,0\n")
    out = tmp_path / "fk.csv"
    assert main(["fk", "--params", str(pfile), "--motors", str(src), "--out", str(out)]) == 3
    rows = _rows(out)
    assert rows[0]["error"] == "" and rows[1]["x"] == ""
    assert "loop 1 cannot close" in rows[1]["error"]
    assert "1 of 2 rows failed" in capsys.readouterr().err


BAD_CSV = [
    ("missing column", "m1,m2\n0,0\n", "column 'm3'"),
    ("not a number", "m1,m2,m3\n0,0,0\n0,abc,0\n", "line 3, column 'm2'"),
    ("nan", "m1,m2,m3\n0,nan,0\n", "must be finite"),
    ("empty", "", "empty"),
    ("header only", "m1,m2,m3\n", "no data rows"),
    ("short row", "m1,m2,m3\n0,0\n", "too few values"),
]


@pytest.mark.parametrize("name,text,needle", BAD_CSV, ids=[c[0] for c in BAD_CSV])
def test_bad_csv_one_line_no_output(tmp_path, pfile, capsys, name, text, needle):
    src = tmp_path / "m.csv"
    src.write_text(text)
    out = tmp_path / "fk.csv"
    rc = main(["fk", "--params", str(pfile), "--motors", str(src), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and not out.exists()
    assert needle in err and str(src) in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("mutate,needle", [
    (lambda d: d["geometry"].pop("AB"), "geometry.AB"),
    (lambda d: d["geometry"].__setitem__("l3", 40.0), "does not close"),
    (lambda d: d["motors"].__setitem__("offset", [0, 0]), "motors.offset"),
])
def test_bad_params_one_line_no_output(tmp_path, pfile, capsys, mutate, needle):
    d = json.loads(pfile.read_text())
    mutate(d)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    src = tmp_path / "m.csv"
    src.write_text("m1,m2,m3\n0,0,0\n")
    out = tmp_path / "fk.csv"
    rc = main(["fk", "--params", str(bad), "--motors", str(src), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and not out.exists() and needle in err and len(err.splitlines()) == 1


def test_params_check(pfile, capsys):
    assert main(["params", "check", "--params", str(pfile), "--grid", "9"]) == 0
    assert "closure margin" in capsys.readouterr().out


def test_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("params", "fk", "ik"):
        assert cmd in out


def test_fk_and_ik_apply_backlash_and_hall_with_the_approach(tmp_path, capsys):
    """A calibrated file's backlash and Hall sections: without --approach fk says it does
    not apply them; with it the tip is the FK of the joint side (m1 less its Hall error,
    each motor b/2 behind), and ik --approach gives back the readings."""
    from spfinger.kinematics import save_params
    from spfinger.kinematics.readings import hall_error

    b = np.array([0.01, 0.04, 0.03])
    period, coef = 0.2, np.array([0.003, -0.002])
    p = nominal_params()
    p = p.replace(extra={**p.extra,
                         "backlash": {"values": b.tolist(), "units": ["rad", "mm", "mm"]},
                         "hall": {"axis": "m1", "period": period, "sin": coef[0],
                                  "cos": coef[1], "units": "rad"}})
    pfile = tmp_path / "cal.json"
    save_params(p, pfile)
    M = np.array([[0.1, -9.0, -6.0], [-0.2, -3.0, -1.0]])
    src = tmp_path / "m.csv"
    src.write_text("m1,m2,m3\n" + "\n".join(",".join(map(str, r)) for r in M) + "\n")
    out = tmp_path / "fk.csv"
    assert main(["fk", "--params", str(pfile), "--motors", str(src), "--out", str(out)]) == 0
    assert "note: the file's backlash and hall sections are not applied" in \
        capsys.readouterr().err
    plain = np.array([[float(r[c]) for c in "xyz"] for r in _rows(out)])
    assert main(["fk", "--params", str(pfile), "--motors", str(src), "--out", str(out),
                 "--approach", "below"]) == 0
    assert "note:" not in capsys.readouterr().err
    rows = _rows(out)
    X = np.array([[float(r[c]) for c in "xyz"] for r in rows])
    joint = M - 0.5 * b
    joint[:, 0] = M[:, 0] - hall_error(M[:, 0], period, coef) - 0.5 * b[0]
    np.testing.assert_allclose(X, FingerModel(p).tip_from_motors(joint), atol=1e-12)
    assert np.max(np.linalg.norm(X - plain, axis=1)) > 0.02          # it matters
    assert [float(rows[0][c]) for c in ("m1", "m2", "m3")] == M[0].tolist()   # as read
    pts = tmp_path / "x.csv"
    pts.write_text("x,y,z\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in X) + "\n")
    out2 = tmp_path / "ik.csv"
    assert main(["ik", "--params", str(pfile), "--points", str(pts), "--out", str(out2),
                 "--approach", "below"]) == 0
    M2 = np.array([[float(r[c]) for c in ("m1", "m2", "m3")] for r in _rows(out2)])
    np.testing.assert_allclose(M2, M, atol=1e-7)

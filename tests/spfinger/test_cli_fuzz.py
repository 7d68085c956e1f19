"""Fuzz: every command fed corrupted input files.

Whatever the corruption, a command either succeeds (the file was still valid) or prints
exactly one line on stderr, exits 1 and writes nothing: no traceback, no temporary file,
no half-written output, no new folder.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spfinger.cli import main
from spfinger.datasets import shipped_dir
from spfinger.kinematics import nominal_params
from spfinger.kinematics.params import dumps_params

DATA = shipped_dir()
NOMINAL = dumps_params(nominal_params()).encode()

# a short, valid input of each form
MOTORS = b"m1,m2,m3\n0.1,-5,-3\n-0.2,-10,-6\n0,-2,-1\n"
POINTS = b"x,y,z\n0,-30,60\n0,-40,55\n5,-35,58\n"
STATIC_3D = b"".join((DATA / "static_3d.csv").read_bytes().splitlines(keepends=True)[:31])
STATIC_META = (DATA / "static_3d.json").read_bytes()
TRACK = (DATA / "flexion_square_trajectory.csv").read_bytes()
TRACK_META = (DATA / "flexion_square_trajectory.json").read_bytes()

# ---- corruptions --------------------------------------------------------------------------
JUNK = [b"", b"nan", b"inf", b"-1e300", b"1e300", b"abc", b",", b";", b"\t", b"\n", b"\r\n",
        b"\xff\xfe", b"\xef\xbb\xbf", b"\x00", b'"', b"{", b"}", b"[", b"]", b"null", b"-",
        b"0", b"-0", b"1e-300", b"99999", b"\xe9", b"  ", b"true"]


@st.composite
def corrupted(draw: Callable, data: bytes) -> bytes:
    """``data`` with one to three edits: bytes inserted, deleted or replaced, lines
    duplicated or dropped, or the file cut short."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["insert", "delete", "replace", "truncate", "dup_line",
                                     "drop_line", "swap_digit"]))
        pos = draw(st.integers(0, max(len(out) - 1, 0)))
        if kind == "insert":
            out[pos:pos] = draw(st.sampled_from(JUNK))
        elif kind == "delete":
            del out[pos:pos + draw(st.integers(1, 12))]
        elif kind == "replace":
            out[pos:pos + draw(st.integers(1, 6))] = draw(st.sampled_from(JUNK))
        elif kind == "truncate":
            del out[pos:]
        else:
            lines = bytes(out).split(b"\n")
            k = draw(st.integers(0, max(len(lines) - 1, 0)))
            if kind == "dup_line":
                lines.insert(k, lines[k])
            elif kind == "drop_line":
                del lines[k]
            else:
                digits = [i for i, c in enumerate(lines[k]) if chr(c).isdigit()]
                if digits:
                    i = draw(st.sampled_from(digits))
                    row = bytearray(lines[k])
                    row[i] = ord(draw(st.sampled_from("0123456789")))
                    lines[k] = bytes(row)
            out = bytearray(b"\n".join(lines))
    return bytes(out)


@pytest.fixture(scope="module")
def outcomes():
    """Exit codes seen per command: the fuzzing must have hit real errors, not only files
    that stayed valid (else it tested nothing)."""
    seen: dict[str, set[int]] = {}
    yield seen
    for command, codes in seen.items():
        assert 1 in codes, f"no corrupted input made {command} fail: {codes}"


def _run(capsys, files: dict[str, bytes], argv: list[str],
         seen: dict[str, set[int]] | None = None) -> None:
    """Run ``argv`` (``{name}`` → a path in a fresh folder holding ``files``) and check the
    contract."""
    work = Path(tempfile.mkdtemp(prefix="spf-fuzz-"))
    try:
        for name, content in files.items():
            (work / name).write_bytes(content)
        before = sorted(p.name for p in work.iterdir())
        args = [a.format(d=work) for a in argv]
        capsys.readouterr()
        rc = main(args)
        err = capsys.readouterr().err.strip()
        if seen is not None:
            seen.setdefault(argv[0], set()).add(rc)
        if rc in (0, 3):
            return
        assert rc == 1, (rc, err)
        assert len(err.splitlines()) == 1, err
        assert "Traceback" not in err and "error:" in err
        after = sorted(p.name for p in work.iterdir())
        assert after == before, (err, set(after) - set(before))
    finally:
        shutil.rmtree(work, ignore_errors=True)


SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


@SETTINGS
@given(motors=corrupted(MOTORS), params=st.one_of(st.just(NOMINAL), corrupted(NOMINAL)))
def test_fk(capsys, outcomes, motors, params):
    _run(capsys, {"m.csv": motors, "p.json": params},
         ["fk", "--params", "{d}/p.json", "--motors", "{d}/m.csv", "--out", "{d}/out/fk.csv"],
         outcomes)


@SETTINGS
@given(points=corrupted(POINTS))
def test_ik(capsys, outcomes, points):
    _run(capsys, {"x.csv": points, "p.json": NOMINAL},
         ["ik", "--params", "{d}/p.json", "--points", "{d}/x.csv", "--out", "{d}/ik.csv"],
         outcomes)


@settings(SETTINGS, max_examples=25)
@given(data=st.one_of(corrupted(STATIC_3D), st.just(STATIC_3D)),
       meta=st.one_of(st.just(STATIC_META), corrupted(STATIC_META)))
def test_calibrate(capsys, outcomes, data, meta):
    _run(capsys, {"d.csv": data, "d.json": meta},
         ["calibrate", "{d}/d.csv", "--folds", "0", "--quiet", "--out", "{d}/new/cal.json",
          "--report", "{d}/new/report", "--no-plots"], outcomes)


@SETTINGS
@given(params=corrupted(NOMINAL), fmt=st.sampled_from(["json", "yaml"]))
def test_export(capsys, outcomes, params, fmt):
    _run(capsys, {"p.json": params},
         ["export", "--params", "{d}/p.json", "--format", fmt, "--out", f"{{d}}/e.{fmt}"],
         outcomes)


@settings(SETTINGS, max_examples=25)
@given(track=corrupted(TRACK), meta=st.one_of(st.just(TRACK_META), corrupted(TRACK_META)))
def test_score(capsys, outcomes, track, meta):
    _run(capsys, {"t.csv": track, "t.json": meta},
         ["score", "{d}/t.csv", "--out", "{d}/m.json"], outcomes)


@settings(SETTINGS, max_examples=25)
@given(poses=corrupted(MOTORS))
def test_simulate_pose_list(capsys, outcomes, poses):
    _run(capsys, {"poses.csv": poses},
         ["simulate", "--pose-list", "{d}/poses.csv", "--ideal", "--out", "{d}/s/d.csv",
          "--truth-out", "{d}/s/truth.json"], outcomes)


@settings(SETTINGS, max_examples=15)
@given(params=corrupted(NOMINAL))
def test_design_poses(capsys, outcomes, params):
    _run(capsys, {"p.json": params},
         ["design-poses", "--params", "{d}/p.json", "--poses", "4", "--candidates", "40",
          "--out", "{d}/poses.csv"], outcomes)


@settings(SETTINGS, max_examples=10)
@given(params=corrupted(NOMINAL))
def test_run_path(capsys, outcomes, params):
    _run(capsys, {"p.json": params},
         ["run-path", "--params", "{d}/p.json", "--path", "step", "--trials", "1",
          "--backend", "sim", "--dwell", "0", "--no-plots", "--out", "{d}/run"], outcomes)


# ---- the cases of the list, by name ---------------------------------------------------------
CASES = {
    "non-UTF-8 CSV": ({"m.csv": b"m1,m2,m3\n0,0,\xe9\n"},
                      ["fk", "--params", "{d}/p.json", "--motors", "{d}/m.csv", "--out",
                       "{d}/o.csv"], "not UTF-8"),
    "non-UTF-8 params": ({"q.json": NOMINAL.replace(b'"schema"', b'"sch\xe9ma"')},
                         ["export", "--params", "{d}/q.json", "--format", "json", "--out",
                          "{d}/e.json"], "not UTF-8"),
    "sidecar sigma_mm 0": ({"d.csv": STATIC_3D, "d.json": b'{"sigma_mm": 0}'},
                           ["calibrate", "{d}/d.csv", "--out", "{d}/c.json"], "sigma_mm"),
    "sidecar sigma_mm text": ({"d.csv": STATIC_3D, "d.json": b'{"sigma_mm": "abc"}'},
                              ["calibrate", "{d}/d.csv", "--out", "{d}/c.json"], "sigma_mm"),
    "sidecar sigma_mm negative": ({"d.csv": STATIC_3D, "d.json": b'{"sigma_mm": -1}'},
                                  ["calibrate", "{d}/d.csv", "--out", "{d}/c.json"],
                                  "sigma_mm"),
    "1e300 reading": ({"m.csv": b"m1,m2,m3\n1e300,0,0\n"},
                      ["simulate", "--pose-list", "{d}/m.csv", "--out", "{d}/s.csv"],
                      "outside the motor limits"),
    "extra value in a row": ({"m.csv": b"m1,m2,m3\n0,0,0,7\n"},
                             ["fk", "--params", "{d}/p.json", "--motors", "{d}/m.csv",
                              "--out", "{d}/o.csv"], "too many values"),
    "export over its own input": ({}, ["export", "--params", "{d}/p.json", "--format", "c",
                                       "--out", "{d}/p.json"], "would overwrite the input"),
    "calibrate over its sidecar": ({"d.csv": STATIC_3D, "d.json": STATIC_META},
                                   ["calibrate", "{d}/d.csv", "--out", "{d}/d.json"],
                                   "would overwrite the input"),
    "fk --out a directory": ({"m.csv": MOTORS},
                             ["fk", "--params", "{d}/p.json", "--motors", "{d}/m.csv", "--out",
                              "{d}"], "is a directory"),
    "malformed backlash": ({"q.json": json.dumps({**json.loads(NOMINAL),
                                                  "backlash": {"m1": "x"}}).encode()},
                           ["run-path", "--params", "{d}/q.json", "--backend", "sim",
                            "--trials", "1", "--out", "{d}/run"], "backlash"),
    "speed beyond the motors": ({}, ["run-path", "--params", "{d}/p.json", "--speed", "1e6",
                                     "--backend", "sim", "--out", "{d}/run"], "at most"),
    "output inside a file": ({"m.csv": MOTORS},
                             ["fk", "--params", "{d}/p.json", "--motors", "{d}/m.csv", "--out",
                              "{d}/m.csv/o.csv"], "is a file"),
    "a bus that cannot open": ({}, ["run-path", "--params", "{d}/p.json", "--backend", "can",
                                    "--interface", "udp_multicast", "--channel", "not-an-ip",
                                    "--trials", "1", "--out", "{d}/run"],
                               "cannot open CAN interface"),
    "trajectory speed beyond the motors": ({}, ["simulate", "--kind", "trajectory",
                                                "--params", "{d}/p.json", "--path", "step",
                                                "--speed", "1e6", "--out", "{d}/t.csv"],
                                           "at most"),
    "semicolon CSV with a bad cell": ({"m.csv": b"m1;m2;m3\n0;0;x\n"},
                                      ["fk", "--params", "{d}/p.json", "--motors", "{d}/m.csv",
                                       "--out", "{d}/o.csv"], "line 2, column 'm3'"),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_listed_case(capsys, name):
    files, argv, needle = CASES[name]
    work = Path(tempfile.mkdtemp(prefix="spf-case-"))
    try:
        (work / "p.json").write_bytes(NOMINAL)
        for f, content in files.items():
            (work / f).write_bytes(content)
        before = sorted(p.name for p in work.iterdir())
        capsys.readouterr()
        rc = main([a.format(d=work) for a in argv])
        err = capsys.readouterr().err.strip()
        assert rc == 1 and len(err.splitlines()) == 1 and needle in err, err
        assert sorted(p.name for p in work.iterdir()) == before
    finally:
        shutil.rmtree(work, ignore_errors=True)

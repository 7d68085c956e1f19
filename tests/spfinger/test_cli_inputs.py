"""What a lab gets wrong in its inputs, each refused with one line naming the file, the key
or option and the value, exit 1, and nothing written; and outputs that are special files
written into, never replaced."""

from __future__ import annotations

import json
import os
import stat

import pytest

from spfinger.cli import main
from spfinger.datasets import shipped_dataset
from spfinger.kinematics import nominal_params


def _nominal_dict() -> dict:
    return nominal_params().to_dict()


def _run(capsys, argv: list[str]) -> tuple[int, str]:
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return code, err[-1] if err else ""


def _fk_with(tmp_path, capsys, text: str) -> tuple[int, str]:
    params = tmp_path / "p.json"
    params.write_text(text)
    motors = tmp_path / "m.csv"
    motors.write_text("m1,m2,m3\n0,-5,-3\n")
    out = tmp_path / "out.csv"
    code, line = _run(capsys, ["fk", "--params", str(params), "--motors", str(motors),
                               "--out", str(out)])
    assert not out.exists()
    return code, line


def test_m1_limits_in_degrees_are_refused(tmp_path, capsys):
    d = _nominal_dict()
    d["motors"]["limits"][0] = [-20.0, 20.0]
    code, line = _fk_with(tmp_path, capsys, json.dumps(d))
    assert code == 1
    assert "motors.limits[0]" in line and "degrees?" in line and "0.3491 rad" in line


def test_a_typo_in_a_geometry_key_is_named_not_dropped(tmp_path, capsys):
    d = _nominal_dict()
    d["geometry"]["Gl"] = d["geometry"]["GI"]
    code, line = _fk_with(tmp_path, capsys, json.dumps(d))
    assert code == 1 and "geometry.Gl" in line and "did you mean 'GI'" in line


def test_motor_units_other_than_the_files_are_refused(tmp_path, capsys):
    d = _nominal_dict()
    d["motors"]["units"] = {"m1": "deg", "m2": "mm", "m3": "mm"}
    code, line = _fk_with(tmp_path, capsys, json.dumps(d))
    assert code == 1 and "motors.units" in line


def test_a_duplicate_json_key_is_named_with_its_line(tmp_path, capsys):
    text = json.dumps(_nominal_dict(), indent=2)
    # l2 given a second time, further down: json.loads would keep the last silently
    text = text.replace('"l3":', '"l2": 70.0,\n    "l3":', 1)
    line_no = text[: text.index('"l2": 70.0')].count("\n") + 1
    code, line = _fk_with(tmp_path, capsys, text)
    assert code == 1 and "duplicate key" in line and f"line {line_no}" in line
    assert "l2" in line


def test_a_duplicate_yaml_key_in_the_drive_configuration_is_named(tmp_path, capsys):
    cfg = tmp_path / "drives.yaml"
    cfg.write_text("period_s: 0.01\nbitrate: 250000\nperiod_s: 0.02\n")
    code, line = _run(capsys, ["can-check", "--drives", str(cfg)])
    assert code == 1 and f"{cfg}, line 3" in line and "duplicate key" in line


def test_a_parameter_file_from_a_newer_spfinger_is_refused(tmp_path, capsys):
    d = _nominal_dict()
    d["schema"] = "spfinger.params/3"
    code, line = _fk_with(tmp_path, capsys, json.dumps(d))
    assert code == 1 and "newer spfinger" in line and "spfinger.params/3" in line


def test_a_dataset_from_a_newer_spfinger_is_refused(tmp_path, capsys):
    src = shipped_dataset("static_3d.csv")
    (tmp_path / "d.csv").write_bytes(open(src, "rb").read())
    meta = json.loads(open(str(src)[:-4] + ".json").read())
    meta["schema"] = "spfinger.dataset/2"
    (tmp_path / "d.json").write_text(json.dumps(meta))
    out = tmp_path / "cal.json"
    code, line = _run(capsys, ["calibrate", str(tmp_path / "d.csv"), "--folds", "0",
                               "--out", str(out)])
    assert code == 1 and "d.json" in line and "newer spfinger" in line
    assert not out.exists()


def test_validation_equal_to_the_training_data_is_refused(tmp_path, capsys):
    src = shipped_dataset("static_3d.csv")
    copy = tmp_path / "copy.csv"
    copy.write_bytes(open(src, "rb").read())
    out = tmp_path / "cal.json"
    code, line = _run(capsys, ["calibrate", str(src), "--validate", str(copy),
                               "--out", str(out)])
    assert code == 1 and "--validate" in line and "is the training dataset" in line
    assert not out.exists()


def test_a_motive_csv_given_as_c3d_is_named_as_such(tmp_path, capsys):
    take = tmp_path / "take.csv"
    take.write_text("Format Version,1.23,Take Name,t1\n\nType,Marker\n")
    log = tmp_path / "log.csv"
    log.write_text("pose\n")
    code, line = _run(capsys, ["import", str(take), "--from", "c3d", "--motor-log",
                               str(log), "--out", str(tmp_path / "d.csv")])
    assert code == 1 and "not a C3D file" in line and "--from motive?" in line


@pytest.mark.parametrize("seed", ["5000,5000", "-10,20"])
def test_a_seed_pixel_off_the_frame_is_refused(tmp_path, capsys, seed):
    import cv2
    import numpy as np

    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    for _ in range(3):
        w.write(np.full((48, 64, 3), 200, np.uint8))
    w.release()
    out = tmp_path / "t.csv"
    code, line = _run(capsys, ["track", str(video), "--plane", "flexion", "--seed-px", seed,
                               "--out", str(out)])
    assert code == 1 and "--seed-px" in line and "outside the 64×48 px frame" in line
    assert seed in line and not out.exists()


def test_an_unwritable_output_is_found_before_any_work(tmp_path, capsys, monkeypatch):
    import spfinger.calib.pipeline

    def no_fit(*args, **kwargs):
        raise AssertionError("the fit ran before the output was checked")

    monkeypatch.setattr(spfinger.calib.pipeline, "calibrate", no_fit)
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o500)
    if os.access(ro, os.W_OK) and os.geteuid() == 0:
        # root writes anywhere: a read-only file system is the case that stops root
        if os.path.isdir("/proc/sys"):
            target = "/proc/sys/spfinger-out/cal.json"
        else:
            pytest.skip("no read-only place to write to")
    else:
        target = str(ro / "cal.json")
    code, line = _run(capsys, ["calibrate", str(shipped_dataset("static_3d.csv")),
                               "--out", target])
    assert code == 1 and "cannot write here" in line and target in line


def test_special_files_are_written_into_not_replaced(tmp_path, capsys):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    import threading

    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(open(fifo, "rb").read()))
    reader.start()
    assert main(["params", "nominal", "--out", str(fifo)]) == 0
    reader.join(30)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)             # still a FIFO
    assert json.loads(got[0])["schema"].startswith("spfinger.params/")
    # a character device: /dev/null stays a device, /dev/full says it is full
    assert main(["params", "nominal", "--out", "/dev/null"]) == 0
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    if os.path.exists("/dev/full"):
        code, line = _run(capsys, ["params", "nominal", "--out", "/dev/full"])
        assert code == 1 and "/dev/full" in line and "space" in line
        assert stat.S_ISCHR(os.stat("/dev/full").st_mode)


def test_a_link_to_a_plain_file_is_written_through(tmp_path):
    real = tmp_path / "real.json"
    real.write_text("{}")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    assert main(["params", "nominal", "--out", str(link)]) == 0
    assert link.is_symlink() and json.loads(real.read_text())["geometry"]


def test_an_output_to_stdout_gets_the_output_alone(tmp_path):
    """`--out /dev/stdout` redirected to a file or a pipe: the file is the output from its
    start (the command's own messages on stderr), and /dev/stdout stays a link."""
    import subprocess
    import sys

    with open(tmp_path / "out.json", "w") as fh:
        run = subprocess.run([sys.executable, "-m", "spfinger.cli", "params", "nominal",
                              "--out", "/dev/stdout"], stdout=fh, stderr=subprocess.PIPE,
                             text=True, timeout=120)
    assert run.returncode == 0 and "wrote /dev/stdout" in run.stderr
    assert json.loads((tmp_path / "out.json").read_text())["geometry"]
    piped = subprocess.run([sys.executable, "-m", "spfinger.cli", "params", "nominal", "--out",
                            "/dev/stdout"], capture_output=True, text=True, timeout=120)
    assert json.loads(piped.stdout)["motors"] and os.path.islink("/dev/stdout")

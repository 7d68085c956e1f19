"""`spfinger demo`, the README's main job, runs and writes what it says."""

from __future__ import annotations

import json

from spfinger.cli import main


def test_demo(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "calibrated" in out and "Cramér–Rao floor" in out
    for f in ("nominal.json", "calibrated.json", "cameras.json", "spfinger_params.h",
              "report/report.json"):
        assert (tmp_path / f).stat().st_size > 0
    m = json.loads((tmp_path / "run_calibrated" / "metrics.json").read_text())["combined"]
    # the tracks were straightened by the cameras' own calibration, and the calibrated
    # finger (geometry, backlash and the identified drives) meets the targets
    assert m["alignment"]["camera_rotation_from"].endswith("cameras.json")
    assert m["true"]["traj_max_mm"] < 0.3 and m["true"]["start_end_mm"] < 0.05
    assert m["traj_max_mm"] < m["true"]["traj_max_mm"] + 3 * m["traj_max_sigma_mm"]
    cal = json.loads((tmp_path / "calibrated.json").read_text())
    assert len(cal["drives"]["tau_s"]) == 3 and cal["drives"]["tau_s"][0] > 0.03

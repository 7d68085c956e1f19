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
    # with the cameras' calibrated rotation the camera measures what the true tip did (the
    # default truth's flexion camera is 0.95° askew: uncorrected, +0.3 mm on the square)
    assert abs(m["traj_max_mm"] - m["true"]["traj_max_mm"]) < 0.1
    assert m["true"]["traj_max_mm"] < 0.35 and m["start_end_mm"] < 0.05

"""simulate → calibrate → export → run-path over the virtual CAN bus: calibration pays."""

from __future__ import annotations

import json

from spfinger.cli import main


def test_calibrated_run_beats_nominal(tmp_path):
    truth, data, cal = tmp_path / "truth.json", tmp_path / "d.csv", tmp_path / "cal.json"
    assert main(["simulate", "--kind", "3d", "--poses", "60", "--truth-seed", "77",
                 "--truth-out", str(truth), "--approach", "below", "--out", str(data)]) == 0
    assert main(["calibrate", str(data), "--out", str(cal), "--folds", "0", "--quiet"]) == 0
    exported = tmp_path / "exported.json"
    assert main(["export", "--params", str(cal), "--format", "json", "--out", str(exported)]) == 0
    results = {}
    for label, params in (("nominal", []), ("calibrated", ["--params", str(exported)])):
        out = tmp_path / label
        assert main(["run-path", *params, "--path", "square", "--plane", "flexion",
                     "--trials", "1", "--planner", "follow", "--backend", "can",
                     "--truth", str(truth), "--out", str(out)]) == 0
        results[label] = json.loads((out / "metrics.json").read_text())["combined"]
        assert (out / "trials.png").stat().st_size > 0
        assert (out / "trial1_track.csv").exists() and (out / "trial1_log.csv").exists()
    nom, calib = results["nominal"], results["calibrated"]
    # the true tip, and the camera the paper's way: both must show the gain
    assert calib["true"]["traj_max_mm"] < 0.5 * nom["true"]["traj_max_mm"]
    assert calib["traj_max_mm"] < nom["traj_max_mm"]
    assert calib["params"] == "calibrated" and nom["params"] == "nominal"

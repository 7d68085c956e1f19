"""`spfinger score` and `spfinger repeatability`: the file contracts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spfinger.cli import main

ROOT = Path(__file__).resolve().parents[2]
KEYS = {"path", "plane", "params", "planner", "trials", "traj_max_mm", "traj_max_sigma_mm",
        "path_max_mm", "path_max_sigma_mm", "start_end_mm", "start_end_sigma_mm"}


def test_score_the_shipped_track(tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["score", str(ROOT / "datasets" / "flexion_square_trajectory.csv"),
                 "--out", str(out)]) == 0
    m = json.loads(out.read_text())
    # the shipped run is the paper's planner with nominal parameters: millimetres off
    assert 0.5 < m["traj_max_mm"] < 5.0 and m["start_end_mm"] is not None
    assert m["traj_max_sigma_mm"] > 0 and "traj" in capsys.readouterr().out


def test_repeatability_contract(tmp_path, capsys):
    cal = tmp_path / "cal.json"
    assert main(["calibrate", str(ROOT / "datasets" / "static_3d.csv"), "--out", str(cal),
                 "--folds", "0", "--quiet"]) == 0
    out = tmp_path / "rep"
    assert main(["repeatability", "--calibrated", str(cal), "--planners", "follow",
                 "--trials", "1", "--out", str(out)]) == 0
    rows = json.loads((out / "summary.json").read_text())
    assert len(rows) == 6 * 2
    for r in rows:
        assert KEYS <= set(r)
        assert (r["start_end_mm"] is None) == (r["path"] == "step")
    text = capsys.readouterr().out
    assert "Table I" in text and "Table III" in text and "1.46" in text
    by = {(r["path"], r["plane"], r["params"]): r for r in rows}
    for plane in ("flexion", "abduction"):
        assert by[("square", plane, "calibrated")]["true"]["traj_max_mm"] < \
            by[("square", plane, "nominal")]["true"]["traj_max_mm"]


def test_run_path_on_drives_in_another_process_without_camera(tmp_path, capsys, multicast,
                                                              patient_drives):
    """Hardware-like: the CAN backend on udp_multicast, nothing to film: the logs are
    written and the user is told how to score tracks later."""
    import subprocess
    import sys

    ch, port = multicast
    proc = subprocess.Popen([sys.executable, "-m", "spfinger.cli", "sim-drives", "--interface",
                             "udp_multicast", "--channel", ch, "--bus-kwargs", f"port={port}",
                             "--seconds", "60"],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        out = tmp_path / "run"
        assert main(["run-path", "--path", "step", "--trials", "1", "--backend", "can",
                     "--interface", "udp_multicast", "--channel", ch, "--bus-kwargs",
                     f"port={port}", "--drives", patient_drives, "--out", str(out)]) == 0
        m = json.loads((out / "metrics.json").read_text())
        assert m["combined"]["trials"] == 0 and m["combined"]["traj_max_mm"] is None
        # drives in another process run on wall-clock time: the loop is paced to 10 ms
        loop = m["control_loop"]["per_trial"][0]
        assert loop["paced"] is True and loop["cycles"] > 100
        # paced: never faster than the period (a loaded host can only make it slower)
        assert 0.0 < loop["rate_hz"] < 101.0, loop
        assert (out / "trial1_log.csv").stat().st_size > 0
        assert "spfinger score" in capsys.readouterr().out
    finally:
        proc.terminate()
        proc.wait(10)


def test_tables_from_tracks_group_and_combine_trials(tmp_path, capsys):
    from spfinger.planners.metrics import combine

    for trial, seed in ((1, 1), (2, 2)):
        assert main(["simulate", "--kind", "trajectory", "--path", "step", "--plane",
                     "flexion", "--trial", str(trial), "--seed", str(seed), "--out",
                     str(tmp_path / f"step{trial}.csv")]) == 0
    assert main(["simulate", "--kind", "trajectory", "--path", "square", "--plane",
                 "abduction", "--planner", "follow", "--out", str(tmp_path / "sq.csv")]) == 0
    singles = []
    for trial in (1, 2):
        assert main(["score", str(tmp_path / f"step{trial}.csv"), "--out",
                     str(tmp_path / f"m{trial}.json")]) == 0
        singles.append(json.loads((tmp_path / f"m{trial}.json").read_text()))
    # a run's own motor log beside the tracks: the glob matches it too, and it is skipped
    (tmp_path / "trial1_log.csv").write_text("t,m1,m2,m3\n0,0,0,0\n")
    capsys.readouterr()
    assert main(["tables", "--tracks", str(tmp_path / "*.csv"), "--out",
                 str(tmp_path / "tables")]) == 0
    captured = capsys.readouterr()
    text = captured.out
    assert "skipped 1 files that are not tracks" in captured.err
    rows = json.loads((tmp_path / "tables" / "summary.json").read_text())
    by = {(r["path"], r["plane"], r["params"], r["planner"]): r for r in rows}
    assert set(by) == {("step", "flexion", "nominal", "paper"),
                       ("square", "abduction", "nominal", "follow")}
    step = by[("step", "flexion", "nominal", "paper")]
    assert step["trials"] == 2 and step["start_end_mm"] is None
    x, s = combine(np.array([m["traj_max_mm"] for m in singles]),
                   np.array([m["traj_max_sigma_mm"] for m in singles]))
    assert step["traj_max_mm"] == pytest.approx(x) and step["traj_max_sigma_mm"] == \
        pytest.approx(s)
    # the trials' own scatter beside the propagated σ
    sd = float(np.std([m["traj_max_mm"] for m in singles], ddof=1))
    assert step["traj_max_spread_mm"] == pytest.approx(sd) and f"sd {sd:4.2f}" in text
    assert by[("square", "abduction", "nominal", "follow")]["traj_max_spread_mm"] is None
    assert "Table I" in text and "flexion step" in text and "nom/paper" in text


def test_an_aborted_run_keeps_its_finished_trials_marked_incomplete(tmp_path, capsys,
                                                                   monkeypatch):
    import spfinger.workflows

    real = spfinger.workflows.run_trial
    calls = []

    def second_interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(spfinger.workflows, "run_trial", second_interrupted)
    out = tmp_path / "run"
    assert main(["run-path", "--path", "step", "--trials", "3", "--backend", "sim",
                 "--no-plots", "--out", str(out)]) == 130
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "interrupted; kept" in err and "1 of 3 trials" in err
    assert (out / "trial1_log.csv").stat().st_size > 0
    assert not (out / "trial2_log.csv").exists() and not (out / "metrics.json").exists()
    marker = json.loads((out / "INCOMPLETE.json").read_text())
    assert marker["trials_done"] == [1] and marker["trials_asked"] == 3
    # run again to the end: complete, and no longer marked
    monkeypatch.setattr(spfinger.workflows, "run_trial", real)
    assert main(["run-path", "--path", "step", "--trials", "1", "--backend", "sim",
                 "--no-plots", "--out", str(out)]) == 0
    assert not (out / "INCOMPLETE.json").exists() and (out / "metrics.json").exists()

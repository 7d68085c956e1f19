"""Ctrl-C (or any failure) part-way through a command leaves nothing behind."""

from __future__ import annotations

import pytest

from spfinger.cli import main
from spfinger.datasets import shipped_dataset


def _interrupt(*_args, **_kwargs):
    raise KeyboardInterrupt


@pytest.mark.parametrize("target,argv", [
    # after the report (plots included) is written, while the parameter file is written
    ("spfinger.calib.export.export_params",
     ["calibrate", str(shipped_dataset("static_3d.csv")), "--folds", "0", "--quiet",
      "--out", "{d}/new/cal.json", "--report", "{d}/new/report"]),
    # after the dataset and its sidecar, at the truth
    ("spfinger.kinematics.save_params",
     ["simulate", "--poses", "5", "--truth-out", "{d}/t/truth.json", "--out", "{d}/t/d.csv"]),
])
def test_interrupt_leaves_nothing(tmp_path, monkeypatch, capsys, target, argv):
    module, name = target.rsplit(".", 1)
    monkeypatch.setattr(module + "." + name, _interrupt)
    rc = main([a.format(d=tmp_path) for a in argv])
    err = capsys.readouterr().err
    assert rc == 130 and "interrupted; nothing was written" in err
    assert list(tmp_path.iterdir()) == []


def test_an_interrupted_run_keeps_its_trials_marked_and_nothing_half_written(
        tmp_path, monkeypatch, capsys):
    """run-path interrupted at the plot, after both trials: their logs are what it keeps
    (named in the line, marked incomplete); the study's other files and every temporary
    are gone."""
    monkeypatch.setattr("spfinger.studies.plot_trials", _interrupt)
    out = tmp_path / "runs" / "run"
    rc = main(["run-path", "--path", "step", "--trials", "2", "--backend", "sim", "--dwell",
               "0", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 130 and "interrupted; kept" in err and "2 of 2 trials' logs" in err
    assert sorted(p.name for p in out.iterdir()) == ["INCOMPLETE.json", "trial1_log.csv",
                                                     "trial2_log.csv"]


def test_output_into_an_existing_folder_keeps_what_was_there(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["run-path", "--path", "step", "--trials", "1", "--backend", "sim",
                 "--dwell", "0", "--no-plots", "--out", str(out)]) == 0
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "metrics.json").exists() and not (out / "trials.png").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]

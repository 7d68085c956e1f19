"""`spfinger demo`, the README's main job, runs and writes what it says."""

from __future__ import annotations

from spfinger.cli import main


def test_demo(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "calibrated" in out and "Cramér–Rao floor" in out
    for f in ("nominal.json", "calibrated.json", "spfinger_params.h", "report/report.json"):
        assert (tmp_path / f).stat().st_size > 0

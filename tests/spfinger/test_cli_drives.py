"""`spfinger identify-drives` writes a drive model that run-path then uses."""

from __future__ import annotations

import json

import pytest

from spfinger.cli import main
from spfinger.kinematics import load_params
from spfinger.planners.task import drives_of


def test_identify_drives_on_the_simulator(tmp_path, capsys):
    out = tmp_path / "p.json"
    assert main(["params", "nominal", "--out", str(tmp_path / "n.json")]) == 0
    assert main(["identify-drives", "--params", str(tmp_path / "n.json"), "--backend", "sim",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "m1" in text and "tau" in text
    dm = drives_of(load_params(out))
    assert dm is not None and 0.05 < dm.tau_s[0] < 0.07 and 0.88 < dm.velocity_gain[0] < 0.92
    d = json.loads(out.read_text())
    assert d["drives"]["identified_from"].startswith("spfinger identify-drives, sim")


def test_identify_drives_bad_arguments(tmp_path, capsys):
    assert main(["params", "nominal", "--out", str(tmp_path / "n.json")]) == 0
    out = tmp_path / "p.json"
    with pytest.raises(SystemExit) as exc:   # a usage error: argparse's exit 2
        main(["identify-drives", "--params", str(tmp_path / "n.json"), "--fraction", "3",
              "--backend", "sim", "--out", str(out)])
    assert exc.value.code == 2
    assert "--fraction" in capsys.readouterr().err and not out.exists()

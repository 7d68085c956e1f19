"""The README stays true: its set-up lines, its command list and its Python example."""

from __future__ import annotations

import re
import runpy
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_first_lines_are_the_two_commands_and_ci_runs_the_second():
    block = README.split("```")[1].strip().splitlines()
    assert block[0].endswith("spfinger demo") and block[1].endswith("python -m pytest")
    ci = (ROOT / ".ci" / "run").read_text()
    assert "-m pytest" in ci and "pip install -e '.[test]'" in ci


def test_every_command_is_listed():
    from spfinger.cli import build_parser

    sub = next(a for a in build_parser()._actions if hasattr(a, "choices") and a.choices)
    for name in sub.choices:
        assert f"spfinger {name}" in README, name


def test_python_example_runs(tmp_path, monkeypatch):
    code = re.search(r"```python\n(.*?)```", README, re.S).group(1)
    code = code.replace("trials=3", "trials=1")       # one trial shows it runs
    script = tmp_path / "example.py"
    script.write_text(code)
    monkeypatch.chdir(tmp_path)
    runpy.run_path(str(script))
    assert (tmp_path / "calibrated.json").exists()
    assert (tmp_path / "run" / "metrics.json").exists()

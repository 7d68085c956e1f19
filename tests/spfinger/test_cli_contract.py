"""The command line's contract: every option documented, one spelling per concept."""

from __future__ import annotations

import argparse

import pytest

from spfinger.cli import build_parser, main


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    out = {}
    stack = [("", parser)]
    while stack:
        prefix, p = stack.pop()
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    out[f"{prefix}{name}"] = sub
                    stack.append((f"{prefix}{name} ", sub))
    return out


COMMANDS = _commands()


def _options(p: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in p._actions if a.help != argparse.SUPPRESS
            and not isinstance(a, argparse._HelpAction | argparse._SubParsersAction)]


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_option_has_help_and_states_its_default(name):
    for a in _options(COMMANDS[name]):
        label = a.option_strings or [a.dest]
        assert a.help and len(a.help) > 8, (name, label)
        if a.option_strings and a.default not in (None, False, [], argparse.SUPPRESS):
            assert "default" in a.help.lower(), (name, label, a.default)


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_one_spelling_of_the_parameter_file(name):
    flags = {s for a in _options(COMMANDS[name]) for s in a.option_strings}
    assert not flags & {"--nominal-params", "--param", "-p"}
    positional = [a.dest for a in _options(COMMANDS[name]) if not a.option_strings]
    assert "params" not in positional, name


def test_limits_flag_is_the_same_opt_out_everywhere():
    for name in ("fk", "ik"):
        flags = {s for a in _options(COMMANDS[name]) for s in a.option_strings}
        assert "--no-limits" in flags and "--check-limits" not in flags


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    for name in COMMANDS:
        if " " not in name:
            assert name in text


@pytest.mark.parametrize("argv,needle", [
    (["run-path", "--speed", "-5", "--out", "X"], "--speed"),
    (["run-path", "--speed", "0", "--out", "X"], "--speed"),
    (["run-path", "--trials", "0", "--out", "X"], "--trials"),
    (["repeatability", "--calibrated", "c.json", "--trials", "0", "--out", "X"], "--trials"),
    (["calibrate", "d.csv", "--folds", "-3", "--out", "X"], "--folds"),
    (["calibrate", "d.csv", "--folds", "1", "--out", "X"], "--folds"),
    (["calibrate", "d.csv", "--f-scale", "nan", "--out", "X"], "--f-scale"),
    (["design-poses", "--poses", "0", "--out", "X"], "--poses"),
    (["simulate", "--poses", "-1", "--out", "X"], "--poses"),
    (["simulate", "--noise-mm", "-0.1", "--out", "X"], "--noise-mm"),
])
def test_bad_numbers_are_usage_errors(tmp_path, capsys, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and len(err.strip().splitlines()) == 1 and needle in err
    assert list(tmp_path.iterdir()) == []


def test_help_needs_no_numpy():
    """Building the parser and --help import no numpy (the names of the drive effects are
    listed in the CLI, and must match the simulator's)."""
    import subprocess
    import sys

    from spfinger.commands.sim_cmds import EFFECT_NAMES
    from spfinger.sim.drive import DriveEffects

    assert EFFECT_NAMES == tuple(DriveEffects.__dataclass_fields__)
    code = ("import sys; from spfinger.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "assert 'numpy' not in sys.modules, 'numpy imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr

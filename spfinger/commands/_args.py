"""Argument types and option groups shared by the commands.

Every numeric option goes through a type here, so a bad value is an argparse usage error
(exit 2, one line) rather than a silent default or a traceback. File options are marked as
inputs (:class:`InPath`) or outputs (:class:`OutPath`): the CLI refuses a command whose
output would overwrite one of its own inputs before anything runs.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "InPath",
    "OutPath",
    "add_can_options",
    "add_nice_option",
    "add_params_option",
    "backend_from",
    "bus_settings",
    "check_outputs_writable",
    "clashing_paths",
    "dwell_seconds",
    "hall_period",
    "in_path",
    "int_at_least",
    "number_in",
    "out_path",
    "params_or_nominal",
    "positive_float",
]


class InPath(str):
    """A path the command reads (a dataset's sidecar counts as read too)."""


class OutPath(str):
    """A path the command writes (a file or a directory)."""


def in_path(text: str) -> InPath:
    return InPath(text)


def out_path(text: str) -> OutPath:
    if not text.strip():
        raise argparse.ArgumentTypeError("an output path cannot be empty")
    return OutPath(text)


def _number(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite (got {text})")
    return v


def positive_float(unit: str = "", maximum: float | None = None, *,
                   allow_zero: bool = False) -> Callable[[str], float]:
    """A type for a finite number > 0 (≥ 0 with ``allow_zero``; and ≤ ``maximum``), with its
    unit in the message."""
    u = f" {unit}" if unit else ""

    def parse(text: str) -> float:
        v = _number(text)
        if allow_zero and v == 0:
            return v
        if not v > 0:
            raise argparse.ArgumentTypeError(f"must be {'>=' if allow_zero else '>'} 0{u} "
                                             f"(got {text})")
        if maximum is not None and v > maximum:
            raise argparse.ArgumentTypeError(f"must be at most {maximum:g}{u} (got {text})")
        return v

    return parse


def int_at_least(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """A type for a whole number ≥ ``lo`` (and ≤ ``hi``)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            rng = f"at least {lo}" if hi is None else f"{lo}-{hi}"
            raise argparse.ArgumentTypeError(f"must be {rng} (got {text})")
        return v

    return parse


def number_in(lo: float, hi: float, what: str, unit: str) -> Callable[[str], float]:
    """A type for a finite number from ``lo`` to ``hi`` (bounds included)."""
    def parse(text: str) -> float:
        v = _number(text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{what} must be {lo:g}-{hi:g} {unit} "
                                             f"(got {text})")
        return v

    return parse


#: ``--dwell``: seconds of rest at the start and end of a filmed path
dwell_seconds = number_in(0.0, 10.0, "dwell", "s")


def hall_period(text: str) -> float | None:
    """``--hall-period``: a period in rad, ``auto`` (the drive units'), or ``off``."""
    from spfinger.drivers.units import FINGER_UNITS

    if text == "off":
        return None
    if text == "auto":
        return FINGER_UNITS[0].hall_period
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"takes a period in rad, auto or off (got {text!r})"
                                         ) from None
    if not 0 < v < 2 * math.pi:
        raise argparse.ArgumentTypeError(f"must be between 0 and 2π rad (got {text})")
    return v


def add_params_option(p: argparse.ArgumentParser, help_text: str, *,
                      required: bool = False, old: tuple[str, ...] = ()) -> None:
    """``--params FILE``: the one spelling of the parameter file across commands.

    ``old`` spellings (earlier releases) still work but are not shown in ``--help``.
    """
    p.add_argument("--params", type=in_path, required=required, metavar="PARAMS.json",
                   help=help_text)
    for flag in old:
        p.add_argument(flag, type=in_path, dest="params", help=argparse.SUPPRESS)


def add_can_options(p: argparse.ArgumentParser) -> None:
    """--backend/--interface/--channel/--bitrate/--bus-kwargs/--drives/--truth: which
    finger to drive, and how."""
    p.add_argument("--backend", choices=("sim", "can"), default="can",
                   help="can: the CAN driver (default; simulated drives on an in-process "
                        "bus); sim: the bare simulator")
    p.add_argument("--interface", default=None,
                   help="python-can interface for --backend can: synchronous (in-process "
                        "simulated drives, each frame delivered at once), virtual "
                        "(in-process, python-can's threaded bus), udp_multicast, pcan, "
                        "socketcan, ... (default: the drive configuration's bus, else "
                        "synchronous)")
    p.add_argument("--channel", default=None,
                   help="python-can channel (default: the drive configuration's, else the "
                        "interface's own default)")
    p.add_argument("--bitrate", type=int_at_least(10_000, 1_000_000), default=None,
                   help="CAN bit rate in bit/s (default: the drive configuration's, "
                        "250000 without one, the MC3001's)")
    p.add_argument("--drives", type=in_path, metavar="DRIVES.yaml",
                   help="drive configuration: bit rate, control period, node ids, units "
                        "and factor group, homing (default: the shipped defaults; see "
                        "docs/drivers.md)")
    p.add_argument("--bus-kwargs", nargs="*", default=[], metavar="KEY=VALUE",
                   help="more python-can bus arguments, e.g. port=43250 for udp_multicast "
                        "(default: the drive configuration's, else none)")
    p.add_argument("--truth", type=in_path,
                   help="the simulated finger's true geometry, a parameter file (default: "
                        "the default truth, the one behind the shipped datasets)")
    add_nice_option(p)


def add_nice_option(p: argparse.ArgumentParser) -> None:
    """``--nice N``: the niceness a paced loop's process runs at."""
    p.add_argument("--nice", type=int_at_least(-20, 19), default=None, metavar="N",
                   help="run this process at niceness N (-20..19; e.g. -10 on a shared "
                        "host, so the control loop's wake-ups preempt busy neighbours; "
                        "needs root or CAP_SYS_NICE, else a warning and the default)")


def backend_from(args: argparse.Namespace) -> Any:
    """The :class:`spfinger.studies.Backend` that :func:`add_can_options` describes."""
    from dataclasses import replace

    from spfinger.drivers.config import load_drive_config
    from spfinger.studies import Backend

    drives = load_drive_config(args.drives)
    if args.bitrate is not None:
        drives = replace(drives, bitrate=args.bitrate)
    interface, channel, kwargs = bus_settings(args, drives)
    return Backend(args.backend, interface, channel, drives.bitrate, kwargs, drives)


def bus_settings(args: argparse.Namespace, drives: Any,
                 default: str = "synchronous") -> tuple[str, str | None, dict[str, Any]]:
    """The adapter to open: the command line's ``--interface`` (with its ``--channel`` and
    ``--bus-kwargs``), else the drive configuration's ``bus`` section, else ``default``;
    ``--channel`` and ``--bus-kwargs`` given alone override the configuration's."""
    from spfinger.drivers.bus import parse_bus_kwargs

    given = parse_bus_kwargs(args.bus_kwargs)
    if args.interface is not None and args.interface != drives.interface:
        return args.interface, args.channel, given
    interface = drives.interface or default
    channel = args.channel if args.channel is not None else drives.channel
    return interface, channel, {**drives.bus_kwargs, **given}


def _paths(value: Any, kind: type) -> list[str]:
    if isinstance(value, kind):
        return [value]
    if isinstance(value, list | tuple):
        return [v for v in value if isinstance(v, kind)]
    return []


def clashing_paths(args: argparse.Namespace) -> tuple[str, str] | None:
    """The first (output, input) pair where writing the output would destroy the input.

    An output clashes with an input when it is the same file, or when it is the sidecar
    (``NAME.json``) of an input ``NAME.csv`` or the other way round. (An output directory
    may hold inputs: outputs are merged into it file by file.)
    """
    ins, outs = [], []
    for v in vars(args).values():
        ins += _paths(v, InPath)
        outs += _paths(v, OutPath)
    for o in outs:
        po = Path(o).resolve()
        for i in ins:
            pi = Path(i).resolve()
            if po in (pi, pi.with_suffix(".json")) or pi == po.with_suffix(".json"):
                return o, i
    return None


def check_outputs_writable(args: argparse.Namespace) -> None:
    """Every output of the command can be written, checked before any work (a read-only
    folder found after an hour's fit loses the hour)."""
    from spfinger.kinematics.fileio import writable_check

    for v in vars(args).values():
        for o in _paths(v, OutPath):
            writable_check(o)


def params_or_nominal(path: str | None) -> Any:
    """The parameter file at ``path``, or the shipped nominal finger when none is given."""
    from spfinger.kinematics import load_params, nominal_params

    return load_params(path) if path else nominal_params()

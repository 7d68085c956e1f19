"""The ``spfinger`` command.

Each command lives in a module of :mod:`spfinger.commands` that defines ``register(sub)``;
registering is cheap (heavy imports happen inside the command's ``run``). Exit codes:
0 success; 1 error (one line on stderr, no output written); 2 usage error (argparse);
3 partial success (the output was written but some rows failed, see its ``error`` column).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator, Sequence
from typing import NoReturn

from spfinger import __version__
from spfinger.commands import COMMAND_MODULES

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_PARTIAL = 3


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors in one line (the usage is one ``--help`` away)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="spfinger",
        description="Calibration and identification toolchain for the 3-DoF linkage-driven "
                    "series-parallel robotic finger.",
        epilog="Run 'spfinger COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"spfinger {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in COMMAND_MODULES:
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code.

    Every failure the toolchain expects (a :class:`SpfingerError`, an operating-system
    error) becomes one line on stderr and exit code 1; usage errors are one line too and
    exit 2;
    Ctrl-C exits 130. Commands stage their outputs, so none of these leaves a file behind,
except what a command keeps on purpose and names in that line (``collect``'s log of the
poses recorded, for ``--resume``).
    """
    parser = build_parser()
    args = parser.parse_args(_joined_pairs(sys.argv[1:] if argv is None else list(argv)))
    # canopen logs what our errors then say in one line (an SDO timed out, a transfer
    # aborted): its lines would only be noise before ours
    import logging

    logging.getLogger("canopen").setLevel(logging.CRITICAL)
    # imported after parsing: --help and usage errors need no numpy
    from spfinger.commands._args import check_outputs_writable, clashing_paths
    from spfinger.kinematics.errors import SpfingerError

    try:
        clash = clashing_paths(args)
        if clash is not None:
            raise SpfingerError(f"the output {clash[0]} would overwrite the input {clash[1]}; "
                                "choose another output path")
        check_outputs_writable(args)
        if getattr(args, "nice", None) is not None:
            from spfinger.drivers.priority import raise_priority

            _, note = raise_priority(args.nice)
            if note:
                print(f"spfinger {args.command}: warning: {note}", file=sys.stderr)
        with _quiet_numpy(), _messages_off_stdout(args):
            return int(args.func(args) or EXIT_OK)
    except SpfingerError as exc:
        print(f"spfinger {args.command}: error: {_one_line(exc)}{_kept(args)}",
              file=sys.stderr)
        return EXIT_ERROR
    except BrokenPipeError:
        # the reader went away (``spfinger datasets | head -1``): nothing left to say
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_ERROR
    except OSError as exc:
        where = f" {exc.filename}:" if getattr(exc, "filename", None) else ""
        print(f"spfinger {args.command}: error:{where} {exc.strerror or exc}{_kept(args)}",
              file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        kept = _kept(args)
        print(f"spfinger {args.command}: interrupted"
              f"{kept if kept else '; nothing was written'}", file=sys.stderr)
        return 130


#: options that take "A,B": argparse reads a value such as "-10,20" as an option of its own
_PAIR_OPTIONS = ("--seed-px", "--rest-frames")


def _joined_pairs(argv: list[str]) -> list[str]:
    """``--seed-px -10,20`` as ``--seed-px=-10,20``, so that its value reaches the
    option's own check (argparse would say "expected one argument")."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if a in _PAIR_OPTIONS and nxt[:1] == "-" and nxt[1:2].isdigit():
            out.append(f"{a}={nxt}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _kept(args: argparse.Namespace) -> str:
    """What a failed command kept on purpose (``args.kept``: a command that writes as it
    goes, such as ``collect``, lists what a resumed run carries on from), as the end of
    its one line."""
    kept = getattr(args, "kept", None)
    return f"; kept {', '.join(kept)}" if kept else ""


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


@contextlib.contextmanager
def _messages_off_stdout(args: argparse.Namespace) -> Iterator[None]:
    """An output that is the standard output itself (``--out /dev/stdout``, or a path that
    is the same file): the command's messages go to stderr, so that what a pipe or a
    redirection receives is the output alone, written from its start."""
    import os

    from spfinger.commands._args import OutPath

    try:
        ours = os.fstat(sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):     # (no real stdout: captured)
        yield
        return
    for v in vars(args).values():
        for o in [v] if isinstance(v, OutPath) else []:
            try:
                st = os.stat(o)
            except OSError:
                continue
            if (st.st_dev, st.st_ino) == (ours.st_dev, ours.st_ino):
                with contextlib.redirect_stdout(sys.stderr):
                    yield
                return
    yield


@contextlib.contextmanager
def _quiet_numpy() -> Iterator[None]:
    """Floating-point warnings never reach the user: every value a command reports is
    validated (a loop that cannot close is an error with a message, not an overflow)."""
    import warnings

    import numpy as np

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


if __name__ == "__main__":
    raise SystemExit(main())

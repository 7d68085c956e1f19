"""``spfinger sim-lab``: the simulated lab, each device a process of its own.

``up`` starts the simulated drives (``sim-drives --world``) in the background and returns
once they listen; ``record tracker|camera`` starts a simulated device recording and returns
once it records; ``stop tracker|camera`` ends the recording and returns once the device
has written its file; ``down`` stops the drives. Everything a lab session does between
those calls (``collect``, ``run-path``, ``identify-drives``, ``can-check``) runs against
them exactly as against real drives and devices, through the bus of the drive
configuration.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from spfinger.commands._args import in_path, number_in, out_path, positive_float

DEVICES = ("tracker", "camera")


def register(sub: Any) -> None:
    p = sub.add_parser(
        "sim-lab", help="the simulated lab: drives, a tracker and a camera in processes of "
                        "their own",
        description="Rehearse a lab session without hardware. 'up' starts the simulated "
                    "drives on the drive configuration's bus and returns once they "
                    "listen; 'record tracker|camera' starts a simulated tracker (a take: "
                    "generic, Motive or C3D) or camera (a video of the prism) and returns "
                    "once it records; 'stop tracker|camera' ends that recording and returns "
                    "once its file is written; 'down' stops the drives. Each runs in its "
                    "own process on the wall clock; the lab's state (pids, logs, the true "
                    "motion the devices film) lives in --dir.")
    lab = p.add_subparsers(dest="action", metavar="ACTION", required=True)

    up = lab.add_parser("up", help="start the simulated drives in the background",
                        description="Start 'spfinger sim-drives' for the drive "
                                    "configuration's bus in the background, writing the "
                                    "true motion to DIR/world.csv; return once it listens.")
    _dir_option(up)
    up.add_argument("--drives", type=in_path, metavar="DRIVES.yaml",
                    help="drive configuration (its bus section: the adapter every other "
                         "command uses too)")
    up.add_argument("--truth", type=in_path, help="the simulated finger's true geometry "
                                                  "(default: the default truth)")
    up.add_argument("--ideal", action="store_true", help="ideal drives (default: the "
                                                         "simulator's drive effects)")
    up.set_defaults(func=run_up)

    down = lab.add_parser("down", help="stop the simulated drives")
    _dir_option(down)
    down.set_defaults(func=run_down)

    rec = lab.add_parser("record", help="start a simulated device's recording",
                         description="Start the simulated tracker or camera; it films the "
                                     "fingertip from now until 'spfinger sim-lab stop'.")
    rec.add_argument("device", choices=DEVICES, help="tracker (a take) or camera (a video)")
    _dir_option(rec)
    _device_options(rec)
    rec.set_defaults(func=run_record)

    stop = lab.add_parser("stop", help="end a simulated device's recording (it writes its "
                                       "file)")
    stop.add_argument("device", choices=DEVICES, help="the device whose recording ends")
    _dir_option(stop)
    stop.set_defaults(func=run_stop)

    dev = lab.add_parser("_device", help=argparse.SUPPRESS)
    dev.add_argument("device", choices=DEVICES, help="which device this process is")
    _dir_option(dev)
    _device_options(dev)
    dev.set_defaults(func=run_device)


def _dir_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dir", default="lab", metavar="DIR",
                   help="the lab's folder: pids, logs, the world file (default lab)")


def _device_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=out_path, required=True, metavar="FILE",
                   help="the take (tracker) or the video (camera) written at 'stop'")
    p.add_argument("--format", choices=("generic", "motive", "c3d"), default="motive",
                   help="tracker: the take's format (default motive)")
    p.add_argument("--rate", type=positive_float("Hz", 2000.0), default=120.0,
                   help="tracker: frame rate (default 120 Hz)")
    p.add_argument("--sigma-mm", type=number_in(0.0, 10.0, "--sigma-mm", "mm"),
                   default=0.1, help="tracker: marker noise per coordinate (default 0.1 mm)")
    p.add_argument("--clock-offset", type=number_in(-1e4, 1e4, "--clock-offset", "s"),
                   default=12.5, help="tracker: its clock at the recording's start "
                                      "(default 12.5 s)")
    p.add_argument("--drift-ppm", type=number_in(-1e4, 1e4, "--drift-ppm", "ppm"),
                   default=20.0, help="tracker: its clock's drift (default 20 ppm)")
    p.add_argument("--plane", choices=("flexion", "abduction"), default="flexion",
                   help="camera: the plane it films (default flexion)")
    p.add_argument("--fps", type=positive_float("Hz", 1000.0), default=30.0,
                   help="camera: frame rate (default 30, the paper's)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--seconds", type=positive_float("s", 86_400.0), default=3600.0,
                   help="stop by itself after this long (default 3600 s)")


def _state(lab: str, name: str) -> Path:
    return Path(lab) / name


def _spawn(argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    """A process of its own session (a Ctrl-C of the shell that started it does not reach
    it), its output to ``log``."""
    with open(log, "wb") as fh:
        return subprocess.Popen([sys.executable, "-m", "spfinger.cli", *argv],
                                stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"))


def _await_line(proc: subprocess.Popen[bytes], log: Path, word: str, what: str,
                timeout: float = 120.0) -> None:
    from spfinger.kinematics import SpfingerError

    deadline = time.monotonic() + timeout
    while True:
        text = log.read_text(errors="replace") if log.exists() else ""
        if any(line.strip() == word for line in text.splitlines()):
            return
        if proc.poll() is not None or time.monotonic() > deadline:
            if proc.poll() is None:
                proc.terminate()
            last = (text.strip().splitlines() or ["(no output)"])[-1]
            raise SpfingerError(f"{what} did not start: {last} (log: {log})")
        time.sleep(0.05)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:        # a zombie (our own child not yet reaped) is not alive
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            return fh.read().split(") ")[-1][:1] != "Z"
    except OSError:
        return True


def _pid(lab: str, name: str) -> int:
    from spfinger.kinematics import InputError

    f = _state(lab, f"{name}.pid")
    if not f.exists():
        raise InputError(f"no {name} running in this lab (start it first)", source=str(f))
    return int(f.read_text().strip())


def _end(lab: str, name: str, timeout: float = 300.0) -> None:
    """SIGTERM the lab's ``name`` and wait for it to exit."""
    from spfinger.kinematics import SpfingerError

    pid = _pid(lab, name)
    if _alive(pid):
        os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout
    while _alive(pid):
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            raise SpfingerError(f"the {name} did not stop within {timeout:g} s: killed")
        time.sleep(0.05)
    _state(lab, f"{name}.pid").unlink()


def run_up(args: argparse.Namespace) -> int:
    from spfinger.kinematics import InputError

    lab = Path(args.dir)
    lab.mkdir(parents=True, exist_ok=True)
    pid = _state(args.dir, "drives.pid")
    if pid.exists() and _alive(int(pid.read_text())):
        raise InputError("the lab's drives run already ('spfinger sim-lab down' first)",
                         source=str(pid))
    argv = ["sim-drives", "--world", str(lab / "world.csv")]
    if args.drives:
        argv += ["--drives", args.drives]
    if args.truth:
        argv += ["--truth", args.truth]
    if args.ideal:
        argv += ["--ideal"]
    log = lab / "drives.log"
    proc = _spawn(argv, log)
    pid.write_text(f"{proc.pid}\n")
    _await_line(proc, log, "ready", "the simulated drives")
    print(f"simulated drives up (pid {proc.pid}; log {log})")
    return 0


def run_down(args: argparse.Namespace) -> int:
    for name in DEVICES:
        if _state(args.dir, f"{name}.pid").exists():
            _end(args.dir, name)
    _end(args.dir, "drives")
    print("simulated drives down")
    return 0


def _device_argv(args: argparse.Namespace) -> list[str]:
    return ["sim-lab", "_device", args.device, "--dir", args.dir, "--out", args.out,
            "--format", args.format, "--rate", repr(args.rate), "--sigma-mm",
            repr(args.sigma_mm), f"--clock-offset={args.clock_offset!r}",
            f"--drift-ppm={args.drift_ppm!r}", "--plane", args.plane, "--fps",
            repr(args.fps), "--seed", str(args.seed), "--seconds", repr(args.seconds)]


def run_record(args: argparse.Namespace) -> int:
    from spfinger.kinematics import InputError

    world = _state(args.dir, "world.csv")
    drives = _state(args.dir, "drives.pid")
    if not world.exists() or not drives.exists() or not _alive(int(drives.read_text())):
        # (a world file the drives no longer write would be filmed as a finger at rest)
        raise InputError("no simulated drives running in this lab ('spfinger sim-lab up' "
                         "first)", source=args.dir)
    pid = _state(args.dir, f"{args.device}.pid")
    if pid.exists() and _alive(int(pid.read_text())):
        raise InputError(f"the {args.device} records already ('spfinger sim-lab stop "
                         f"{args.device}' first)", source=str(pid))
    log = _state(args.dir, f"{args.device}.log")
    proc = _spawn(_device_argv(args), log)
    pid.write_text(f"{proc.pid}\n")
    _await_line(proc, log, "recording", f"the simulated {args.device}")
    print(f"simulated {args.device} recording (until 'spfinger sim-lab stop {args.device}')")
    return 0


def run_stop(args: argparse.Namespace) -> int:
    from spfinger.kinematics import SpfingerError

    _end(args.dir, args.device)
    log = _state(args.dir, f"{args.device}.log")
    lines = log.read_text(errors="replace").strip().splitlines() if log.exists() else []
    last = lines[-1] if lines else "(no output)"
    if not last.startswith("wrote "):
        raise SpfingerError(f"the simulated {args.device} failed: {last}")
    print(last)
    return 0


def run_device(args: argparse.Namespace) -> int:
    """The device itself (in the foreground of its own process): record from now until
    SIGTERM/SIGINT or --seconds, then write the file for that span."""
    import threading

    from spfinger.sim.lab import read_world, record_take, record_video

    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    world_file = _state(args.dir, "world.csv")
    t0 = time.time()
    read_world(world_file)                     # the drives are there
    print("recording", flush=True)
    stop.wait(args.seconds)
    t1 = time.time()
    world = read_world(world_file, until=t1)
    if world.t[-1] < t1 - 0.5:
        from spfinger.kinematics import SpfingerError

        raise SpfingerError(f"the simulated drives stopped {t1 - world.t[-1]:.1f} s before "
                            "the recording ended: nothing written")
    if args.device == "tracker":
        n = record_take(world, t0, t1, args.format, args.out, rate=args.rate,
                        sigma_mm=args.sigma_mm, offset_s=args.clock_offset,
                        drift_ppm=args.drift_ppm, seed=args.seed)
        print(f"wrote {args.out} (simulated {args.format} take, {n} frames at "
              f"{args.rate:g} Hz, {t1 - t0:.1f} s)", flush=True)
    else:
        n, side = record_video(world, t0, t1, args.plane, args.out, fps=args.fps,
                               seed=args.seed)
        print(f"wrote {args.out} (simulated {args.plane} camera, {n} frames at "
              f"{args.fps:g} fps, prism side {side:.1f} px)", flush=True)
    return 0

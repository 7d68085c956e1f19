"""Stage "collect" on a finger: visit poses, settle, record the rest windows in a motor log.

The same code drives the simulated finger, the CAN driver on simulated drives and real
drives (anything with the planners' finger interface). For every pose (and repeat, and
approach side) the finger is brought there in position mode, approached from the stated
side, held until its readings are still, then held on for a recording window (its readings
averaged) and a short dwell, and only then moved on: a device that records all the time
sees every pose at rest, and the log says when, on the control loop's clock. A triggered
device is triggered at the start of each window instead (``trigger``).

The log (CSV, rewritten atomically after each pose, so an interrupted run keeps every
pose it finished and ``resume`` carries on from there) has one row per recorded pose:
``pose, repeat, approach, target_m1..3, m1..m3`` (mean readings over the window),
``m1_std..m3_std`` (the readings' standard deviation over the window, in their own
units: rad, mm, mm), ``t_start, t_end`` (the window) and ``t_leave`` (the move on was
commanded), loop clock, s; ``host_start, host_end``: the host's monotonic clock, s;
``can_start, can_end``: the CAN adapter's receive times of the readings at the window's
ends (python-can's timestamps: the adapter's hardware clock where it stamps frames; empty
on the simulator); ``take``: 0 for the first run, one more for each ``resume`` (a device
records a take per run, on its own clock: ``import --take K`` pairs each).
Beside it, ``LOG.trace.csv`` (``LOG.take1.trace.csv`` for take 1, ...) holds every control
cycle's readings of that run (``t,m1,m2,m3``), written when the run ends or stops (not
when it recorded no pose): ``import`` cross-correlates the device's motion with it to find
the device's clock.
"""

from __future__ import annotations

import collections
import csv
import io
import os
import shlex
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from spfinger.kinematics.errors import InputError, SpfingerError
from spfinger.kinematics.fileio import atomic_write_text, read_table

__all__ = ["CollectError", "CollectOptions", "collect", "command_trigger", "prompt_trigger",
           "reach_box", "read_poses", "trace_path", "trigger_from"]

LOG_HEADER = ("pose", "repeat", "approach", "target_m1", "target_m2", "target_m3",
              "m1", "m2", "m3", "m1_std", "m2_std", "m3_std", "t_start", "t_end", "t_leave",
              "host_start", "host_end", "can_start", "can_end", "take")
SIDES = {"direct": (0,), "below": (1,), "above": (-1,), "both": (1, -1)}


class CollectError(SpfingerError, RuntimeError):
    """A pose could not be reached or held; the motors were stopped."""


@dataclass(frozen=True)
class CollectOptions:
    """How each pose is visited.

    Attributes
    ----------
    approach : {"direct", "below", "above", "both"}
        ``below``: every axis arrives from below (first to ``target − delta``); ``both``
        records each pose from both sides (backlash shows).
    repeats : visits of each pose.
    delta : (3,) the pre-approach distance (rad, mm, mm).
    tol : (3,) a reading within this of its target counts as arrived.
    still : (3,) the readings count as still when their range over ``settle_s`` is below.
    settle_s : the readings must be arrived and still this long before the window.
    window_s : the recording window.
    dwell_s : held on after the window before moving (a device sees rest past its end).
    timeout_s : the longest a move may take.
    """

    approach: str = "below"
    repeats: int = 1
    delta: tuple[float, float, float] = (0.02, 0.5, 0.5)
    tol: tuple[float, float, float] = (5e-4, 2e-3, 2e-3)
    still: tuple[float, float, float] = (5e-4, 5e-4, 5e-4)
    settle_s: float = 0.2
    window_s: float = 0.5
    dwell_s: float = 0.3
    timeout_s: float = 10.0

    def __post_init__(self) -> None:
        if self.approach not in SIDES:
            raise InputError(f"approach is one of {', '.join(SIDES)}", column="--approach",
                             value=self.approach)
        if self.repeats < 1:
            raise InputError("at least one repeat", column="--repeats", value=self.repeats)


def read_poses(path: str | os.PathLike[str], limits: np.ndarray) -> np.ndarray:
    """Motor targets (n, 3) from a CSV with m1,m2,m3 (``design-poses`` writes one),
    each checked against the limits (the line of the first one outside named)."""
    cols = read_table(path, ("m1", "m2", "m3"))
    M = np.column_stack([cols["m1"], cols["m2"], cols["m3"]])
    lim = np.asarray(limits, dtype=float)
    out = (M < lim[:, 0] - 1e-9) | (M > lim[:, 1] + 1e-9)
    if out.any():
        i, j = np.argwhere(out)[0]
        raise InputError(f"outside the motor limits [{lim[j, 0]:g}, {lim[j, 1]:g}]",
                         source=os.fspath(path), line=cols.line_of(int(i)),
                         column=f"m{j + 1}", value=float(M[i, j]))
    return M


def _done(log_path: str) -> tuple[list[dict[str, str]], set[tuple[int, int, int]]]:
    if not os.path.exists(log_path):
        return [], set()
    with open(log_path, encoding="utf-8", newline="") as fh:
        rows = list(csv.DictReader(fh))
    if rows and set(LOG_HEADER) - {"take"} - set(rows[0]):
        raise InputError("not a collect log (cannot resume it)", source=log_path)
    for r in rows:                       # (a log of an earlier release has no takes)
        if not r.get("take"):
            r["take"] = "0"
    return rows, {(int(r["pose"]), int(r["repeat"]), int(r["approach"])) for r in rows}


def _write_log(path: str, rows: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=LOG_HEADER, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


class _Mover:
    """Position moves that end when the readings are arrived and still."""

    def __init__(self, finger: Any, opts: CollectOptions) -> None:
        self.finger, self.opts = finger, opts
        self.tol, self.still = np.asarray(opts.tol), np.asarray(opts.still)
        self.t = 0.0
        self.trace: list[tuple[float, float, float, float]] = []

    def cycle(self, target: np.ndarray) -> np.ndarray:
        self.finger.command_positions(target)
        self.t = float(self.finger.sync())
        m = np.asarray(self.finger.read_encoders(), dtype=float)
        self.trace.append((self.t, float(m[0]), float(m[1]), float(m[2])))
        return m

    def settle(self, target: np.ndarray) -> None:
        need = max(int(round(self.opts.settle_s / self.finger.period)), 2)
        t0 = self.t
        recent: collections.deque[np.ndarray] = collections.deque(maxlen=need)
        while True:
            m = self.cycle(target)
            recent.append(m)
            if len(recent) == need:
                r = np.array(recent)
                # arrived, and still: the readings' range over the settle time (a
                # Hall-interpolated axis dithers by a count or two at rest)
                if np.all(np.abs(r - target) <= self.tol) and \
                        np.all(np.ptp(r, axis=0) <= self.still):
                    return
            if self.t - t0 > self.opts.timeout_s:
                raise CollectError(
                    f"the finger did not settle at {np.round(target, 4).tolist()} within "
                    f"{self.opts.timeout_s:g} s (readings {np.round(m, 4).tolist()}): "
                    "motors stopped")

    def hold(self, target: np.ndarray, seconds: float) -> np.ndarray:
        n = max(int(round(seconds / self.finger.period)), 1)
        return np.array([self.cycle(target) for _ in range(n)])


def reach_box(finger: Any, limits: np.ndarray | None, opts: CollectOptions) -> np.ndarray:
    """(3, 2) the box collect keeps its targets in: the motor limits, within the box the
    finger's limit guard lets a position settle in (its ``position_limits``, where it has
    one: the CAN driver stops a motor a margin inside each limit), less the pre-approach
    distance on each side for an approach from a side (so the pre-approach point, too, is
    reachable, and every axis really arrives from that side).

    Raises
    ------
    InputError
        The pre-approach distance leaves no room between the limits.
    """
    box = np.array([[-np.inf, np.inf]] * 3) if limits is None else np.array(limits, float)
    guard = getattr(finger, "position_limits", None)
    if guard is not None:
        g = np.asarray(guard, dtype=float)
        box = np.column_stack([np.maximum(box[:, 0], g[:, 0]), np.minimum(box[:, 1], g[:, 1])])
    d = np.asarray(opts.delta, dtype=float)
    sides = SIDES[opts.approach]
    if 1 in sides:                      # from below: the pre-approach point lies below
        box[:, 0] += d
    if -1 in sides:
        box[:, 1] -= d
    if np.any(box[:, 0] > box[:, 1]):
        j = int(np.argmax(box[:, 0] > box[:, 1]))
        raise InputError("the pre-approach distance leaves no room inside the motor limits",
                         column=f"m{j + 1}", value=float(opts.delta[j]))
    return box


def collect(finger: Any, poses: np.ndarray, log_path: str | os.PathLike[str], *,
            options: CollectOptions | None = None, limits: np.ndarray | None = None,
            trigger: Callable[[int, int, int], None] | None = None, resume: bool = False,
            progress: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Visit every pose, write the motor log (see the module docstring); return its rows.

    Each target is first moved into :func:`reach_box` (a designed pose on a motor limit
    lies where the driver's guard never lets a motor settle, and an approach from below
    needs room below it): the log's ``target_m*`` are the targets visited, and
    ``progress`` says how many poses moved and by how much.

    Parameters
    ----------
    finger : the finger interface (simulated, or the CAN driver, started).
    poses : (n, 3) motor targets.
    limits : (3, 2) no target or pre-approach point goes past them (default: the finger's
        own guard only).
    trigger : called as ``trigger(pose, repeat, approach)`` at the start of each window
        (a camera shot, a digitiser reading); its failure stops the run.
    resume : keep the rows of an existing log and visit only the poses it lacks; the
        log's targets must be these poses' (another poses file is refused).

    Raises
    ------
    CollectError
        A pose not reached in time; any failure stops the motors first.
    InputError
        ``resume`` with a log of other poses.
    """
    opts = options or CollectOptions()
    path = os.fspath(log_path)
    box = reach_box(finger, limits, opts)
    wanted = np.asarray(poses, dtype=float)
    targets = np.clip(wanted, box[:, 0], box[:, 1])
    rows, done = _done(path) if resume else ([], set())
    if rows:
        _check_resumed(path, rows, targets)
    shift = np.abs(targets - wanted)
    moved = shift.max(axis=1) > 0
    if progress and np.any(moved):
        most = shift.max(axis=0)
        progress(f"{int(np.count_nonzero(moved))} of {len(wanted)} poses moved inside the "
                 "reachable box (the driver's limit guard, room for the pre-approach) by at "
                 f"most {most[0]:.3g} rad, {most[1]:.3g} mm, {most[2]:.3g} mm (m1, m2, m3); "
                 "the log holds the targets visited")
    mover = _Mover(finger, opts)
    delta = np.asarray(opts.delta, dtype=float)
    visits = [(i, r, side) for i in range(len(poses)) for r in range(opts.repeats)
              for side in SIDES[opts.approach] if (i, r, side) not in done]
    take = 1 + max(int(r["take"]) for r in rows) if rows else 0
    if progress and done:
        progress(f"resuming: {len(done)} poses in {path} already, {len(visits)} to go, as "
                 f"take {take} (a device's recording of this run: 'import --take {take}')")
    recorded = 0
    try:
        for k, (i, rep, side) in enumerate(visits, start=1):
            target = targets[i]
            if side:
                mover.settle(target - side * delta)
            mover.settle(target)
            if trigger is not None:
                trigger(i, rep, side)
            host0, t_start, can0 = time.monotonic(), mover.t, _can_time(finger)
            readings = mover.hold(target, opts.window_s)
            t_end, host1, can1 = mover.t, time.monotonic(), _can_time(finger)
            mover.hold(target, opts.dwell_s)
            mean, std = readings.mean(axis=0), readings.std(axis=0)
            rows.append({"pose": i, "repeat": rep, "approach": side,
                         **{f"target_m{j + 1}": f"{target[j]:.9g}" for j in range(3)},
                         **{f"m{j + 1}": f"{mean[j]:.9g}" for j in range(3)},
                         **{f"m{j + 1}_std": f"{std[j]:.3g}" for j in range(3)},
                         "t_start": f"{t_start:.6f}", "t_end": f"{t_end:.6f}",
                         "t_leave": f"{mover.t:.6f}", "host_start": f"{host0:.6f}",
                         "host_end": f"{host1:.6f}",
                         "can_start": "" if can0 != can0 else f"{can0:.6f}",
                         "can_end": "" if can1 != can1 else f"{can1:.6f}", "take": take})
            _write_log(path, rows)
            recorded += 1
            if progress and (k % 10 == 0 or k == len(visits)):
                progress(f"  {k}/{len(visits)} poses recorded")
    except BaseException:
        finger.stop()
        raise
    finally:
        # the trace belongs to the poses it recorded: a run that recorded none leaves none
        if mover.trace and recorded:
            _write_trace(trace_path(path, take), mover.trace)
    return rows


def _check_resumed(path: str, rows: list[dict[str, str]], targets: np.ndarray) -> None:
    """A resumed log must have been recorded with these poses: each row's target is its
    pose's (else resuming would skip poses it never visited)."""
    for line, r in enumerate(rows, start=2):
        i = int(r["pose"])
        logged = np.array([float(r[f"target_m{j + 1}"]) for j in range(3)])
        if i >= len(targets) or not np.allclose(logged, targets[i], rtol=0, atol=1e-6):
            want = "no such pose" if i >= len(targets) else \
                f"this poses file has {np.round(targets[i], 5).tolist()}"
            raise InputError(
                f"was recorded with other poses (pose {i}: target "
                f"{np.round(logged, 5).tolist()}, {want}); resume with the poses file it "
                "was recorded with, or collect into another --out", source=path, line=line)


def _can_time(finger: Any) -> float:
    """The CAN adapter's time of the latest readings (mean over the drives), NaN for a
    finger that has none (the simulator)."""
    stamps = getattr(finger, "read_timestamps", None)
    if stamps is None:
        return float("nan")
    t = np.asarray(stamps(), dtype=float)
    return float(t.mean()) if np.all(np.isfinite(t)) else float("nan")


def trace_path(log_path: str | os.PathLike[str], take: int = 0) -> str:
    """Where the motor trace of a log's take goes: ``LOG.trace.csv`` beside ``LOG.csv``
    for the first run, ``LOG.take1.trace.csv`` for the first resumed one, ..."""
    root, _ = os.path.splitext(os.fspath(log_path))
    return root + (f".take{take}" if take else "") + ".trace.csv"


def _write_trace(path: str, trace: list[tuple[float, float, float, float]]) -> None:
    """Every control cycle's readings of one run (t on the loop's clock, m1..m3): what a
    device's clock is cross-correlated with (``spfinger import``)."""
    lines = ["t,m1,m2,m3"] + [f"{t:.6f},{a:.9g},{b:.9g},{c:.9g}" for t, a, b, c in trace]
    atomic_write_text(path, "\n".join(lines) + "\n")


def command_trigger(command: str) -> Callable[[int, int, int], None]:
    """A trigger that runs ``command`` (with ``{pose}``, ``{repeat}``, ``{approach}``
    filled in) and fails the run when it exits non-zero."""
    def run(pose: int, repeat: int, approach: int) -> None:
        argv = [a.format(pose=pose, repeat=repeat, approach=approach)
                for a in shlex.split(command)]
        proc = subprocess.run(argv, capture_output=True, text=True)
        if proc.returncode != 0:
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or [""]
            raise CollectError(f"trigger {argv[0]!r} failed at pose {pose} (exit "
                               f"{proc.returncode}: {tail[0]}): motors stopped")
    return run


def prompt_trigger(ask: Callable[[str], str] = input) -> Callable[[int, int, int], None]:
    """A trigger that waits for Enter (a measurement taken by hand)."""
    def run(pose: int, repeat: int, approach: int) -> None:
        ask(f"pose {pose} (repeat {repeat}, approach {approach:+d}) is at rest: measure, "
            "then press Enter ")
    return run


def trigger_from(spec: str | None) -> Callable[[int, int, int], None] | None:
    """``none`` (or None), ``prompt`` or ``command:CMD`` → a trigger."""
    if spec in (None, "none"):
        return None
    if spec == "prompt":
        return prompt_trigger()
    if spec.startswith("command:") and spec[8:].strip():
        return command_trigger(spec[8:])
    raise InputError("a trigger is none, prompt or command:CMD", column="--trigger",
                     value=spec)

"""Bringing a CAN bus of MC3001 drives up step by step (``spfinger can-check``).

After the driver's own start-up (NMT, PDO mapping, factor group, limits, the heartbeat
watch, enable; a drive that does not answer fails there, named), each check prints one
line, ``PASS`` or ``FAIL``, with what was seen: the drive answers and who it is (0x1018,
against the configuration's ``expect``), it is a CiA 402 drive with the cyclic modes the
driver uses, the factor group and the software limits from the parameter file read back,
the heartbeat watch armed, the stopping settings (0x605A, 0x6085, the profile limits) read
back with the braking distance they imply at the speed limit against the room to the hard
stop (``stop_margin``); then, through the driver with all its safety, a small jog of
each motor (sign and scale of the encoder's motion against the command) and the paced
control loop (rate and jitter against the configured period).

The jog compares the encoder with the command, both in the configured units: it finds a
reversed motor, a drive that does not follow or a factor group the drive does not honour,
not a wrong gear ratio or screw pitch in the configuration (both ends use the same
numbers); measure one jog with a caliper or the tracker for that.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Check", "check_drives"]


@dataclass(frozen=True)
class Check:
    """One check's outcome."""

    axis: str
    name: str
    passed: bool
    detail: str

    def line(self) -> str:
        return f"{'PASS' if self.passed else 'FAIL'}  {self.axis:<14s} {self.name:<16s} " \
               f"{self.detail}"


def _sdo_checks(drive: Any, axis: str, cfg: Any, limits: tuple[float, float],
                finger: Any) -> list[Check]:
    from spfinger.drivers.errors import DriveError
    from spfinger.drivers.od import OD

    out = []

    def check(name: str, fn: Callable[[], tuple[bool, str]]) -> bool:
        """Run one check; False when the drive did not answer."""
        answered = True
        try:
            ok, detail = fn()
        except DriveError as exc:
            ok, detail, answered = False, str(exc), False
        out.append(Check(axis, name, ok, detail))
        return answered

    def identity() -> tuple[bool, str]:
        ident = [drive.sdo_read(OD.IDENTITY, k) for k in (1, 2, 3, 4)]
        text = (f"vendor 0x{ident[0]:08X} product 0x{ident[1]:08X} revision "
                f"0x{ident[2]:08X} serial {ident[3]}")
        wrong = [f"{k} 0x{v:X} expected" for k, v, got in
                 (("vendor_id", cfg.expect.get("vendor_id"), ident[0]),
                  ("product_code", cfg.expect.get("product_code"), ident[1]))
                 if v is not None and v != got]
        if not cfg.expect:
            # nothing to compare with: any device answering on the node id would pass
            return True, text + (" (WARNING: no expect in the drive configuration, so any "
                                 "vendor passes: add expect: {vendor_id: "
                                 f"0x{ident[0]:X}, product_code: 0x{ident[1]:X}}})")
        return not wrong, text + (f" ({'; '.join(wrong)})" if wrong else "")

    if not check("identity", identity):
        return out                       # no answer: nothing else can be checked

    def device_type() -> tuple[bool, str]:
        value = drive.sdo_read(OD.DEVICE_TYPE)
        return value & 0xFFFF == 402, f"0x{value:08X} (profile {value & 0xFFFF})"

    def modes() -> tuple[bool, str]:
        value = drive.sdo_read(OD.SUPPORTED_MODES)
        return value & 0x180 == 0x180, f"0x{value:08X} (cyclic position and velocity " \
            f"{'supported' if value & 0x180 == 0x180 else 'MISSING'})"

    def factors() -> tuple[bool, str]:
        written = drive.set_factor_group()
        back = drive.read_factor_group()
        text = ", ".join(f"0x{i:04X} {a}/{b}" for i, (a, b) in back.items())
        return back == written, text + ("" if back == written else " (written: " + ", ".join(
            f"0x{i:04X} {a}/{b}" for i, (a, b) in written.items()) + ")")

    def software_limits() -> tuple[bool, str]:
        lo, hi = limits
        drive.set_software_limits(lo, hi)
        back = (drive.sdo_read(OD.SOFTWARE_LIMITS, 1), drive.sdo_read(OD.SOFTWARE_LIMITS, 2))
        want = (drive.units.to_counts(lo), drive.units.to_counts(hi))
        unit = drive.units.unit
        return back == want, f"{back[0]}..{back[1]} counts ({lo:.4g}..{hi:.4g} {unit})"

    def watch() -> tuple[bool, str]:
        # as the driver armed it at start: the host's heartbeat, a quick stop on its loss
        timeout_ms = int(round(1000 * finger.heartbeat_timeout_s))
        back = drive.sdo_read(OD.CONSUMER_HEARTBEAT, 1), drive.sdo_read(OD.ABORT_CONNECTION)
        want = ((finger.host_id << 16) | timeout_ms, 3)
        return back == want, (f"0x1016:01 = 0x{back[0]:08X} (host {back[0] >> 16}, "
                              f"{back[0] & 0xFFFF} ms), 0x6007 = {back[1]}")

    def stopping() -> tuple[bool, str]:
        # as the driver wrote them at start: read back, and what they imply at the speed
        # limit (the fastest any planner commands) against the room to the hard stop
        i = finger.drives.index(drive)
        stop = finger.stopping[i]
        want = drive.stopping_objects(finger.quick_stop_option, stop)
        back = {index: drive.sdo_read(index) for index in want}
        v = float(finger.vmax[i])
        dist, secs = stop.braking(v)
        unit = drive.units.unit
        ok = back == want and dist <= stop.stop_margin
        text = (f"0x605A = {back[OD.QUICK_STOP_OPTION]}, 0x6085 = "
                f"{back[OD.QUICK_STOP_DECEL]} counts/s² ({stop.quick_stop_decel:.4g} "
                f"{unit}/s²): a quick stop from {v:.4g} {unit}/s travels {dist:.3g} {unit} "
                f"in {1e3 * secs:.0f} ms, room to the hard stop {stop.stop_margin:.3g} {unit}")
        if dist > stop.stop_margin:
            text += (" (TOO FAR: raise quick_stop_decel or measure stop_margin in "
                     "drives.yaml)")
        if back != want:
            text += " (read back differs from what was written: " + ", ".join(
                f"0x{k:04X} {back[k]} for {want[k]}" for k in want if back[k] != want[k]) + ")"
        return ok, text

    def homing() -> tuple[bool, str]:
        # written for whatever tool homes the drive (the driver itself never does)
        drive.sdo_write(OD.HOMING_METHOD, 0, method)
        back = drive.sdo_read(OD.HOMING_METHOD)
        return back == method, f"0x6098 = {back}"

    checks = [("device type", device_type), ("modes", modes), ("factor group", factors),
              ("software limits", software_limits), ("heartbeat watch", watch),
              ("stopping", stopping)]
    method = next((a.homing_method for a in cfg.axes if a.node_id == drive.node_id), None)
    if method is not None:
        checks.append(("homing method", homing))
    for name, fn in checks:
        check(name, fn)
    return out


def _jog(finger: Any, axis: int, fraction: float, seconds: float) -> tuple[bool, str]:
    """Velocity +v then -v on one motor; the encoder's motion against the command."""
    v = np.zeros(3)
    speed = fraction * float(finger.vmax[axis])
    lo, hi = finger.limits[axis]
    m0 = float(finger.read_encoders()[axis])
    # away from the nearer limit first, so the jog has room
    sign = 1.0 if hi - m0 >= m0 - lo else -1.0
    n = max(int(round(seconds / finger.period)), 2)
    moved = []
    for direction in (sign, -sign):
        start = float(finger.read_encoders()[axis])
        v[axis] = direction * speed
        finger.command_velocities(v)
        for _ in range(n):
            finger.sync()
        v[axis] = 0.0
        finger.command_velocities(v)
        for _ in range(max(n // 2, 10)):
            finger.sync()
        moved.append(float(finger.read_encoders()[axis]) - start)
    expected = speed * n * finger.period
    ratios = [m * d / expected for m, d in zip(moved, (sign, -sign), strict=True)]
    ok = all(0.5 <= r <= 1.25 for r in ratios)
    unit = finger.drives[axis].units.unit
    return ok, (f"moved {moved[0]:+.4g} then {moved[1]:+.4g} {unit} for ±{expected:.4g} "
                f"commanded "
                f"(ratio {ratios[0]:.2f}, {ratios[1]:.2f}; sign "
                f"{'right' if min(ratios) > 0 else 'REVERSED'})")


def check_drives(backend: Any, truth: Any, params: Any, *, jog_fraction: float = 0.1,
                 jog_s: float = 0.3, cycles: int = 200,
                 progress: Callable[[Check], None] | None = None) -> list[Check]:
    """Run every check on the bus ``backend`` describes; the checks, in order.

    ``params``: the parameter file in use (its limits). ``truth``: the simulated finger
    behind in-process simulated drives (ignored on a real bus). ``progress`` sees every
    check as it completes.
    """
    from spfinger.drivers.bus import IN_PROCESS
    from spfinger.drivers.config import DriveConfig
    from spfinger.drivers.errors import DriveError

    cfg = backend.drives or DriveConfig()
    checks: list[Check] = []

    def add(c: Check) -> None:
        checks.append(c)
        if progress is not None:
            progress(c)

    names = [f"{u.name} (node {n})" for u, n in zip(cfg.units, cfg.node_ids, strict=True)]
    try:
        with backend.open(truth, params) as (finger, _):
            for i, d in enumerate(finger.drives):
                for c in _sdo_checks(d, names[i], cfg, tuple(params.limits[i]), finger):
                    add(c)
            for i in range(3):
                ok, detail = _jog(finger, i, jog_fraction, jog_s)
                add(Check(names[i], "jog", ok, detail))
            since = finger.cycles
            finger.command_velocities(np.zeros(3))
            t0 = time.monotonic()
            for _ in range(cycles):
                finger.sync()
            timing = finger.timing(since)
            if backend.interface in IN_PROCESS:
                add(Check("bus", "control loop", True,
                          f"{timing['cycles']} cycles in {time.monotonic() - t0:.2f} s "
                          "(in-process simulated drives: lock-step, not paced)"))
            else:
                rate, want = timing.get("rate_hz", 0.0), 1.0 / cfg.period_s
                # what a run tolerates (the driver's overrun budget, 10 of 100 cycles a
                # period late, stops it): a busy host's few late cycles pass, with a note
                allowed, window = finger.overrun_budget
                ok = (rate >= (1 - allowed / window) * want and rate <= 1.01 * want
                      and timing["overruns"] <= cycles * allowed // window)
                add(Check("bus", "control loop", ok,
                          f"{rate:.2f} Hz for {want:.2f} Hz, jitter p50 "
                          f"{1e3 * timing.get('jitter_p50_s', float('nan')):.2f} ms / p99 "
                          f"{1e3 * timing.get('jitter_p99_s', float('nan')):.2f} ms, "
                          f"{timing['overruns']} overruns, bus load "
                          f"{100 * finger.bus_load:.0f} %"
                          + (" (a busy host: late cycles within the run's budget)"
                             if ok and timing["overruns"] else "")))
    except DriveError as exc:
        add(Check("bus", "bring-up", False, str(exc)))
    return checks

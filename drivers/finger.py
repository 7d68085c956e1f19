"""The finger interface over MC3001 drives on CAN: a finger's three, or a whole hand's.

Satisfies ``spfinger.planners.interface.Finger`` (read encoders, command positions, command
velocities, stop, sync) without importing the planners. Every ``sync()`` is one cycle:
the pending RPDOs (targets, with the mode: no SDO on the cyclic path), then SYNC, then the
drives' TPDOs (statusword + position). The axes are the node ids given, in order: three for
one finger, sixteen for a hand of four fingers and a thumb on one bus (one SYNC, one host
heartbeat; ``spfinger.hand_run`` slices them per finger). Paced (``realtime``), the cycle
never waits on the bus beyond its own period: the readings have until just before the next
SYNC is due, a late one (an earlier SYNC's answer) is used with its age, a lost one leaves
the last reading carried forward at its measured speed.

Safety, whatever the caller asks:
- position commands are clamped into the motor limits and to at most ``v_max·period`` from
  the previous target, velocity commands to the speed limits, and a velocity that would
  carry a motor past a limit is cut so it stops at the limit, the drive's coast (its speed
  × its loop's lag, ``lag_s``) included — a position target's motion is cut the same way;
  the drives' own software limits (0x607D) are set too;
- the drives brake by their own settings, written and read back at start: the quick-stop
  option 0x605A (default 2: brake, then "switch on disabled"), the quick-stop
  deceleration 0x6085 and the profile limits
  0x6081/0x6083/0x6084 (:class:`spfinger.drivers.config.Stopping`);
- watchdog: a drive that misses ``watchdog_cycles`` TPDOs in a row (8 by default: 80 ms at
  10 ms), paced a drive silent for ``silent_periods`` (3) while the others answer (no TPDO,
  no heartbeat: the drives are made to send theirs every period), a boot-up frame or a
  heartbeat that is not "operational", more than ``loss_limit`` of the answers to the
  last :data:`LOSS_WINDOW` SYNCs lost, an EMCY, or a drive leaving "operation
  enabled" quick-stops every drive and raises; a reading that jumps further than the
  drive could have moved is refused like a lost one;
- no cyclic frame carries a controlword (RPDO2/3: target and mode), so a drive that
  stopped itself (its heartbeat or SYNC watch, while this host was frozen) is never
  resumed by a cycle (CiA 402 transition 16 with 0x605A = 5..8); after a gap in a paced
  loop the drives' states are looked at before any target goes out;
- ``with CANFinger(...)``: any exception or Ctrl-C inside the block stops the motors;
- when the host dies (SIGKILL, a crash, a pulled cable) the drives stop on their own: the
  finger produces a heartbeat (node ``host_id``) every ``heartbeat_s`` and arms each drive
  to consume it (0x1016) and to quick-stop on its loss (0x6007 = 3) after
  ``heartbeat_timeout_s``.

Units and offsets: readings and commands are in the parameter file's reading frame
(rad, mm; the encoders are zeroed in the jig), converted to counts by :mod:`spfinger.drivers.units`.
The calibrated zero offsets enter through the kinematic model (``q1 = r(m1 − o1)`` …), so a
new calibration changes what the planners command without touching them, identically on
the simulator and on CAN.
"""

from __future__ import annotations

import gc
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from spfinger.drivers.bus import network_on, stop_notifier
from spfinger.drivers.cia402 import MC3001
from spfinger.drivers.config import QUICK_STOP_OPTIONS, Stopping
from spfinger.drivers.errors import DriveError, DriveSilentError, DriveTimeoutError
from spfinger.drivers.od import OD, SYNC_ID, BusBudget
from spfinger.drivers.units import FINGER_UNITS, AxisUnits

__all__ = ["LOSS_WINDOW", "CANFinger"]

#: cycles over which the share of lost readings is judged (``loss_limit``)
LOSS_WINDOW = 100


class CANFinger:
    """Drives as one set of axes: a finger's three (the default), or a hand's.

    Parameters
    ----------
    bus : an open python-can bus (see :func:`spfinger.drivers.bus.open_bus`).
    limits : (k, 2) motor limits; speed_limits : (k,) (from the parameter file).
    node_ids : node ids of the k axes (default m1, m2, m3: 1, 2, 3). units : per axis.
    period : control (SYNC) period, s. bitrate : the bus's, for the load budget.
    realtime : pace ``sync()`` to wall-clock periods (off: as fast as the drives answer,
        which simulated drives allow).
    watchdog_cycles : missed TPDO cycles before the finger stops and raises (paced, at
        least ``silent_periods``: a configuration that bears a drive's silence that long
        bears its missing answers as long).
    silent_periods : paced, a drive from which no frame at all (TPDO, its heartbeat —
        produced every period —, EMCY) came for this many periods while the others were
        heard stops the finger (all silent: ``watchdog_cycles`` periods; 0: off); a
        boot-up frame, or a heartbeat that is not "operational", at once.
    loss_limit : more than this share of the answers to the last :data:`LOSS_WINDOW`
        SYNCs lost (never come, late or not) stops the finger (a lossy bus).
    overrun_budget : (overruns, cycles): a paced loop that starts more than ``overruns``
        of the last ``cycles`` cycles a whole period late stops the motors and raises
        (default 10 of 100: the planners' 10 ms assumption no longer holds).
    eds : the drives' own EDS file (default: the shipped one).
    sync_watch : a paced loop writes its period to each drive's 0x1006, so that a drive
        whose SYNC stops (a hung loop) stops too; off, only the heartbeat watch.
    host_id : the host's node id for its heartbeat (127, outside the drives' 1..3).
    heartbeat_s : period of the host heartbeat (None: no heartbeat, drives not armed).
    heartbeat_timeout_s : a drive that hears no host heartbeat this long quick-stops.
    quick_stop_option : 0x605A written to every drive (1, 2, 5, 6; 2: brake on 0x6085,
        then "switch on disabled").
    stopping : per axis, how the drive brakes (0x6085) and runs profiles (0x6081,
        0x6083, 0x6084): :class:`spfinger.drivers.config.Stopping`, unset values derived
        from the speed limits.
    lag_s : (k,) s, how long each drive's velocity loop lags (its first-order time
        constant; ``identify-drives`` measures it): the braking distance the limits keep.
        The default (80 ms for a rotary axis, 30 ms for a linear one) is above what the
        simulated drives show (60 ms, 15 ms).
    """

    def __init__(self, bus: Any, limits: np.ndarray, speed_limits: np.ndarray, *,
                 node_ids: Sequence[int] = (1, 2, 3),
                 units: Sequence[AxisUnits] = FINGER_UNITS, period: float = 0.01,
                 bitrate: int = 250_000, realtime: bool = False, watchdog_cycles: int = 8,
                 response_timeout: float = 0.05, sdo_timeout: float = 0.5,
                 host_id: int = 0x7F, heartbeat_s: float | None = 0.01,
                 heartbeat_timeout_s: float = 0.06,
                 lag_s: Sequence[float] | None = None,
                 overrun_budget: tuple[int, int] = (10, 100), eds: str | None = None,
                 sync_watch: bool = True, quick_stop_option: int = 2,
                 stopping: Sequence[Stopping] | None = None, silent_periods: int = 3,
                 loss_limit: float = 0.4) -> None:
        k = len(node_ids)
        if len(units) != k:
            raise DriveError(f"{k} node ids but {len(units)} axis units: one per axis")
        self.budget = BusBudget(bitrate, drives=k, heartbeats=realtime and silent_periods > 0)
        try:
            self.bus_load = self.budget.check(period)
        except ValueError as exc:
            raise DriveError(str(exc)) from None
        self.limits = np.asarray(limits, dtype=float)
        self.vmax = np.asarray(speed_limits, dtype=float)
        if self.limits.shape != (k, 2) or self.vmax.shape != (k,):
            raise DriveError(f"{k} axes need limits (k, 2) and speed limits (k,), got "
                             f"{self.limits.shape} and {self.vmax.shape}")
        self._k = k
        if quick_stop_option not in QUICK_STOP_OPTIONS:
            raise DriveError(f"quick-stop option {quick_stop_option} is not one of "
                             f"{QUICK_STOP_OPTIONS} (CiA 402 0x605A)")
        self.quick_stop_option = quick_stop_option
        self.stopping = tuple((s or Stopping()).resolved(float(v), u.unit == "rad")
                              for s, v, u in zip(stopping or (None,) * k, self.vmax, units,
                                                 strict=True))
        self.lag_s = np.asarray([0.08 if u.unit == "rad" else 0.03 for u in units]
                                if lag_s is None else lag_s, dtype=float)
        self._period = float(period)
        # the cycle works per axis in floats: numpy on a few numbers costs more than the
        # arithmetic, and the cycle is what an in-process study spends its time in
        self._vmax = [float(v) for v in self.vmax]
        self._speed = [0.0] * k              # each motor's speed from its last two readings
        self._last_velocity = [0.0] * k      # what was commanded (or a target's step / T)
        self.realtime = realtime
        self.sync_watch = sync_watch
        # a drive's missing answers are borne at least as long as its silence
        self.watchdog_cycles = max(watchdog_cycles, silent_periods if realtime else 0)
        self.silent_periods = silent_periods
        self.loss_limit = loss_limit
        self._loss: deque[int] = deque()      # TPDOs received per cycle, the last cycles
        self._loss_sum = 0
        self.response_timeout = response_timeout
        # a paced cycle's readings may arrive until this long before the next SYNC: the
        # caller's own work (the planner's step) fits in it
        self._reserve = min(0.2 * self._period, 0.002)
        self.network = network_on(bus)
        # the notifier's receive timeout is how long stopping it can take (default 1 s)
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.connect()
        self.drives = [MC3001(self.network, n, u, sdo_timeout, eds)
                       for n, u in zip(node_ids, units, strict=True)]
        # per axis: the limits, the lag, and the margin for the counts (the reading's
        # rounding, and the speed's from it) that _within_limits keeps
        self._guard = [(float(lo), float(hi), float(tau),
                        d.units.resolution * (1.0 + float(tau) / self._period))
                       for (lo, hi), tau, d in zip(self.limits, self.lag_s, self.drives,
                                                   strict=True)]
        # the same bounds as plain lists, for map() in the commands (every cycle)
        self._guard_box = ([g[0] for g in self._guard], [g[1] for g in self._guard])
        self._neg_vmax = [-v for v in self._vmax]
        self._pending: tuple[str, list[float]] | None = None
        self._last_position: list[float] | None = None
        self._seen = [0] * k
        self._missed = [0] * k      # each reading's age, periods (a lost one's cycles)
        self._counts: list[int | None] = [None] * k   # the accepted positions
        self._stamps = [float("nan")] * k     # their frames' receive times (the adapter's)
        self._arrived = [float("nan")] * k    # when they came (this host's clock)
        self.rejected_total = 0
        self.stale_total = 0          # late readings (an earlier cycle's), used with their age
        self.cycles = 0
        self.missed_total = 0
        self._t0 = None
        self._next = None
        self.cycle_times: list[float] = []
        self.overruns: list[int] = []      # the cycle indices that started a period late
        self.overrun_budget = overrun_budget
        self.host_id = host_id
        self.heartbeat_s = heartbeat_s
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self._heartbeat: Any = None
        self._froze = False              # this finger froze the collector (see start)
        self._heard_streak = 0           # checks in a row in which some drive was heard
        self.started = False

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        """NMT pre-operational, PDO mapping and software limits by SDO, NMT operational,
        modes, enable every drive; then one cycle to get positions."""
        if self.realtime and not self._froze:
            # a full collection walks every object the process holds (20–50 ms for a
            # hand's simulation, measured): a paced loop's cycle late by whole periods.
            # What exists now is frozen out of collections until close; the loop's own
            # garbage is young and collected in well under a millisecond
            gc.collect()
            gc.freeze()
            self._froze = True
        self.network.nmt.send_command(0x80)          # all nodes pre-operational
        if self.heartbeat_s is not None:
            # the heartbeat runs in python-can's own periodic thread: it dies with the
            # process, and then every drive quick-stops on its own
            if self.heartbeat_timeout_s < 2 * self.heartbeat_s:
                raise DriveError("the heartbeat timeout must be at least two heartbeat "
                                 f"periods ({self.heartbeat_timeout_s} s < 2 × "
                                 f"{self.heartbeat_s} s)")
            import can

            self._heartbeat = self.network.bus.send_periodic(
                can.Message(arbitration_id=0x700 + self.host_id, data=[0x05],
                            is_extended_id=False), self.heartbeat_s)
        for d, (lo, hi), stop in zip(self.drives, self.limits, self.stopping, strict=True):
            d.configure_pdos()
            d.set_factor_group()
            d.set_software_limits(lo, hi)
            d.configure_stopping(self.quick_stop_option, stop)
            if self.realtime and self.sync_watch:
                # the communication cycle period (CiA 301): a drive that watches SYNC
                # stops when the control loop hangs while the heartbeat thread lives on
                d.sdo_write(OD.CYCLE_PERIOD, 0, int(round(self._period * 1e6)))
            if self.heartbeat_s is not None:
                d.arm_connection_watch(self.host_id,
                                       int(round(1000 * self.heartbeat_timeout_s)))
            if self.realtime and self.silent_periods:
                # the drive's own heartbeat every period: a silent or restarted drive is
                # heard (or not) between its TPDOs, whatever the loss of those
                d.produce_heartbeat(self._period)
            d.set_mode("cyclic_velocity")
        self.network.nmt.send_command(0x01)          # all nodes operational
        for d in self.drives:
            d.enable()
        self.started = True
        self._pending = ("velocity", [0.0] * self._k)
        # a TPDO lost in the first cycles is no reason to abort: cycle until every drive
        # has reported a position (the watchdog still stops a drive that never answers)
        self.sync()
        while any(c is None for c in self._counts):
            self.sync()
        for d in self.drives:
            d.watch_nmt()

    def close(self) -> None:
        """Stop, disable, and leave the bus."""
        try:
            if self.started:
                self.stop()
                for d in self._answering():
                    try:
                        d.disable()
                    except DriveError:
                        pass
        finally:
            was_started, self.started = self.started, False
            for d in self.drives:
                d.watch_nmt(False)
            # a deliberate close: disarm the watches before going quiet, so the drives do
            # not take the end of the heartbeat (or of SYNC) for a dead host
            for d in self._answering() if (was_started or self._heartbeat is not None) else ():
                try:
                    if self._heartbeat is not None:
                        d.sdo_write(OD.CONSUMER_HEARTBEAT, 1, 0)
                    if self.realtime and self.sync_watch:
                        d.sdo_write(OD.CYCLE_PERIOD, 0, 0)
                    if self.realtime and self.silent_periods:
                        d.produce_heartbeat(0.0)
                except DriveError:
                    pass
            if self._heartbeat is not None:
                self._heartbeat.stop()
                self._heartbeat = None
            stop_notifier(self.network)
            if self._froze:
                gc.unfreeze()
                self._froze = False

    def _answering(self) -> list[MC3001]:
        """The drives worth an SDO at close: paced, one not heard for half a second (a
        pulled cable) would cost every transfer its timeouts and retries."""
        if not (self.realtime and self.silent_periods):
            return self.drives
        now = time.perf_counter()
        return [d for d in self.drives if now - d.last_heard < 0.5]

    def __enter__(self) -> CANFinger:
        if not self.started:
            self.start()
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is not None:
            self.stop()
        self.close()

    # -- the finger interface --------------------------------------------------------------
    @property
    def period(self) -> float:
        return self._period

    @property
    def position_limits(self) -> np.ndarray:
        """(3, 2) the box a position target settles in: the motor limits less twice the
        guard's margin per side (the guard stops a motor ``margin`` inside a limit, and
        approaches that point geometrically, so a target between it and the limit is never
        reached). ``collect`` keeps its targets and pre-approach points in here."""
        return np.array([(lo + 2.0 * margin, hi - 2.0 * margin)
                         for lo, hi, _tau, margin in self._guard])

    @property
    def n_axes(self) -> int:
        return self._k

    def read_encoders(self) -> np.ndarray:
        """The motor positions (k,): the latest accepted readings, carried forward at their
        measured speed over the cycles whose reading was lost or refused."""
        if None in self._counts:
            i = self._counts.index(None)
            raise DriveError(f"node {self.drives[i].node_id}: no position received yet "
                             "(call start)")
        return np.array([self._position(i) for i in range(self._k)])

    def _position(self, i: int) -> float:
        """Axis ``i``'s position: its last accepted reading, plus its measured speed times
        the periods since (a lost TPDO or SYNC leaves the motor moving; a stale reading
        would mislead the planner and the limit guard alike)."""
        m = self.drives[i].units.from_counts(self._counts[i])  # type: ignore[arg-type]
        missed = self._missed[i]
        return m + self._speed[i] * self._period * missed if missed else m

    def read_timestamps(self) -> np.ndarray:
        """The receive times (k,) s of the frames the current readings came in, on the
        adapter's clock (python-can's message timestamps: hardware time where the
        adapter stamps frames, else the host's at reception); NaN before the first."""
        return np.array(self._stamps)

    def command_positions(self, motors: Sequence[float]) -> None:
        lo, hi = self._guard_box
        m = list(map(_clip, _floats(motors, self._k, "position"), lo, hi))
        _refuse_nan("position", m)
        self._pending = ("position", m)

    def command_velocities(self, velocities: Sequence[float]) -> None:
        v = list(map(_clip, _floats(velocities, self._k, "velocity"), self._neg_vmax,
                     self._vmax))
        _refuse_nan("velocity", v)
        self._last_position = None
        self._pending = ("velocity", v)       # cut at the limits every cycle (_cycle)

    def _within_limits(self, v: Sequence[float], start: Sequence[float] | None = None
                       ) -> list[float]:
        """Never run past a limit: a motor at ``m`` moving at ``w`` and commanded ``v`` for a
        period ``T`` ends, even if stopped right after, at most at ``m + v T + w τ`` (a
        drive whose velocity loop lags by τ coasts ``w τ``; the terms in between cancel for
        a first-order loop), so ``v`` is cut to keep that inside the limits; ``w`` is the
        larger of the readings' speed and the last command (the loop approaches the
        latter). At worst the command stops the motor, never reverses it: the bound held
        last cycle leaves room for the coast. Checked on every cycle, so a velocity held
        for many cycles stops at the limit too (approaching it geometrically).

        ``start``: where each motor is taken to be (default: the latest readings; position
        mode passes the last target, which the drive's loop tracks). Before the first
        positions have arrived nothing moves."""
        out = [0.0] * self._k
        if None in self._counts:
            return out
        T = self._period
        speed, last, guard = self._speed, self._last_velocity, self._guard
        # comparisons, not min()/max(): those builtins parse keyword arguments on every
        # call, and this runs every cycle (each result is the one the builtins return)
        for i in range(self._k):
            m = self._position(i) if start is None else start[i]
            lo, hi, tau, margin = guard[i]
            w, c = speed[i], last[i]
            up = c if c > w else w
            if up < 0.0:
                up = 0.0
            down = c if c < w else w
            if down > 0.0:
                down = 0.0
            room_hi = (hi - margin - m - up * tau) / T
            room_lo = (lo + margin - m - down * tau) / T
            x = v[i]
            if room_hi < 0.0:
                room_hi = 0.0
            if room_lo > 0.0:
                room_lo = 0.0
            if room_hi < x:
                x = room_hi
            out[i] = room_lo if room_lo > x else x
        self._last_velocity = out
        return out

    def stop(self) -> None:
        """Quick stop every drive now (RPDO1, no SDO round trip)."""
        for d in self.drives:
            try:
                d.send_quick_stop()
            except Exception:
                pass
        self._pending = None

    def sync(self) -> float:
        try:
            return self._cycle()
        except BaseException:
            self.stop()
            raise

    def timing(self, since: int = 0) -> dict[str, float | int | bool]:
        """The control loop as it ran from cycle ``since`` on (a run's first cycle: idle
        time before it does not count): cycles, mean rate (Hz), cycle-interval jitter
        (median and 99th percentile of |interval − period|, s), overruns (cycles that
        started a whole period late), and whether it was paced to wall-clock time."""
        t = np.asarray(self.cycle_times[since:])
        out: dict[str, float | int | bool] = {
            "cycles": int(t.size), "paced": self.realtime,
            "overruns": sum(1 for i in self.overruns if i > since)}
        if t.size > 2:
            dt = np.diff(t)
            dev = np.abs(dt - self._period)
            out.update(rate_hz=float((t.size - 1) / (t[-1] - t[0])),
                       jitter_p50_s=float(np.median(dev)),
                       jitter_p99_s=float(np.quantile(dev, 0.99)))
        return out

    # -- the cycle -------------------------------------------------------------------------
    def _cycle(self) -> float:
        """One cycle: pace, commands, SYNC, readings. Paced (``realtime``), the readings
        have until just before the next SYNC is due: a lost frame costs that cycle's
        reading, never a wait beyond it."""
        t_start = self._pace() if self.realtime else time.perf_counter()
        # after a gap in the loop (the host stalled, a caller paused) the drives may have
        # stopped themselves (their heartbeat or SYNC watch): look at their states first
        # (the run ends there), send targets from the next cycle
        look_first = (self.realtime and bool(self.cycle_times)
                      and t_start - self.cycle_times[-1] > 2.0 * self._period)
        if self._pending is not None and not look_first:
            self._send_commands()
        t_sent = time.perf_counter()
        self.network.send_message(SYNC_ID, b"")
        until = (self._next - self._reserve if self.realtime
                 else t_sent + self.response_timeout)
        self._take_readings(t_sent, until)
        self.cycle_times.append(t_sent)
        self.cycles += 1
        return self.cycles * self._period

    def _pace(self) -> float:
        """Wait for this cycle's deadline; count a cycle that starts a whole period late
        and stop when too many of the recent ones did (the loop's own lateness: the bus
        costs it no waiting)."""
        now = time.perf_counter()
        if self._next is None:
            self._next = now
        wait = self._next - now
        if wait > 0:
            time.sleep(wait)
            now = time.perf_counter()
        elif -wait > self._period:
            # a whole period late: count the overrun and keep the period from here, rather
            # than bursting cycles to catch up with a schedule already lost
            self.overruns.append(len(self.cycle_times))
            self._next = now
            allowed, window = self.overrun_budget
            recent = [i for i in self.overruns[-(allowed + 1):]
                      if i > len(self.cycle_times) - window]
            if len(recent) > allowed:
                raise DriveTimeoutError(
                    f"the control loop started {len(recent)} of the last {window} cycles "
                    f"a whole period ({1e3 * self._period:g} ms) late: motors stopped "
                    "(a loaded host? a longer period in the drive configuration?)")
        self._next += self._period
        return now

    def _send_commands(self) -> None:
        """The pending command as each drive's RPDO, cut at the limits."""
        kind, values = self._pending  # type: ignore[misc]
        # (each RPDO carries its mode: a switch needs no SDO and no state here)
        T = self._period
        if kind == "position":
            # a cyclic position target moves at most v_max·period from the last one sent
            # (a drive executes a jump at its own top speed)
            ref = (self._last_position if self._last_position is not None
                   else self.read_encoders().tolist())
            rate = [(_clip(x, r - vm * T, r + vm * T) - r) / T
                    for x, r, vm in zip(values, ref, self._vmax, strict=True)]
            # the drive coasts its lag's worth past a target it runs at: the target's own
            # motion is cut as a velocity would be, from where the target is
            cut = self._within_limits(rate, start=ref)
            values = [r + T * u for r, u in zip(ref, cut, strict=True)]
            self._last_position = values
            for d, val in zip(self.drives, values, strict=True):
                d.send_position(d.units.to_counts(val))
        else:
            values = self._within_limits(values)
            for d, val in zip(self.drives, values, strict=True):
                d.send_velocity(d.units.to_counts(val))         # counts/s

    def _take_readings(self, t_sent: float, until: float) -> None:
        """Each drive's answer to the SYNC sent at ``t_sent``, waited for until ``until``
        at most; the events that stop a run (EMCY, a restart, a silent drive, a drive out
        of "operation enabled", too many lost readings, this host stalled past the drives'
        heartbeat watch) raise."""
        # a reading that arrived after this SYNC went out answers it (age 0); one that came
        # after the last cycle's window closed but before this SYNC answers the last SYNC
        # (a late frame): used, one period old, as the freshest there is
        seen_by, counts_by, age_by = self._seen, self._counts, self._missed
        received = 0
        for i, d in enumerate(self.drives):
            seen = seen_by[i]
            count, arrival, counts, stamp, sw = d.last_tpdo
            fresh = count > seen and arrival >= t_sent
            # (on an in-process synchronous bus the answer is there already)
            if not fresh and d.emcy is None and d.nmt_event is None:
                d.await_reading(seen, t_sent, until)
                count, arrival, counts, stamp, sw = d.last_tpdo
                fresh = count > seen and arrival >= t_sent
            late = time.perf_counter() - until
            if self.realtime and late > self.heartbeat_timeout_s:
                # this process did not run for longer than the drives wait for its
                # heartbeat (frozen, swapped out, a debugger): they stopped on their own
                raise DriveTimeoutError(
                    f"this host stalled for {late:.2f} s inside a cycle (longer than the "
                    f"drives' heartbeat watch, {self.heartbeat_timeout_s:g} s): motors "
                    "stopped, and the drives stopped themselves (run the command again)")
            age = 0 if fresh else 1
            new = count > seen
            if new and not fresh:
                self.stale_total += 1
            received += count - seen
            seen_by[i] = count
            if d.emcy is not None:
                d.raise_if_emergency()
            if d.nmt_event is not None:
                raise DriveSilentError(_nmt_message(d.node_id, d.nmt_event))
            last = counts_by[i]
            # the SYNCs between the last accepted reading and this one; below one when a
            # frame answering the last SYNC arrived just after this SYNC went out and was
            # taken for this one's (a latency near the period): the newest reading is the
            # later one all the same, one period on
            span = 1 + age_by[i] - age
            if span < 1:
                span = 1
            # a position the drive could not have reached (further than twice its top
            # speed over the time since the last accepted reading, plus 16 counts) is
            # refused like a lost one. Paced, that time is the clock's: a host that stalled
            # ran no cycles meanwhile, while the drives moved on
            reach = span
            if self.realtime:
                reach = max(span, (arrival - self._arrived[i]) / self._period)
            if new and (counts is None or (last is not None and abs(counts - last) > (
                    2.0 * self._vmax[i] * self._period * reach
                    * d.units.counts_per_unit + 16))):
                new = False
                self.rejected_total += 1
            if new:
                if last is not None:
                    self._speed[i] = d.units.from_counts(counts - last) / (self._period * span)
                counts_by[i] = counts
                self._stamps[i] = stamp
                self._arrived[i] = arrival
                age_by[i] = age
            else:
                self.missed_total += 1
                age_by[i] += 1
                if age_by[i] >= self.watchdog_cycles:
                    note = self._loss_note()
                    raise DriveSilentError(f"node {d.node_id}: no answer to SYNC for "
                                           f"{age_by[i]} cycles: motors stopped"
                                           + (f" (its power, its cable?{note})" if note
                                              else ""))
            if sw is not None and self.started and (sw & 0x6F) != 0x27:
                from spfinger.drivers.od import state_of

                raise DriveError(f"node {d.node_id}: drive left 'operation enabled' "
                                 f"({state_of(sw)}): motors stopped; nothing re-enables "
                                 "it but a new command (after a fault: its cause first)")
        # the loss first: a silence judged on this cycle names the loss it saw, this one's
        # answers included
        self._check_loss(received)
        if self.started and self.realtime and self.silent_periods:
            self._check_silence()

    def _check_silence(self) -> None:
        """A drive from which no frame of any kind (TPDO, heartbeat, EMCY) came for
        ``silent_periods`` while the others were heard, every period for as long, is gone
        (power, cable); when no drive was heard, the bus, the adapter or this host stalled,
        judged over ``watchdog_cycles`` periods (a loaded host's receive thread, or
        simulated drives sharing one interpreter, fall silent together for tens of ms)."""
        now = time.perf_counter()
        quiet = [now - d.last_heard for d in self.drives]
        limit = self.silent_periods * self._period
        if min(quiet) > self.watchdog_cycles * self._period:
            raise DriveSilentError(
                f"no drive heard for {1e3 * min(quiet):.0f} ms (no TPDO, heartbeat or EMCY "
                "from any): motors stopped (the bus, the adapter or its cable?"
                f"{self._loss_note()})")
        # a drive is judged gone only once the others have answered for as long as its
        # silence rule: after a stall they all shared (this host's, the adapter's, a
        # process of simulated drives') their frames come back in a burst, and the first
        # of them must not make the last of them look silent
        self._heard_streak = self._heard_streak + 1 if min(quiet) < self._period else 0
        if self._heard_streak < self.silent_periods:
            return
        for d, q in zip(self.drives, quiet, strict=True):
            if q > limit:
                raise DriveSilentError(
                    f"node {d.node_id}: silent for {1e3 * q:.0f} ms while the others answer "
                    f"(no TPDO, heartbeat or EMCY in {self.silent_periods} periods): motors "
                    f"stopped (its power, its cable, its node id?{self._loss_note()})")

    def _loss_note(self) -> str:
        """What the recent loss says about a silence: a lossy bus silences drives too."""
        n = len(self._loss)
        share = 1.0 - self._loss_sum / (n * len(self.drives)) if n else 0.0
        retries = sum(d.sdo_retries for d in self.drives)
        notes = ([f"{100 * share:.0f} % of the drives' answers to the last {n} SYNCs lost"]
                 if share >= 0.05 else [])
        notes += [f"{retries} SDO transfers retried after a lost frame"] if retries else []
        return f" or a lossy bus: {', '.join(notes)}" if notes else ""

    def _check_loss(self, received: int) -> None:
        """Stop when more than ``loss_limit`` of the answers the last :data:`LOSS_WINDOW`
        SYNCs asked for never came (one TPDO per drive and SYNC; a late one counts as
        come): the bus or the adapter loses frames, and the positions the planners see
        are guesses."""
        window = self._loss
        window.append(received)
        self._loss_sum += received
        if len(window) > LOSS_WINDOW:
            self._loss_sum -= window.popleft()
            share = 1.0 - self._loss_sum / (LOSS_WINDOW * len(self.drives))
            if share > self.loss_limit:
                raise DriveSilentError(
                    f"{100 * share:.0f} % of the drives' answers to the last {LOSS_WINDOW} "
                    f"SYNCs lost (limit {100 * self.loss_limit:.0f} %): motors stopped (a "
                    "lossy bus or adapter: termination, cabling, bus load, the adapter's "
                    "queue)")


def _nmt_message(node_id: int, event: str) -> str:
    if event == "boot-up":
        return (f"node {node_id} restarted (boot-up frame): motors stopped; its PDO "
                "mapping, limits and watches are gone (run the command again to "
                "configure it)")
    return (f"node {node_id} left NMT operational (its heartbeat says {event}; another "
            "master on the bus?): motors stopped")


def _floats(values: Sequence[float], k: int, kind: str) -> list[float]:
    out = list(map(float, values))
    if len(out) != k:
        raise DriveError(f"{kind} command for {len(out)} axes; the drives have {k}")
    return out


def _clip(x: float, lo: float, hi: float) -> float:
    """``min(max(x, lo), hi)``, the very float those builtins return, without their
    keyword parsing (every command is clipped, every cycle)."""
    if lo > x:
        x = lo
    return hi if hi < x else x


def _refuse_nan(kind: str, values: list[float]) -> None:
    """A NaN command (a planner's division by zero, say) would pass every clip: refused
    before it reaches a drive (an infinite one is clipped like any other)."""
    for v in values:
        if v != v:
            raise DriveError(f"{kind} command {values} is not a number: refused")

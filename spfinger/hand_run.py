"""Running a hand: every finger's drives on one bus, one SYNC, one coordinated motion.

The hand's drives are one :class:`~spfinger.drivers.finger.CANFinger` of all its axes
(16 for four fingers and a thumb), in the hand file's order, each finger its slice: one
SYNC per period, every drive's RPDO and TPDO in it, one host heartbeat the drives watch.
The motion (:func:`coordinated_targets`) takes every finger at once from its motor zeros
through two poses of its box and back, each segment a minimum-jerk move whose duration
the slowest axis of the whole hand sets (so all five start and arrive together), sampled
at the bus period; position targets go out every cycle.

:func:`run_simulated_hand` runs it against a simulated hand (:class:`spfinger.sim.hand.
SimulatedHand` behind simulated drives on an in-process bus): what comes back is each
finger's tracking (the true tip against the true tip at the commanded motors, as the
simulator shows it), the loop's timing, and the bus load measured from every frame a
listening node saw, against the budget. :func:`run_hand_on_bus` runs it on drives in
another process (``spfinger sim-drives --hand`` behind udp_multicast) or on a real bus.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["HandAxes", "HandRun", "coordinated_targets", "hand_axes", "run_hand_on_bus",
           "run_simulated_hand"]

_channels = itertools.count()


@dataclass(frozen=True)
class HandAxes:
    """Every drive of a hand as one axis list: node ids, units, limits, speed limits and
    each finger's slice of them."""

    node_ids: tuple[int, ...]
    units: tuple[Any, ...]
    limits: np.ndarray
    speed_limits: np.ndarray
    slices: dict[str, slice]


def hand_axes(hand: Any) -> HandAxes:
    """The axes of ``hand`` (a :class:`spfinger.hand.Hand`) in its file's finger order."""
    from spfinger.drivers.units import FINGER_UNITS

    ids, units, lim, vmax, slices = [], [], [], [], {}
    for f in hand.fingers:
        start = len(ids)
        ids.extend(f.node_ids)
        for m in f.mechanism.mechanism.motors:
            # m0 and m1 turn through the abduction's gearhead units; m2, m3 are the sliders'
            units.append(FINGER_UNITS[0] if m["kind"] == "rotary" else
                         FINGER_UNITS[int(m["name"][1]) - 1 if m["name"] in ("m2", "m3")
                                      else 1])
        lim.extend(f.mechanism.motor_limits)
        vmax.extend(f.mechanism.motor_speed_limits)
        slices[f.name] = slice(start, len(ids))
    return HandAxes(tuple(ids), tuple(units), np.array(lim), np.array(vmax), slices)


def _min_jerk(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n + 1)[1:, None]
    return a + (b - a) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def coordinated_targets(hand: Any, *, speed_share: float = 0.8,
                        poses: tuple[float, ...] = (0.3, 0.7)) -> np.ndarray:
    """Motor targets (T, k) every period for the whole hand: from the zeros (clipped into
    each box) through each finger's box at the fractions ``poses`` of every range, and
    back; each segment's duration set by the axis that needs longest at ``speed_share``
    of its speed limit (a minimum-jerk move peaks at 1.875× its mean speed)."""
    ax = hand_axes(hand)
    lo, hi = ax.limits[:, 0], ax.limits[:, 1]
    zeros = np.clip(np.concatenate([f.mechanism.motor_zeros for f in hand.fingers]), lo, hi)
    via = [zeros, *[lo + p * (hi - lo) for p in poses], zeros]
    out = [zeros[None, :]]
    for a, b in itertools.pairwise(via):
        seconds = float(np.max(1.875 * np.abs(b - a) / (speed_share * ax.speed_limits)))
        n = max(2, int(math.ceil(seconds / hand.period_s)))
        out.append(_min_jerk(a, b, n))
    # half a second at the end: the drives settle on the last target
    out.append(np.repeat(via[-1][None, :], int(round(0.5 / hand.period_s)), axis=0))
    return np.vstack(out)


@dataclass(frozen=True)
class HandRun:
    """What a hand run measured.

    Attributes
    ----------
    fingers : name → {"max_mm", "rms_mm", "final_mm", "end_mm" (per trial),
        "repeatability_mm"}: the true tip against the true tip at the commanded motors (the
        drives' following, as the simulator shows it), and the RMS spread of where the tip
        came to rest at the trials' ends.
    timing : the loop's (:meth:`CANFinger.timing`): cycles, rate, jitter, overruns.
    frames : per kind (sync, rpdo, tpdo, heartbeat, other) the frames on the bus during
        the motion; bus_load : measured from their bits (worst-case stuffing);
        budget_load : :class:`~spfinger.drivers.od.BusBudget`'s for the same bus.
    drives : how many.
    cpu_s_per_cycle : this process's CPU time per cycle (the loop, its receive and heartbeat
        threads; with in-process simulated drives their work on SYNC counts too).
    """

    fingers: dict[str, dict[str, float]]
    timing: dict[str, Any]
    frames: dict[str, int]
    bus_load: float
    budget_load: float
    drives: int
    bitrate: int
    period_s: float
    cpu_s_per_cycle: float


class _FrameCounter:
    """A python-can listener that counts the frames it hears by kind, and their bits on
    the wire (worst-case stuffing), between :meth:`begin` and :meth:`settle`."""

    def __init__(self) -> None:
        from spfinger.drivers.od import frame_bits
        from spfinger.sim.bridge import frame_class

        self._bits_of = [frame_bits(n) for n in range(9)]
        self._class = frame_class
        self.active = False
        self.frames = {"sync": 0, "rpdo": 0, "tpdo": 0, "heartbeat": 0, "other": 0}
        self.bits = 0
        self._syncs = 0
        self._syncs_before = 0

    def __call__(self, msg: Any) -> None:
        kind = self._class(msg.arbitration_id)
        if kind not in self.frames:           # NMT, EMCY, SDO: not the cycle's
            kind = "other"
        if kind == "sync":
            self._syncs += 1
        if not self.active:
            return
        # a listening node may hear the start-up's last frames after the loop has begun
        # (its receive thread, a loaded host): the host's own are told by the SYNCs heard
        # before them (a cycle's targets go before its SYNC); the drives' answers are
        # counted as they come (an in-process bus delivers them before the SYNC itself)
        if (kind == "sync" and self._syncs <= self._syncs_before) or (
                kind == "rpdo" and self._syncs < self._syncs_before):
            return
        self.frames[kind] += 1
        self.bits += self._bits_of[msg.dlc]

    on_message_received = __call__

    def begin(self, syncs_before: int) -> None:
        """Count from now on, but none of the start-up's ``syncs_before`` SYNCs or the
        targets sent with them. (A start-up SYNC this node lost opens the window a cycle
        late: frames missed, never one too many.)"""
        self._syncs_before = syncs_before
        self.active = True

    def settle(self, quiet_s: float = 0.05, limit_s: float = 1.0) -> None:
        """Stop counting once the cycle's frames have stopped coming (no SYNC, PDO for
        ``quiet_s``; at most ``limit_s``): the last cycles' frames may still be in the
        listening node's receive queue when the loop ends."""
        import time

        deadline = time.monotonic() + limit_s
        last = -1
        while time.monotonic() < deadline:
            now = self.frames["sync"] + self.frames["rpdo"] + self.frames["tpdo"]
            if now == last:
                break
            last = now
            time.sleep(quiet_s)
        self.active = False

    def on_error(self, exc: Exception) -> None:
        """python-can's listener interface: a bus error is the notifier's to report."""

    def stop(self) -> None:
        """python-can's listener interface: nothing to release."""


def _cycle_through(hand: Any, bus: Any, listen: Any, T: np.ndarray, *, realtime: bool,
                   heartbeat_s: float, heartbeat_timeout_s: float, silent_periods: int = 3,
                   after_sync: Any = None, progress: Any = None
                   ) -> tuple[dict[str, Any], dict[str, int], float, int, int]:
    """Every target row to every drive, one SYNC each; the loop's timing, the frames
    ``listen`` heard meanwhile by kind, their load, the cycles and the CPU time (ns)."""
    import time

    import can

    from spfinger.drivers.finger import CANFinger

    ax = hand_axes(hand)
    counter = _FrameCounter()
    notifier = None if listen is None else can.Notifier(listen, [counter], timeout=0.05)
    try:
        cf = CANFinger(bus, ax.limits, ax.speed_limits, node_ids=ax.node_ids, units=ax.units,
                       period=hand.period_s, bitrate=hand.bitrate, realtime=realtime,
                       host_id=hand.host_id, heartbeat_s=heartbeat_s,
                       heartbeat_timeout_s=heartbeat_timeout_s, silent_periods=silent_periods)
    except BaseException:
        if notifier is not None:
            notifier.stop()
        raise
    if listen is None:
        # a transport that echoes the host's own frames: the host's bus hears all a
        # listening node would, without a second socket's receive thread (2 ms of CPU a
        # cycle over udp_multicast, measured)
        cf.network.notifier.add_listener(counter)
    try:
        with cf:
            first = cf.cycles
            counter.begin(first)               # the start-up's frames are not the cycle
            cpu0 = time.process_time_ns()
            for k, row in enumerate(T):
                cf.command_positions(row)
                cf.sync()
                if after_sync is not None:
                    after_sync(k)
                if progress is not None and k % 100 == 0:
                    progress(f"  cycle {k} of {len(T)}")
            cpu = time.process_time_ns() - cpu0
            counter.settle()
            timing = cf.timing(first)
            cycles = cf.cycles - first
    finally:
        if notifier is not None:
            notifier.stop()
    frames, bits = counter.frames, counter.bits
    load = bits / (cycles * hand.period_s * hand.bitrate)
    timing["heartbeats_budgeted"] = realtime and cf.silent_periods > 0
    return timing, frames, load, cycles, cpu


def _budget(hand: Any, timing: dict[str, Any]) -> float:
    from spfinger.drivers.od import BusBudget

    return BusBudget(hand.bitrate, drives=hand.drives,
                     heartbeats=bool(timing["heartbeats_budgeted"])).load(hand.period_s)


def run_simulated_hand(hand: Any, truth: Any, *, realtime: bool = True, seed: int = 0,
                       effects: Any = None, targets: np.ndarray | None = None,
                       trials: int = 1, progress: Any = None) -> HandRun:
    """Run the coordinated motion on a simulated hand behind simulated drives in this
    process (an in-process bus).

    Parameters
    ----------
    hand : the hand (its parameter files are what the host believes: a calibrated hand
        moves to where the calibration says).
    truth : the hidden hand (:class:`spfinger.sim.hand.HandTruth`) the drives move.
    realtime : pace the loop to the hand's period (wall clock; off: as fast as it goes).
    targets : (T, k) motor targets (default :func:`coordinated_targets`).
    trials : the motion this many times in one session, back to back (each ends where it
        started): each finger's end error per trial and its repeatability, the spread of
        where its tip comes to rest (the paper's start-end measure, per finger).
    """
    from spfinger.drivers.bus import open_bus
    from spfinger.sim.can_drives import SimulatedBusDrives
    from spfinger.sim.hand import SimulatedHand

    ax = hand_axes(hand)
    one = coordinated_targets(hand) if targets is None else np.asarray(targets, float)
    T = np.vstack([one] * trials)
    ends = np.arange(1, trials + 1) * len(one) - 1
    sim = SimulatedHand(truth, effects=effects, period=hand.period_s, seed=seed)
    channel = f"spfinger-hand-{next(_channels)}"
    sim_bus = open_bus("synchronous", channel)
    drives = SimulatedBusDrives(sim_bus, sim, node_ids=ax.node_ids)
    listen = open_bus("synchronous", channel)      # a node that only counts what it hears
    bus = open_bus("synchronous", channel)
    joint_side = np.empty_like(T)

    def record(k: int) -> None:
        # where the linkage is (the tips follow after the run: the loop stays lean)
        joint_side[k] = [a.y for a in sim.axes]

    try:
        # in-process drives step only on SYNC (a dead host cannot leave them moving): the
        # heartbeat watch gets a second's patience a loaded machine never trips by accident
        timing, frames, load, cycles, cpu = _cycle_through(
            hand, bus, listen, T, realtime=realtime, heartbeat_s=0.25,
            heartbeat_timeout_s=1.0, after_sync=record, progress=progress)
    finally:
        drives.close()
        for b in (sim_bus, listen, bus):
            b.shutdown()
    fingers = {}
    for f in hand.fingers:
        s = ax.slices[f.name]
        got = truth.tips(f.name, joint_side[:, s])
        e = np.linalg.norm(got - truth.tips(f.name, T[:, s]), axis=1)
        rest = got[ends]
        fingers[f.name] = {"max_mm": float(e.max()), "rms_mm": float(np.sqrt(np.mean(e**2))),
                           "final_mm": float(e[-1]), "end_mm": e[ends].tolist(),
                           "repeatability_mm": float(np.sqrt(np.mean(np.sum(
                               (rest - rest.mean(axis=0)) ** 2, axis=1))))}
    return HandRun(fingers, timing, frames, float(load), _budget(hand, timing), hand.drives,
                   hand.bitrate, hand.period_s, cpu / 1e9 / max(cycles, 1))


def run_hand_on_bus(hand: Any, interface: str, channel: str | None = None,
                    bus_kwargs: dict[str, Any] | None = None, *, realtime: bool = True,
                    heartbeat_s: float = 0.02, heartbeat_timeout_s: float = 0.2,
                    silent_periods: int = 0, targets: np.ndarray | None = None,
                    progress: Any = None) -> HandRun:
    """Run the coordinated motion on drives elsewhere on a bus (``spfinger sim-drives --hand`` in
    another process, or the real hand): the loop's timing, its CPU per cycle and the bus
    load a listening node hears (on udp_multicast, which echoes every frame, the host's own
    bus; on an adapter, a second handle on it); the tracking is the drives' to tell
    (``fingers`` empty). ``heartbeat_timeout_s``: how long the drives wait for this host's
    heartbeat before they stop themselves; ``silent_periods``: as :class:`CANFinger`'s; the
    default 0 asks the drives for no heartbeat of their own every period, so a silent drive
    is found by its missing TPDOs (``watchdog_cycles``, 80 ms): sixteen simulated drives in
    one Python process do not keep up with sixteen heartbeats every 10 ms besides their PDOs
    (18 % of the answers lost on this machine), which real drives do."""
    from spfinger.drivers.bus import ECHOING, open_bus
    from spfinger.drivers.errors import DriveError

    T = coordinated_targets(hand) if targets is None else np.asarray(targets, float)
    kwargs = bus_kwargs or {}
    bus = open_bus(interface, channel, hand.bitrate, **kwargs)
    listen = None
    try:
        if interface not in ECHOING:
            # a second handle on the adapter, as a bus monitor would listen (an adapter
            # that allows one handle only is refused here, before anything moved)
            try:
                listen = open_bus(interface, channel, hand.bitrate, **kwargs)
            except DriveError as exc:
                raise DriveError(f"the bus load is measured on a second handle of the "
                                 f"adapter, a listening node: {exc}") from None
        timing, frames, load, cycles, cpu = _cycle_through(
            hand, bus, listen, T, realtime=realtime, heartbeat_s=heartbeat_s,
            heartbeat_timeout_s=heartbeat_timeout_s, silent_periods=silent_periods,
            progress=progress)
    finally:
        for b in (listen, bus):
            if b is not None:
                b.shutdown()
    return HandRun({}, timing, frames, float(load), _budget(hand, timing), hand.drives,
                   hand.bitrate, hand.period_s, cpu / 1e9 / max(cycles, 1))

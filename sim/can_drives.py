"""Simulated MC3001 drives on a CAN bus, backed by the simulated finger's motor physics.

Each drive is a ``canopen.LocalNode`` whose object dictionary comes from
:func:`spfinger.drivers.od.object_dictionary`, with its own CiA 402 state machine and modes. The
``canopen`` package's LocalNode does not react to SYNC, does not link PDOs to its data and
drops RTR, so the glue is here: RPDO frames are decoded into the drive's pending command,
and on SYNC every drive applies its command, the finger's physics advance one period, and
every drive answers with TPDO2 (statusword + position actual).

Fault injection (:class:`Faults`): drop or delay TPDOs, fall silent, send an EMCY.

Connection watch (CiA 301 heartbeat consumer, CiA 402 abort connection): once the host
writes 0x1016:01 (its node id and a timeout) a drive watches the host's heartbeat; from the
first heartbeat on, a gap longer than the timeout runs the abort-connection option 0x6007
(1 fault, 2 disable voltage, 3 quick stop) and sends EMCY 0x8130, on wall-clock time. With
``clock="wall"`` (drives in a process of their own) the motors also move on wall-clock time,
whether or not SYNC comes, so a dead host is a real event for them: they run on at their
last command until the watch stops them. With ``clock="sync"`` (in-process studies) the
physics step once per SYNC, on simulated time.
"""

from __future__ import annotations

import random
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from spfinger.drivers.od import (
    CW,
    EMCY_BASE,
    OD,
    RPDOS,
    STATUS,
    SYNC_ID,
    TPDOS,
    command_of,
    object_dictionary,
)
from spfinger.drivers.units import AxisUnits
from spfinger.sim.drive import AxisDrive
from spfinger.sim.finger import SimulatedFinger

__all__ = ["Faults", "SimulatedBusDrives", "SimulatedMC3001"]

_SUPPORTED = {1, 3, 8, 9}


@dataclass
class Faults:
    """Injected misbehaviour of one drive."""

    drop_probability: float = 0.0     # each TPDO lost with this probability
    delay_cycles: int = 0             # TPDOs sent this many SYNCs late
    silent: bool = False              # no TPDO, no SDO answer: a dead node
    corrupt_probability: float = 0.0  # a TPDO's position with one high bit flipped
    seed: int = 0
    _rng: random.Random = field(default_factory=random.Random, repr=False)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)


class SimulatedMC3001:
    """One simulated drive node."""

    def __init__(self, network: Any, node_id: int, axis: AxisDrive, units: AxisUnits,
                 faults: Faults | None = None) -> None:
        import canopen

        self.node_id = node_id
        self.axis = axis
        self.units = units
        self.faults = faults or Faults()
        self.network = network
        self.node = canopen.LocalNode(node_id, object_dictionary(node_id))
        network.add_node(self.node)
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        self.state = "switch on disabled"
        self.mode = 0
        self.controlword = 0
        self.target_position = 0
        self.target_velocity = 0
        self.frames_applied = 0
        self._late: list[tuple[int, bytes]] = []
        self._lock = threading.Lock()
        self.abort_option = 1
        self.position_limits: list[int | None] = [None, None]   # 0x607D:01/02, counts
        self.watch_host: int | None = None       # host node id whose heartbeat is watched
        self.watch_timeout = 0.0                 # s
        self.last_heartbeat: float | None = None
        for n, (cob, _) in RPDOS.items():
            network.subscribe(cob + node_id, self._rpdo_handler(n))
        # a silent node answers no SDO either: gate the SDO server's request handler
        sdo_rx = 0x600 + node_id
        serve = self.node.sdo.on_request
        network.unsubscribe(sdo_rx)
        network.subscribe(sdo_rx, lambda *a: None if self.faults.silent else serve(*a))

    # -- SDO --------------------------------------------------------------------------------
    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        if index == OD.STATUSWORD:
            return STATUS[self.state] | 0x0200  # bit 9: remote
        if index == OD.MODES_DISPLAY:
            return self.mode
        if index == OD.POSITION_ACTUAL:
            return self.units.to_counts(self.axis.read())
        if index == OD.VELOCITY_ACTUAL:
            return int(round(self.axis.v * self.units.counts_per_unit))
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        from canopen import SdoAbortedError

        value = od.decode_raw(data)
        with self._lock:
            if index == OD.MODES:
                if value not in _SUPPORTED:
                    raise SdoAbortedError(0x06090030)  # value range of parameter exceeded
                self.mode = value
            elif index == OD.SOFTWARE_LIMITS and subindex in (1, 2):
                self.position_limits[subindex - 1] = value
            elif index == OD.ABORT_CONNECTION:
                if value not in (0, 1, 2, 3):
                    raise SdoAbortedError(0x06090030)
                self.abort_option = value
            elif index == OD.CONSUMER_HEARTBEAT and subindex == 1:
                self._watch(value >> 16 & 0x7F, (value & 0xFFFF) / 1000.0)
            elif index == OD.CONTROLWORD:
                self._controlword(value)
            elif index == OD.TARGET_POSITION:
                self.target_position = value
            elif index == OD.TARGET_VELOCITY:
                self.target_velocity = value

    # -- connection watch -------------------------------------------------------------------
    def _watch(self, host: int, timeout_s: float) -> None:
        """Arm (or, with a zero time, disarm) the heartbeat consumer of ``host``."""
        if self.watch_host is not None:
            self.network.unsubscribe(0x700 + self.watch_host)
        self.last_heartbeat = None
        if host == 0 or timeout_s == 0:
            self.watch_host = None
            return
        self.watch_host, self.watch_timeout = host, timeout_s
        self.network.subscribe(0x700 + host, self._on_heartbeat)

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.last_heartbeat = time.monotonic()

    def check_connection(self, now: float) -> None:
        """Called every few ms: run the abort-connection option when the host fell silent."""
        if self.watch_host is None or self.last_heartbeat is None or self.faults.silent:
            return
        if now - self.last_heartbeat <= self.watch_timeout:
            return
        with self._lock:
            self.last_heartbeat = None          # one event per loss; a new heartbeat re-arms
            if self.state == "operation enabled":
                if self.abort_option == 3:
                    self.state = "quick stop active"
                    self.axis.quick_stop()
                elif self.abort_option == 2:
                    self.state = "switch on disabled"
                    self.axis.command_velocity(0.0)
                elif self.abort_option == 1:
                    self._fault_reaction()
        self._send_emcy_frame(0x8130, 0x11)     # heartbeat (life guard) error

    # -- PDO --------------------------------------------------------------------------------
    def _rpdo_handler(self, n: int):
        def handler(can_id: int, data: bytearray, timestamp: float) -> None:
            if self.faults.silent:
                return
            with self._lock:
                cw = struct.unpack_from("<H", data, 0)[0]
                if n == 2:
                    self.target_position = struct.unpack_from("<i", data, 2)[0]
                elif n == 3:
                    self.target_velocity = struct.unpack_from("<i", data, 2)[0]
                self._controlword(cw)
                self.frames_applied += 1
        return handler

    def _controlword(self, cw: int) -> None:
        """The CiA 402 state table (transitions 2-16): bits 0-3 and 7 by mask, fault reset
        on the rising edge of bit 7 only."""
        s, previous = self.state, self.controlword
        self.controlword = cw
        if s == "fault":
            if cw & CW.FAULT_RESET and not previous & CW.FAULT_RESET:
                self.state = "switch on disabled"                      # 15
            return
        if s == "fault reaction active":
            return                      # the reaction runs to its end whatever is commanded
        cmd = command_of(cw)
        if cmd == "disable voltage":
            self.state = "switch on disabled"                          # 7, 9, 10, 12
        elif cmd == "quick stop":
            if s == "operation enabled":
                self.state = "quick stop active"                       # 11
                self.axis.quick_stop()
            elif s in ("ready to switch on", "switched on"):
                self.state = "switch on disabled"                      # 7, 10
        elif cmd == "shutdown" and s in ("switch on disabled", "switched on",
                                         "operation enabled"):
            self.state = "ready to switch on"                          # 2, 6, 8
        elif cmd == "switch on" and s in ("ready to switch on", "operation enabled"):
            self.state = "switched on"                                 # 3, 5
        elif cmd == "enable operation" and s in ("switched on", "quick stop active"):
            self.state = "operation enabled"                           # 4, 16
        elif cmd == "enable operation" and s == "ready to switch on":
            self.state = "operation enabled"       # 3 + 4 in one frame, as drives accept
        if self.state != "operation enabled" and s == "operation enabled" \
                and self.state != "quick stop active":
            self.axis.command_velocity(0.0)

    def apply(self) -> None:
        """At SYNC: hand the pending command to the motor."""
        with self._lock:
            if self.state == "quick stop active" and abs(self.axis.v) < 1e-12:
                # quick-stop option code 2 (the CiA 402 default): once stopped, the drive
                # passes to "switch on disabled"
                self.state = "switch on disabled"
            if self.state == "fault reaction active" and abs(self.axis.v) < 1e-12:
                self.state = "fault"                                   # 14
            if self.state != "operation enabled":
                if self.state != "quick stop active":
                    self.axis.command_velocity(0.0)
                return
            cpu = self.units.counts_per_unit
            lo, hi = self.position_limits
            if self.mode in (1, 8):
                # 0x607D, the drive's own last line of defence: a target past a software
                # limit is held at the limit
                target = self.target_position
                if lo is not None and hi is not None and lo <= hi:
                    target = min(max(target, lo), hi)
                self.axis.command_position(self.units.from_counts(target))
            elif self.mode in (3, 9):
                v = self.target_velocity / cpu
                pos = self.units.to_counts(self.axis.feedback())
                if (hi is not None and pos >= hi and v > 0) or \
                        (lo is not None and pos <= lo and v < 0):
                    v = 0.0          # at a software limit: no further out
                self.axis.command_velocity(v)

    def send_tpdo(self) -> None:
        """After the physics step: TPDO2, statusword + position actual (counts)."""
        f = self.faults
        if f.silent:
            return
        sw = STATUS.get(self.state, 0) | 0x0200
        data = struct.pack("<Hi", sw, self.units.to_counts(self.axis.read()))
        cob = TPDOS[2][0] + self.node_id
        if not (f.delay_cycles or f.drop_probability or f.corrupt_probability):
            self.network.send_message(cob, data)
            return
        if f.delay_cycles:
            self._late.append((cob, data))
            if len(self._late) <= f.delay_cycles:
                return
            cob, data = self._late.pop(0)
        if f.drop_probability and f._rng.random() < f.drop_probability:
            return
        if f.corrupt_probability and f._rng.random() < f.corrupt_probability:
            # a bit error the CRC missed (or a faulty encoder): bit 20-27 of the position
            pos = struct.unpack_from("<i", data, 2)[0] ^ (1 << f._rng.randrange(20, 28))
            data = data[:2] + struct.pack("<i", pos)
        self.network.send_message(cob, data)

    def send_emcy(self, code: int = 0x2310, register: int = 0x01) -> None:
        """An emergency frame (default: overcurrent), and the drive reacts to the fault."""
        with self._lock:
            self._fault_reaction()
        self._send_emcy_frame(code, register)

    def _fault_reaction(self) -> None:
        """A fault (the caller holds the lock): brake on the quick-stop ramp ("fault
        reaction active"), then sit in "fault" once stopped (CiA 402 transitions 13, 14)."""
        self.state = "fault reaction active" if abs(self.axis.v) > 1e-12 else "fault"
        self.axis.quick_stop()

    def _send_emcy_frame(self, code: int, register: int) -> None:
        self.network.send_message(EMCY_BASE + self.node_id,
                                  struct.pack("<HB5s", code, register, b"\0" * 5))


class SimulatedBusDrives:
    """The finger's three simulated drives on one CAN network.

    Parameters
    ----------
    bus : a python-can bus (``open_bus("synchronous", ch)``, python-can's ``virtual``, ...).
    finger : the simulated finger whose axes the drives move (its period is the cycle).
    node_ids : drive node ids for m1, m2, m3.
    sync_loss : probability that a SYNC is lost before it reaches the drives (they keep
        their targets and do not answer that cycle; their motors run on).
    """

    def __init__(self, bus: Any, finger: SimulatedFinger,
                 node_ids: tuple[int, int, int] = (1, 2, 3),
                 faults: dict[int, Faults] | None = None, clock: str = "sync",
                 sync_loss: float = 0.0, seed: int = 0) -> None:
        import canopen

        if clock not in ("sync", "wall"):
            raise ValueError(f"clock is 'sync' or 'wall' (got {clock!r})")
        self.clock = clock
        self._physics = threading.Lock()
        self._stop = threading.Event()
        self.finger = finger
        self.network = canopen.Network(bus)
        # the notifier's receive timeout is how long stopping it can take (default 1 s)
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.connect()  # the bus is open already: this starts the notifier
        self.drives = [SimulatedMC3001(self.network, nid, finger.axes[i], finger.axes[i].units,
                                       (faults or {}).get(nid))
                       for i, nid in enumerate(node_ids)]
        self.syncs = 0
        # a SYNC lost on the bus: the drives neither take up new targets nor answer that
        # cycle, while their motors run on (with clock="sync" time still passes)
        self.sync_loss = float(sync_loss)
        self.syncs_lost = 0
        self._sync_rng = random.Random(seed)
        self.network.subscribe(SYNC_ID, self._on_sync)
        self._threads = [threading.Thread(target=self._watch_loop, daemon=True,
                                          name="sim-drives-watch")]
        if clock == "wall":
            self._threads.append(threading.Thread(target=self._physics_loop, daemon=True,
                                                  name="sim-drives-physics"))
        for t in self._threads:
            t.start()

    def _step(self) -> None:
        with self._physics:
            for d in self.drives:
                d.apply()
            self.finger.sync()

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.sync_loss and self._sync_rng.random() < self.sync_loss:
            with self._physics:
                self.syncs_lost += 1
                if self.clock == "sync":
                    self.finger.sync()
            return
        with self._physics:
            if self.clock == "sync":
                for d in self.drives:
                    d.apply()
                self.finger.sync()
            self.syncs += 1
            for d in self.drives:
                d.send_tpdo()

    def _physics_loop(self) -> None:
        """clock="wall": the motors move every period of wall-clock time, SYNC or not."""
        period = self.finger.period
        nxt = time.monotonic()
        while not self._stop.is_set():
            nxt += period
            self._step()
            wait = nxt - time.monotonic()
            if wait > 0:
                self._stop.wait(wait)
            else:
                nxt = time.monotonic()          # fell behind: keep the period from here

    def _watch_loop(self) -> None:
        # a tenth of the shortest armed timeout (2-50 ms): a loss is caught within 10 % of
        # its timeout, and in-process studies (1 s timeouts) are not woken every 2 ms
        while not self._stop.wait(self._watch_interval()):
            now = time.monotonic()
            for d in self.drives:
                d.check_connection(now)

    def _watch_interval(self) -> float:
        armed = [d.watch_timeout for d in self.drives if d.watch_host is not None]
        return min(max(0.1 * min(armed), 0.002), 0.05) if armed else 0.05

    def drive(self, node_id: int) -> SimulatedMC3001:
        return next(d for d in self.drives if d.node_id == node_id)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(1.0)
        if self.network.notifier is not None:
            self.network.notifier.stop()

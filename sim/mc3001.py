"""One simulated Faulhaber MC3001: a CiA 301/402 device on canopen's ``LocalNode``.

The object dictionary is the shipped EDS (``spfinger.drivers.od.object_dictionary``), read
by canopen's own EDS reader; canopen's SDO server answers, with access rights from the EDS.
canopen's ``LocalNode`` does not react to SYNC, does not link PDOs to its data, treats every
array sub-index as present and drops RTR frames, so what a device does besides answering
SDO is here:

- NMT (CiA 301): boot-up frame, then pre-operational; PDOs only in operational, no SDO in
  stopped; reset node (every object to its EDS default, the 402 state machine too) and
  reset communication (0x1000-0x1FFF) each end in a new boot-up; heartbeat producer
  (0x1017, canopen's ``NmtSlave``) and consumer (0x1016), node guarding (0x100C/0x100D,
  RTR answered with the toggle bit), and a SYNC watch (0x1006: no SYNC for
  :data:`SYNC_WATCH_PERIODS` communication cycle periods, and at least 0.1 s).
- PDOs from 0x1400-0x1A03: COB-IDs, transmission types and mappings honoured; invalid
  changes refused with the CiA 301 abort codes (COB-ID change while valid, mapping while
  valid or sub-index 0 not zero, object not mappable, more than 64 bits, reserved
  transmission types); synchronous TPDOs every n-th SYNC, acyclic (0) on change at SYNC,
  event-driven (254/255) on change (inhibit time) and by event timer; synchronous RPDOs
  taken up at the next SYNC, event-driven ones at once.
- SDO: values outside the EDS limits and sub-indices an array does not have are refused.
- CiA 402: the state table by mask, fault reset on the rising edge of bit 7, "fault reaction
  active" on the quick-stop ramp before "fault", quick-stop option codes 2 and 6 (0x605A),
  modes PP (set-point on the rising edge of bit 4, bit 6 relative, set-point acknowledge
  and target reached in the statusword), PV, CSP, CSV and homing (0x6098: 37/35 the current
  position, -1/-2 to the mechanical stop below/above, as the MC3001's hard-stop homing as
  we understand it), software position limits (0x607D) enforced, the factor group
  (0x608F/0x6091/0x6092: user units ↔ the encoder's increments), abort-connection option
  0x6007 run on heartbeat, guarding or SYNC loss, NMT stopped and resets, with EMCY, error
  register 0x1001, error code 0x603F and the error history 0x1003.

The physics is the simulated finger's axis (:class:`spfinger.sim.drive.AxisDrive`); the
bus-level glue (who calls :meth:`SimulatedMC3001.on_sync` and when) is
:class:`spfinger.sim.can_drives.SimulatedBusDrives`.
"""

from __future__ import annotations

import functools
import math
import random
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, ClassVar

from spfinger.drivers.od import ABORT, CW, OD, STATUS, command_of, object_dictionary
from spfinger.drivers.units import AxisUnits
from spfinger.sim.drive import AxisDrive

__all__ = ["SYNC_WATCH_PERIODS", "Faults", "SimulatedMC3001"]

_PRE, _OPERATIONAL, _STOPPED = 127, 5, 4
#: the modes the simulation runs (the EDS's 0x6502 lists cyclic torque too, which the
#: MC 3001 has and the simulation, without a torque model, refuses)
_SUPPORTED_MODES = {1, 3, 6, 8, 9}
_PDO_NUMBERS = (1, 2, 3, 4)
_STORE, _RESTORE = 0x1010, 0x1011
_SAVE, _LOAD = 0x65766173, 0x64616F6C      # "save", "load" (CiA 301 signatures)
_FACTOR_GROUP = (OD.ENCODER_RESOLUTION, OD.GEAR_RATIO, OD.FEED_CONSTANT)
_HOMING_METHODS = {35, 37, -1, -2}
#: 0x605A: 1/5 brake on the profile deceleration 0x6084, 2/6 on the quick-stop
#: deceleration 0x6085; 1/2 then "switch on disabled", 5/6 stay in "quick stop active"
#: (from where "enable operation" resumes, transition 16: only these allow it)
_QUICK_STOP_OPTIONS = {1, 2, 5, 6}
#: a SYNC missing for this many communication cycle periods (0x1006), and at least
#: SYNC_WATCH_MIN_S, is a lost connection
SYNC_WATCH_PERIODS = 20
SYNC_WATCH_MIN_S = 0.1
_TARGET_WINDOW = 2          # counts: "target reached" in profile position
_STALL_STEPS = 5            # physics steps without motion that make a mechanical stop

_FORMATS = {0x1: "B", 0x2: "b", 0x3: "h", 0x4: "i", 0x5: "B", 0x6: "H", 0x7: "I"}


@dataclass
class Faults:
    """Injected misbehaviour of one drive."""

    drop_probability: float = 0.0     # each cyclic TPDO lost with this probability
    delay_cycles: int = 0             # cyclic TPDOs sent this many SYNCs late
    silent: bool = False              # no frame, no SDO answer: a dead node
    #: its cable pulled: silent, and deaf to the bus too (no SYNC, no heartbeat, no RPDO);
    #: unlike a dead node its own watches still run, so it stops itself
    unplugged: bool = False
    corrupt_probability: float = 0.0  # a TPDO's bytes 2-5 (the position) with a high bit flipped
    # a cyclic TPDO that misses its cycle: held back and sent when the host's next RPDO
    # arrives (just before the next SYNC), the drive's next cyclic TPDO then lost
    late_probability: float = 0.0
    seed: int = 0
    _rng: random.Random = field(default_factory=random.Random, repr=False)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)


@dataclass
class _Pdo:
    """One PDO as its communication and mapping objects define it."""

    number: int
    cob: int
    valid: bool
    ttype: int
    fmt: struct.Struct
    entries: list[tuple[int, int]]
    getters: list[Any]                # each mapped object's current value, in order
    setters: list[Any]                # (RPDO) what takes each mapped value, in order
    inhibit_s: float = 0.0
    event_s: float = 0.0
    last: bytes | None = None
    sent_at: float = -1e9
    pending: bytes | None = None      # a synchronous RPDO waiting for its SYNC
    handler: Any = None


def _drive_node(node_id: int, od: Any, drive: SimulatedMC3001) -> Any:
    """A ``LocalNode`` that tells the drive about every value once it is stored (so PDO
    tables and factors are rebuilt from what the SDO server wrote)."""
    import canopen

    class _Node(canopen.LocalNode):
        def set_data(self, index: int, subindex: int, data: bytes,
                     check_writable: bool = False) -> None:
            super().set_data(index, subindex, data, check_writable)
            drive._stored(index, subindex)

    return _Node(node_id, od)


class SimulatedMC3001:
    """One simulated drive node on a connected ``canopen.Network``.

    ``on_armed`` is called whenever a watch (heartbeat consumer, guarding, SYNC watch) or
    an event timer is set up or changed, so that whoever calls :meth:`watch` can look at
    the new times at once instead of at the end of its current wait.
    """

    def __init__(self, network: Any, node_id: int, axis: AxisDrive, units: AxisUnits,
                 faults: Faults | None = None,
                 on_armed: Callable[[], None] | None = None) -> None:
        self.node_id = node_id
        self._on_armed = on_armed or (lambda: None)
        self.axis = axis
        self.units = units
        self.faults = faults or Faults()
        self.network = network
        self._lock = threading.RLock()
        self.od = object_dictionary(node_id)
        self.node = _drive_node(node_id, self.od, self)
        network.add_node(self.node)
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        # the SDO server answers only when the node is neither silent nor stopped, and NMT
        # commands come here (canopen's slave only sets a state)
        sdo_rx = 0x600 + node_id
        serve = self.node.sdo.on_request
        network.unsubscribe(sdo_rx)
        network.subscribe(sdo_rx, lambda *a: None if self._deaf() else serve(*a))
        network.unsubscribe(0, self.node.nmt.on_command)
        network.subscribe(0, self._on_nmt)
        self._rpdos: dict[int, _Pdo] = {}
        self._tpdos: dict[int, _Pdo] = {}
        self._pdos_dirty = False          # PDO objects written since the tables were built
        self._synced: list[_Pdo] = []
        self._events: list[_Pdo] = []
        self._sync_rpdos: list[_Pdo] = []
        self._late: list[tuple[int, bytes]] = []
        self._straggler: tuple[int, bytes] | None = None
        self._drop_next = False
        self._hushed = False              # the heartbeat stopped by a silent fault
        self.frames_applied = 0
        self.syncs_seen = 0
        self._reset_application()
        self._boot()

    # -- NMT ------------------------------------------------------------------------------
    @property
    def nmt_state(self) -> int:
        return self.node.nmt._state            # canopen's NmtSlave keeps it; no setter

    def _deaf(self) -> bool:
        return self.faults.silent or self.nmt_state == _STOPPED

    def _boot(self) -> None:
        """Boot-up frame, then pre-operational (canopen's slave starts the heartbeat)."""
        nmt = self.node.nmt
        nmt.send_command(0x81)                 # state 0: sends the boot-up frame
        nmt.send_command(0x80)                 # pre-operational, heartbeat from 0x1017

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 2 or data[1] not in (0, self.node_id) or self.faults.silent:
            return
        cmd = data[0]
        if cmd in (0x02, 0x81, 0x82):
            # CiA 402: NMT stopped and resets are connection events for 0x6007
            self._connection_lost(emcy=None)
        if cmd in (0x81, 0x82):
            with self._lock:
                self.node.nmt.stop_heartbeat()
                if cmd == 0x81:
                    self.node.data_store.clear()
                    self._reset_application()
                else:
                    for index in [i for i in self.node.data_store if 0x1000 <= i < 0x2000]:
                        del self.node.data_store[index]
                    self._reset_communication()
            self._boot()
        elif cmd in (0x01, 0x02, 0x80):
            self.node.nmt.on_command(can_id, data, timestamp)
            if self._pdos_dirty and self.nmt_state == _OPERATIONAL:
                with self._lock:
                    self._rebuild_pdos()

    def _reset_application(self) -> None:
        """Power-on values of everything (the data store is already cleared)."""
        self.state = "switch on disabled"
        self.mode = 0
        self.controlword = 0
        self.target_position = 0       # user units
        self.target_velocity = 0       # user units/s
        self._setpoint: int | None = None   # profile position: the accepted set-point
        self._homing = ""               # "", "running", "attained", "error"
        self._stall = 0
        self._zero = 0                  # increments of the encoder at user position 0
        self.error_code = 0
        self.error_register = 0
        self._history: list[int] = []
        self.axis.command_velocity(0.0)
        self._refresh_application()
        self._reset_communication()

    def _reset_communication(self) -> None:
        self.watch_host: int | None = None
        self.watch_timeout = 0.0
        self.last_heartbeat: float | None = None
        self._guard_seen: float | None = None
        self._guard_toggle = 0
        self._last_sync: float | None = None
        self._sync_count = 0
        self._refresh_watches()
        self._rebuild_pdos()

    def _refresh_watches(self) -> None:
        """The guarding life time and the SYNC watch, s (0: not armed), from 0x100C,
        0x100D and 0x1006: read when written, not on every tick of the watch thread."""
        self._life_s = self.value(OD.GUARD_TIME) * self.value(OD.LIFE_TIME_FACTOR) * 1e-3
        period = self.value(OD.CYCLE_PERIOD) * 1e-6
        self._sync_watch_s = (max(SYNC_WATCH_PERIODS * period, SYNC_WATCH_MIN_S)
                              if period > 0 else 0.0)
        self._on_armed()

    # -- object values ---------------------------------------------------------------------
    def value(self, index: int, subindex: int = 0) -> int:
        """An object's value as an SDO upload reads it: live for the process objects
        (statusword, positions, ...), else as stored, else the EDS's.

        The same order as canopen's ``LocalNode.get_data``, read here directly: the drive
        reads its own settings hundreds of times while a master configures it, and the
        server's path (object lookup, sub-index checks, encoding and decoding) was most of
        what opening a simulated bus cost."""
        live = self._live_value(index, subindex)
        if live is not None:
            return live
        obj = self.od[index]
        if subindex or hasattr(obj, "subindices"):
            obj = obj[subindex]
        raw = self.node.data_store.get(index, {}).get(subindex)
        if raw is not None:
            return obj.decode_raw(raw)
        stated = obj.value if obj.value is not None else obj.default
        if stated is None:
            from canopen import SdoAbortedError

            raise SdoAbortedError(0x060A0023)             # resource not available
        return stated

    def _refresh_application(self) -> None:
        """Cache what the cyclic path reads: limits, factor, options."""
        lo, hi = self.value(OD.SOFTWARE_LIMITS, 1), self.value(OD.SOFTWARE_LIMITS, 2)
        self.position_limits = (lo, hi)
        # increments per user unit (CiA 402 factor group): encoder increments per motor
        # revolution x motor revolutions per shaft revolution / feed per shaft revolution
        res = Fraction(self.value(OD.ENCODER_RESOLUTION, 1), self.value(OD.ENCODER_RESOLUTION, 2))
        gear = Fraction(self.value(OD.GEAR_RATIO, 1), self.value(OD.GEAR_RATIO, 2))
        feed = Fraction(self.value(OD.FEED_CONSTANT, 1), self.value(OD.FEED_CONSTANT, 2))
        self.factor = float(res * gear / feed)
        self.abort_option = self.value(OD.ABORT_CONNECTION)

    def _to_user(self, increments: float) -> int:
        return round((increments - self._zero) / self.factor)    # (round() gives an int)

    def _to_increments(self, user: float) -> float:
        return user * self.factor + self._zero

    def position_actual(self) -> int:
        """0x6064 in user units."""
        return self._to_user(self.units.to_counts(self.axis.read()))

    def statusword(self) -> int:
        state = self.state
        sw = STATUS.get(state, 0) | 0x0200                      # bit 9: remote
        if state != "operation enabled":
            return sw
        mode = self.mode
        if mode == 8 or mode == 9:
            return sw | 0x1000                                  # following the command
        if mode == 1:
            if self.controlword & CW.NEW_SETPOINT:
                sw |= 0x1000                                    # set-point acknowledge
            target = self._limited(self._setpoint)
            if target is not None and abs(self.axis.v) < 1e-12 and abs(
                    self._to_user(self.units.to_counts(self.axis.feedback()))
                    - target) <= _TARGET_WINDOW:
                sw |= 0x0400                                    # target reached
        elif mode == 6:
            sw |= {"attained": 0x1400, "error": 0x2000}.get(self._homing, 0)
        return sw

    _READERS: ClassVar[dict[int, Any]] = {OD.STATUSWORD: statusword,
                                         OD.POSITION_ACTUAL: position_actual}

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        self._check_subindex(index, subindex)
        return self._live_value(index, subindex)

    def _live_value(self, index: int, subindex: int) -> int | None:
        """The process objects' values, as the drive has them now (None for the rest)."""
        reader = self._READERS.get(index)
        if reader is not None:
            return reader(self)
        if index == OD.MODES_DISPLAY:
            return self.mode
        if index == OD.VELOCITY_ACTUAL:
            return int(round(self.axis.v * self.units.counts_per_unit / self.factor))
        if index == OD.ERROR_REGISTER:
            return self.error_register
        if index == OD.ERROR_CODE:
            return self.error_code
        if index == OD.ERROR_HISTORY:
            return len(self._history) if subindex == 0 else (
                self._history[subindex - 1] if subindex <= len(self._history) else 0)
        # what an RPDO wrote reads back by SDO too (the mapped objects live here)
        if index == OD.TARGET_VELOCITY:
            return self.target_velocity
        if index == OD.TARGET_POSITION:
            return self.target_position
        if index == OD.CONTROLWORD:
            return self.controlword
        if index in (_STORE, _RESTORE) and subindex >= 1:
            return 1                      # CiA 301: saves / restores on command
        return None

    def _check_subindex(self, index: int, subindex: int) -> None:
        from canopen import SdoAbortedError
        from canopen.objectdictionary import ODArray

        obj = self.od.get(index)
        # canopen makes up any sub-index of an array from its first, and answers a VAR's
        # sub-index 1 with the VAR; a device has only its own
        if isinstance(obj, ODArray) and subindex not in obj.subindices:
            raise SdoAbortedError(ABORT.NO_SUBINDEX)
        if obj is not None and subindex and not hasattr(obj, "subindices"):
            raise SdoAbortedError(ABORT.NO_SUBINDEX)

    # -- SDO writes ------------------------------------------------------------------------
    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        """Check a write before canopen stores it; act on the 402 objects."""
        from canopen import SdoAbortedError

        self._check_subindex(index, subindex)
        value = od.decode_raw(data)
        if od.max is not None and value > od.max:
            raise SdoAbortedError(ABORT.VALUE_HIGH)
        if od.min is not None and value < od.min:
            raise SdoAbortedError(ABORT.VALUE_LOW)
        with self._lock:
            if 0x1400 <= index <= 0x1BFF:
                self._check_pdo_write(index, subindex, value)
            elif index == OD.ERROR_HISTORY:
                if value != 0:
                    raise SdoAbortedError(ABORT.VALUE_RANGE)
                self._history.clear()
            elif index == OD.SYNC_COB_ID and value & 0x7FFFFFFF != 0x80:
                raise SdoAbortedError(ABORT.VALUE_RANGE)      # SYNC consumer on 0x80 only
            elif index in _FACTOR_GROUP and value == 0:
                raise SdoAbortedError(ABORT.VALUE_RANGE)
            elif index == OD.MODES and value not in _SUPPORTED_MODES:
                raise SdoAbortedError(ABORT.VALUE_RANGE)
            elif index == OD.HOMING_METHOD and value not in _HOMING_METHODS:
                raise SdoAbortedError(ABORT.VALUE_RANGE)
            elif index == OD.QUICK_STOP_OPTION and value not in _QUICK_STOP_OPTIONS:
                raise SdoAbortedError(ABORT.VALUE_RANGE)
            elif index in (_STORE, _RESTORE) and subindex >= 1 and value != (
                    _SAVE if index == _STORE else _LOAD):
                raise SdoAbortedError(ABORT.NOT_STORED)   # not the signature (CiA 301)
            elif index == OD.CONSUMER_HEARTBEAT and subindex == 1:
                self._watch(value >> 16 & 0x7F, (value & 0xFFFF) / 1000.0)
            elif self._write_process_value(index, value):
                self._send_events(time.monotonic())

    def _write_process_value(self, index: int, value: int) -> bool:
        """The objects the cyclic path acts on (from SDO or an RPDO); False for others."""
        setter = self._PROCESS_VALUES.get(index)
        if setter is None:
            return False
        setter(self, value)
        return True

    def _set_target_position(self, value: int) -> None:
        self.target_position = value

    def _set_target_velocity(self, value: int) -> None:
        self.target_velocity = value

    def _set_mode(self, value: int) -> None:
        if value in _SUPPORTED_MODES and value != self.mode:
            self.mode = value
            self._homing, self._setpoint = "", None

    def _store_mapped(self, index: int, sub: int, value: int) -> None:
        """A mapped object that is not a process value: stored as an SDO write would."""
        obj = self.od[index]
        obj = obj[sub] if hasattr(obj, "subindices") else obj
        self.node.data_store.setdefault(index, {})[sub] = obj.encode_raw(value)

    def _stored(self, index: int, subindex: int) -> None:
        """After canopen stored a write: rebuild what depends on it."""
        if 0x1400 <= index <= 0x1BFF:
            # PDOs run only in "operational": a master maps them in "pre-operational",
            # dozens of writes, and the tables are rebuilt once, on the way to operational
            if self.nmt_state == _OPERATIONAL:
                self._rebuild_pdos()
            else:
                self._pdos_dirty = True
        elif index in (OD.SOFTWARE_LIMITS, *_FACTOR_GROUP, OD.ABORT_CONNECTION):
            self._refresh_application()
        elif index in (OD.GUARD_TIME, OD.LIFE_TIME_FACTOR, OD.CYCLE_PERIOD):
            if index != OD.CYCLE_PERIOD:
                self._guard_seen = None
            self._refresh_watches()

    # -- PDO configuration -----------------------------------------------------------------
    def _check_pdo_write(self, index: int, subindex: int, value: int) -> None:
        """CiA 301 rules for the PDO objects (abort codes as CANopen stacks use them)."""
        from canopen import SdoAbortedError

        rx = index < 0x1800
        comm = index & 0x0200 == 0          # 0x14xx / 0x18xx vs 0x16xx / 0x1Axx
        base = index & 0x01FF
        comm_index = (0x1400 if rx else 0x1800) + base
        cob_now = self.value(comm_index, 1)
        valid_now = not cob_now & 0x80000000
        if comm:
            if subindex == 1:
                if value & 0x20000000:
                    raise SdoAbortedError(ABORT.VALUE_RANGE)      # 29-bit ids: not here
                if valid_now and not value & 0x80000000 and \
                        (value & 0x7FF) != (cob_now & 0x7FF):
                    raise SdoAbortedError(ABORT.VALUE_RANGE)      # change only while invalid
            elif subindex == 2:
                if 240 < value < 254:          # reserved, or RTR-only (not supported)
                    raise SdoAbortedError(ABORT.VALUE_RANGE)
            return
        map_index = (0x1600 if rx else 0x1A00) + base
        if valid_now:
            raise SdoAbortedError(ABORT.UNSUPPORTED_ACCESS)       # the PDO is in use
        if subindex == 0:
            if value > 4:
                raise SdoAbortedError(ABORT.PDO_LENGTH)
            bits = sum(self.value(map_index, k) & 0xFF for k in range(1, value + 1))
            if bits > 64:
                raise SdoAbortedError(ABORT.PDO_LENGTH)
            return
        if self.value(map_index, 0) != 0:
            raise SdoAbortedError(ABORT.UNSUPPORTED_ACCESS)       # set sub-index 0 to 0 first
        if value == 0:
            return
        obj_index, obj_sub, bits = value >> 16, value >> 8 & 0xFF, value & 0xFF
        try:
            obj = self.od[obj_index]
            if hasattr(obj, "subindices"):
                if obj_sub not in obj.subindices:
                    raise KeyError(obj_sub)
                obj = obj[obj_sub]
        except KeyError:
            raise SdoAbortedError(ABORT.NOT_MAPPABLE) from None
        usable = obj.writable if rx else obj.readable
        if not (obj.pdo_mappable and usable and len(obj) == bits):
            raise SdoAbortedError(ABORT.NOT_MAPPABLE)

    def _rebuild_pdos(self) -> None:
        self._pdos_dirty = False
        for pdo in self._rpdos.values():
            if pdo.handler is not None:
                self.network.unsubscribe(pdo.cob, pdo.handler)
        self._rpdos = {n: self._pdo(0x1400, n) for n in _PDO_NUMBERS
                       if 0x1400 + n - 1 in self.od}
        self._tpdos = {n: self._pdo(0x1800, n) for n in _PDO_NUMBERS
                       if 0x1800 + n - 1 in self.od}
        for pdo in self._rpdos.values():
            if pdo.valid:
                pdo.handler = self._rpdo_handler(pdo)
                self.network.subscribe(pdo.cob, pdo.handler)
        # what each SYNC and each received frame must look at, sorted out once: the cycle
        # of an in-process study runs through here three times per drive
        valid = [p for p in self._tpdos.values() if p.valid]
        self._synced = [p for p in valid if p.ttype <= 240]
        self._events = [p for p in valid if p.ttype >= 254]
        self._sync_rpdos = [p for p in self._rpdos.values() if p.valid and p.ttype <= 240]
        self._on_armed()            # the event timers may have changed

    def _pdo(self, comm_base: int, n: int) -> _Pdo:
        comm, mapping = comm_base + n - 1, comm_base + 0x200 + n - 1
        cob = self.value(comm, 1)
        entries: list[tuple[int, int]] = []
        getters: list[Any] = []
        setters: list[Any] = []
        fmt = "<"
        for k in range(1, self.value(mapping, 0) + 1):
            e = self.value(mapping, k)
            index, sub = e >> 16, e >> 8 & 0xFF
            obj = self.od[index]
            obj = obj[sub] if hasattr(obj, "subindices") else obj
            entries.append((index, sub))
            fmt += _FORMATS[obj.data_type]
            reader = self._READERS.get(index)
            getters.append(reader.__get__(self) if reader is not None
                           else functools.partial(self.value, index, sub))
            setter = self._PROCESS_VALUES.get(index)
            setters.append(setter.__get__(self) if setter is not None
                           else functools.partial(self._store_mapped, index, sub))
        pdo = _Pdo(n, cob & 0x7FF, not cob & 0x80000000, self.value(comm, 2),
                   struct.Struct(fmt), entries, getters, setters)
        if comm_base == 0x1800:
            pdo.inhibit_s = self.value(comm, 3) * 1e-4          # 100 µs units
            pdo.event_s = self.value(comm, 5) * 1e-3
        return pdo

    # -- PDO exchange ----------------------------------------------------------------------
    def _rpdo_handler(self, pdo: _Pdo):
        # what every frame looks at, looked up once (the NMT slave lives as long as the node)
        nmt, size, synchronous = self.node.nmt, pdo.fmt.size, pdo.ttype <= 240
        acquire, release = self._lock.acquire, self._lock.release

        def handler(can_id: int, data: bytearray, timestamp: float) -> None:
            # (too short: a real drive sends EMCY 0x8210; ignored)
            if self.faults.silent or nmt._state != _OPERATIONAL or len(data) < size:
                return
            acquire()          # (not "with": twice the cost, on every frame)
            try:
                if self._straggler is not None:       # a late TPDO, out at last
                    self._send(*self._straggler)
                    self._straggler = None
                if synchronous:
                    pdo.pending = bytes(data)          # taken up at the next SYNC
                else:
                    self._apply_rpdo(pdo, data)
            finally:
                release()
        return handler

    def _apply_rpdo(self, pdo: _Pdo, data: bytes) -> None:
        values, setters = pdo.fmt.unpack_from(data, 0), pdo.setters
        # (by index, not zip: zip(strict=...) parses its keyword on every frame; the format
        # and the setters come from the same mapping, one for one)
        for k in range(len(setters)):
            setters[k](values[k])
        self.frames_applied += 1
        if self._events:
            self._send_events(time.monotonic())

    def _tpdo_data(self, pdo: _Pdo) -> bytes:
        getters = pdo.getters
        if len(getters) == 2:                 # the cyclic TPDO (statusword, position)
            return pdo.fmt.pack(getters[0](), getters[1]())
        return pdo.fmt.pack(*[get() for get in getters])

    def _send(self, cob: int, data: bytes) -> None:
        self.network.send_message(cob, data)

    def _send_events(self, now: float) -> None:
        """Event-driven TPDOs (254/255): on a change (after the inhibit time) or when
        their event timer runs out."""
        if not self._events or self.faults.silent or self.nmt_state != _OPERATIONAL:
            return
        for pdo in self._events:
            data = self._tpdo_data(pdo)
            due = pdo.event_s > 0 and now - pdo.sent_at >= pdo.event_s
            if (data != pdo.last and now - pdo.sent_at >= pdo.inhibit_s) or due:
                pdo.last, pdo.sent_at = data, now
                self._send(pdo.cob, data)

    def take_sync_rpdos(self) -> None:
        """At SYNC, before the physics: synchronous RPDOs received since the last one."""
        # (the SYNC handler's own bookkeeping, without the lock: besides it only the watch
        # thread touches _last_sync, clearing it after a loss)
        if self.faults.unplugged:
            return
        self._last_sync = time.monotonic()
        self.syncs_seen += 1
        if self._sync_rpdos:
            with self._lock:
                for pdo in self._sync_rpdos:
                    if pdo.pending is not None:
                        data, pdo.pending = pdo.pending, None
                        self._apply_rpdo(pdo, data)

    def on_sync(self) -> None:
        """After the physics step of a SYNC: the synchronous TPDOs due."""
        if self.faults.silent or self.node.nmt._state != _OPERATIONAL:
            return
        self._lock.acquire()            # (not "with": twice the cost, every cycle)
        try:
            self._sync_count += 1
            for pdo in self._synced:
                if pdo.ttype >= 1:
                    if self._sync_count % pdo.ttype == 0:
                        self._send_cyclic(pdo.cob, self._tpdo_data(pdo))
                else:                                          # 0: acyclic, on change
                    data = self._tpdo_data(pdo)
                    if data != pdo.last:
                        pdo.last = data
                        self._send_cyclic(pdo.cob, data)
            if self._events:
                self._send_events(time.monotonic())
        finally:
            self._lock.release()

    def _send_cyclic(self, cob: int, data: bytes) -> None:
        f = self.faults
        if not (f.delay_cycles or f.drop_probability or f.corrupt_probability
                or f.late_probability):
            self.network.send_message(cob, data)          # (_send, without its call)
            return
        if f.late_probability:
            if self._drop_next:
                self._drop_next = False
                return
            if f._rng.random() < f.late_probability:
                self._straggler, self._drop_next = (cob, data), True
                return
        if f.delay_cycles:
            self._late.append((cob, data))
            if len(self._late) <= f.delay_cycles:
                return
            cob, data = self._late.pop(0)
        if f.drop_probability and f._rng.random() < f.drop_probability:
            return
        if f.corrupt_probability and len(data) >= 6 and f._rng.random() < f.corrupt_probability:
            # a bit error the CRC missed (or a faulty encoder): bit 20-27 of bytes 2-5
            pos = struct.unpack_from("<i", data, 2)[0] ^ (1 << f._rng.randrange(20, 28))
            data = data[:2] + struct.pack("<i", pos) + data[6:]
        self._send(cob, data)

    # -- CiA 402 ---------------------------------------------------------------------------
    def _controlword(self, cw: int) -> None:
        """The state table (transitions 2-16) by mask; fault reset on the rising edge of
        bit 7; bit 4 starts a profile set-point or homing on its rising edge."""
        s, previous = self.state, self.controlword
        if cw == previous and s == "operation enabled" and self.mode != 6:
            return          # the same word again (every cyclic frame): no edge, no transition
        self.controlword = cw
        if s == "fault":
            if cw & CW.FAULT_RESET and not previous & CW.FAULT_RESET:
                self.state = "switch on disabled"                      # 15
                self.error_code = self.error_register = 0
                self._emcy(0x0000, 0x00)                               # error reset
            return
        if s == "fault reaction active":
            return                      # the reaction runs to its end whatever is commanded
        cmd = command_of(cw)
        if cmd == "disable voltage":
            self.state = "switch on disabled"                          # 7, 9, 10, 12
        elif cmd == "quick stop":
            if s == "operation enabled":
                self._quick_stop()                                     # 11
            elif s in ("ready to switch on", "switched on"):
                self.state = "switch on disabled"                      # 7, 10
        elif cmd == "shutdown" and s in ("switch on disabled", "switched on",
                                         "operation enabled"):
            self.state = "ready to switch on"                          # 2, 6, 8
        elif cmd == "switch on" and s in ("ready to switch on", "operation enabled"):
            self.state = "switched on"                                 # 3, 5
        elif cmd == "enable operation" and (s == "switched on" or (
                s == "quick stop active" and self.value(OD.QUICK_STOP_OPTION) >= 5)):
            self.state = "operation enabled"                           # 4, 16
        elif cmd == "enable operation" and s == "ready to switch on":
            self.state = "operation enabled"       # 3 + 4 in one frame, as drives accept
        if self.state != "operation enabled":
            self._setpoint = None
            if s == "operation enabled" and self.state != "quick stop active":
                self.axis.command_velocity(0.0)
            return
        rising = cw & CW.NEW_SETPOINT and not previous & CW.NEW_SETPOINT
        if rising and self.mode == 1:
            base = self._setpoint if (cw & 0x0040 and self._setpoint is not None) else 0
            self._setpoint = base + self.target_position if cw & 0x0040 \
                else self.target_position
        elif rising and self.mode == 6:
            self._homing, self._stall = "running", 0
        elif self.mode == 6 and not cw & CW.NEW_SETPOINT and self._homing == "running":
            self._homing = ""                                          # interrupted

    #: the objects the cyclic path acts on, and what takes a value written to each
    _PROCESS_VALUES: ClassVar[dict[int, Any]] = {
        OD.CONTROLWORD: _controlword, OD.TARGET_POSITION: _set_target_position,
        OD.TARGET_VELOCITY: _set_target_velocity, OD.MODES: _set_mode}

    def apply(self) -> None:
        """Before a physics step: hand the command to the motor."""
        self._lock.acquire()            # (not "with": twice the cost, every cycle)
        try:
            if self.state != "operation enabled":
                self._apply_stopped()
                return
            mode, axis = self.mode, self.axis
            if mode == 9 or mode == 3:
                v = self.target_velocity * self.factor / self.units.counts_per_unit
                if v:          # (standing still runs past no limit: no position needed)
                    lo, hi = self.position_limits
                    pos = self._to_user(self.units.to_counts(axis.feedback()))
                    if (pos >= hi and v > 0) or (pos <= lo and v < 0):
                        v = 0.0          # at a software limit: no further out
                axis.command_velocity(v)
            elif mode == 8 or mode == 1:
                # 0x607D, the drive's own last line of defence: a target past a software
                # limit is held at the limit
                target = self._limited(self.target_position if mode == 8 else self._setpoint)
                if target is None:
                    axis.command_velocity(0.0)
                    return
                speed = math.inf
                if mode == 1:            # a profile move at its profile velocity (0x6081)
                    speed = self._per_unit(self.value(OD.PROFILE_VELOCITY))
                axis.command_position(self.units.from_counts(self._to_increments(target)),
                                      speed)
            elif mode == 6:
                self._home_step()
        finally:
            self._lock.release()

    def _apply_stopped(self) -> None:
        """:meth:`apply` outside "operation enabled": the ends of the stopping states."""
        if self.state == "quick stop active" and abs(self.axis.v) < 1e-12 \
                and self.value(OD.QUICK_STOP_OPTION) < 5:
            self.state = "switch on disabled"      # options 1, 2: stopped, then disabled
        if self.state == "fault reaction active" and abs(self.axis.v) < 1e-12:
            self.state = "fault"                                   # 14
        if self.state != "quick stop active":
            self.axis.command_velocity(0.0)

    def _limited(self, target: int | None) -> int | None:
        """A position target held inside the software limits (0x607D)."""
        lo, hi = self.position_limits
        return target if target is None or lo > hi else min(max(target, lo), hi)

    def _home_step(self) -> None:
        if self._homing != "running":
            self.axis.command_velocity(0.0)
            return
        method = self.value(OD.HOMING_METHOD)
        here = self.units.to_counts(self.axis.feedback())
        if method in (35, 37):
            self._home_at(here)
            return
        speed = self.value(OD.HOMING_SPEEDS, 1) * self.factor / self.units.counts_per_unit
        if abs(self.axis.v) < 0.05 * speed:
            self._stall += 1
        else:
            self._stall = 0
        if self._stall > _STALL_STEPS:
            self._home_at(here)                 # on the mechanical stop
            return
        self.axis.command_velocity(-speed if method == -1 else speed)

    def _home_at(self, increments: int) -> None:
        """The current position becomes the home offset (0x607C)."""
        self._zero = increments - self.value(OD.HOME_OFFSET) * self.factor
        self.axis.command_velocity(0.0)
        self._homing = "attained"

    # -- faults and the connection watch ---------------------------------------------------
    def _emcy(self, code: int, register: int) -> None:
        cob = self.value(OD.EMCY_COB_ID)
        if not cob & 0x80000000 and not self.faults.silent and self.nmt_state != _STOPPED:
            self._send(cob & 0x7FF, struct.pack("<HB5s", code, register, b"\0" * 5))

    def _record_error(self, code: int, register_bits: int) -> None:
        self.error_code = code
        self.error_register |= register_bits | 0x01
        self._history = [code, *self._history][:8]

    def send_emcy(self, code: int = 0x2310, register: int = 0x01) -> None:
        """A device fault (default: overcurrent): EMCY, and the fault reaction."""
        with self._lock:
            self._record_error(code, register)
            self._fault_reaction()
            self._emcy(code, self.error_register)

    def _per_unit(self, user: float) -> float:
        """A speed or deceleration in user units (per s, per s²) in the axis' unit."""
        return user * self.factor / self.units.counts_per_unit

    def _quick_stop(self) -> None:
        """"Quick stop active", braking as 0x605A says: on the quick-stop deceleration
        0x6085 (options 2, 6) or the profile deceleration 0x6084 (1, 5), never harder than
        the motor can. The caller holds the lock (or is the cyclic path)."""
        self.state = "quick stop active"
        ramp = OD.QUICK_STOP_DECEL if self.value(OD.QUICK_STOP_OPTION) in (2, 6) \
            else OD.PROFILE_DECEL
        self.axis.quick_stop(self._per_unit(self.value(ramp)))

    def _fault_reaction(self) -> None:
        """Brake on the quick-stop ramp 0x6085 ("fault reaction active"), then "fault" once
        stopped (CiA 402 transitions 13, 14). The caller holds the lock."""
        self.state = "fault reaction active" if abs(self.axis.v) > 1e-12 else "fault"
        self.axis.quick_stop(self._per_unit(self.value(OD.QUICK_STOP_DECEL)))

    def _connection_lost(self, emcy: int | None) -> None:
        """The abort-connection option 0x6007 (1 fault, 2 disable voltage, 3 quick stop);
        ``emcy``: the error code to record and send (None for NMT stopped or a reset)."""
        with self._lock:
            if emcy is not None:
                self._record_error(emcy, 0x10)             # bit 4: communication error
            if self.state == "operation enabled":
                if self.abort_option == 3:
                    self._quick_stop()
                elif self.abort_option == 2:
                    self.state = "switch on disabled"
                    self.axis.command_velocity(0.0)
                elif self.abort_option == 1:
                    self._fault_reaction()
            if emcy is not None:
                self._emcy(emcy, self.error_register)

    def _watch(self, host: int, timeout_s: float) -> None:
        """Arm (or, with a zero time, disarm) the heartbeat consumer of ``host``."""
        if self.watch_host is not None:
            self.network.unsubscribe(0x700 + self.watch_host, self._on_heartbeat)
        self.last_heartbeat = None
        if host == 0 or timeout_s == 0:
            self.watch_host = None
            return
        self.watch_host, self.watch_timeout = host, timeout_s
        self.network.subscribe(0x700 + host, self._on_heartbeat)
        self._on_armed()

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if not self.faults.unplugged:
            self.last_heartbeat = time.monotonic()

    def on_guard_request(self) -> None:
        """An RTR on 0x700 + id (node guarding): answer with the state and the toggle bit."""
        if self.faults.silent:             # (guarding is answered in "stopped" too)
            return
        self._guard_seen = time.monotonic()
        self._send(0x700 + self.node_id, bytes([self.nmt_state | self._guard_toggle]))
        self._guard_toggle ^= 0x80

    def unplug(self) -> None:
        """Its cable pulled: nothing out, nothing in; the heartbeat consumer then stops the
        drive on its own (0x6007), as a real drive on a dead bus does."""
        self.faults.unplugged = True
        self.faults.silent = True
        self.watch(time.monotonic())

    def fall_silent(self, silent: bool = True) -> None:
        """A dead (or revived) node at once: no frame, no SDO answer, no heartbeat (setting
        ``faults.silent`` alone stops the heartbeat at the next :meth:`watch`)."""
        self.faults.silent = silent
        self.watch(time.monotonic())

    def watch(self, now: float) -> None:
        """Called every few ms: heartbeat, guarding and SYNC watches, event timers."""
        nmt = self.node.nmt
        if self.faults.silent:
            # a dead node sends no heartbeat either (canopen's producer runs on its own)
            if nmt._send_task is not None:
                nmt.stop_heartbeat()
                self._hushed = True
            if not self.faults.unplugged:
                return
            # unplugged: alive, hearing nothing, so its own watches run out
            if self.watch_host is not None and self.last_heartbeat is not None \
                    and now - self.last_heartbeat > self.watch_timeout:
                self.last_heartbeat = None
                self._connection_lost(0x8130)
            return
        if self._hushed:
            self._hushed = False
            nmt.start_heartbeat(nmt._heartbeat_time_ms)
        if self.watch_host is not None and self.last_heartbeat is not None \
                and now - self.last_heartbeat > self.watch_timeout:
            self.last_heartbeat = None          # one event per loss; a new heartbeat re-arms
            self._connection_lost(0x8130)       # heartbeat (life guard) error
        life = self._life_s
        if life > 0 and self._guard_seen is not None and now - self._guard_seen > life:
            self._guard_seen = None
            self._connection_lost(0x8130)
        if self._sync_watch_s > 0 and self._last_sync is not None \
                and now - self._last_sync > self._sync_watch_s:
            self._last_sync = None
            self._connection_lost(0x8100)       # communication: SYNC lost
        with self._lock:
            self._send_events(now)

    def shortest_watch(self) -> float | None:
        """The shortest armed watch time, s (None: nothing armed)."""
        times = [self.watch_timeout] if self.watch_host is not None else []
        times += [t for t in (self._life_s, self._sync_watch_s) if t > 0]
        times += [p.event_s for p in self._events if p.event_s > 0]
        return min(times) if times else None

    def close(self) -> None:
        self.node.nmt.stop_heartbeat()

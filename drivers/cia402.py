"""A CiA 402 drive (Faulhaber MC3001) on ``canopen``.

Configuration (PDO mapping, software limits, modes, state transitions) goes by SDO, every
step checked and timed out with an error naming the node; the cyclic exchange uses raw PDO
frames in the layout of :mod:`spfinger.drivers.od` (the SYNC cycle is driven by
:class:`spfinger.drivers.finger.CANFinger`).

Known traps of the ``canopen`` package handled here: its SDO client is not thread-safe
(one lock per drive), its default SDO timeout is short (raised), the op-mode setter only
logs a timeout (modes are written and read back here), ``PdoMap.save()`` skips maps without
a COB-ID and synchronous RPDOs do not carry the controlword (the mapping is written by hand,
RPDOs as event-driven type 255).
"""

from __future__ import annotations

import struct
import threading
import time
from typing import Any

from spfinger.drivers.errors import DriveTimeoutError, EmergencyError, SdoError
from spfinger.drivers.od import (
    ABORT_TEXT,
    CW,
    CYCLIC_TPDOS,
    EMCY_BASE,
    HEARTBEAT_BASE,
    MODES,
    OD,
    RPDOS,
    TPDOS,
    object_dictionary,
    state_of,
)
from spfinger.drivers.units import AxisUnits

__all__ = ["MC3001", "stopping_objects"]

#: pauses (s, each times its attempt number) before an SDO transfer that timed out is
#: tried again: a lost request or answer costs one timeout and a pause, not the run
SDO_RETRIES = (0.01, 0.01, 0.01)
_NMT_NAMES = {0x04: "stopped", 0x7F: "pre-operational"}
# RPDO2 and RPDO3: target position or target velocity + mode (no controlword: od.RPDOS)
_VALUE_MODE = struct.Struct("<ib")
_CSP, _CSV = MODES["cyclic_position"], MODES["cyclic_velocity"]
# TPDO3: statusword + position actual value
_SW_AND_POSITION = struct.Struct("<Hi")


def stopping_objects(units: AxisUnits, option: int, stopping: Any) -> dict[int, int]:
    """How a drive of ``units`` is told to stop and run its profiles (object → value, in
    counts: the factor group makes the drive's user unit one count): 0x605A quick-stop
    option, 0x6085 quick-stop deceleration, 0x6081 profile velocity, 0x6083 and 0x6084
    profile acceleration and deceleration. ``stopping``: a resolved
    :class:`spfinger.drivers.config.Stopping` in the axis' unit."""
    c = units.counts_per_unit
    return {OD.QUICK_STOP_OPTION: int(option),
            OD.QUICK_STOP_DECEL: max(1, round(stopping.quick_stop_decel * c)),
            OD.PROFILE_VELOCITY: max(1, round(stopping.profile_velocity * c)),
            OD.PROFILE_ACCEL: max(1, round(stopping.profile_accel * c)),
            OD.PROFILE_DECEL: max(1, round(stopping.profile_accel * c))}


class MC3001:
    """One drive.

    Parameters
    ----------
    network : a connected ``canopen.Network``.
    node_id : 1..127.
    units : counts ↔ rad/mm for this axis.
    sdo_timeout : s per SDO transfer.
    eds : the drive's own EDS file (default: the shipped one).
    """

    def __init__(self, network: Any, node_id: int, units: AxisUnits,
                 sdo_timeout: float = 0.5, eds: str | None = None) -> None:
        import canopen

        self.node_id = node_id
        self.units = units
        self.network = network
        self.node = canopen.RemoteNode(node_id, object_dictionary(node_id, eds))
        network.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = sdo_timeout
        self.sdo_retries = 0             # transfers tried again after a timeout
        self._sdo_lock = threading.Lock()
        # the callbacks take the lock itself (a C call; the Condition's own "with" is
        # Python code, on every TPDO); waiting goes through the Condition on the same lock
        self._state_lock = threading.RLock()
        self._cond = threading.Condition(self._state_lock)
        self._waiting = 0              # threads in await_reading (the only ones notified)
        #: the last TPDO as (count of TPDOs so far, host perf_counter at its callback,
        #: position counts, the adapter's receive time s, statusword), replaced whole: a
        #: consistent reading without taking the lock
        self.last_tpdo: tuple[int, float, int | None, float, int | None] = (
            0, float("-inf"), None, float("nan"), None)
        self.emcy: tuple[int, int] | None = None
        self.heartbeat_timeout_s: float | None = None     # the watch armed, for messages
        #: perf_counter time of the drive's last frame of any kind (TPDO, heartbeat, EMCY):
        #: how long it has been silent
        self.last_heard = float("-inf")
        #: what the drive's NMT frames said that ends a run: "boot-up" (it restarted) or
        #: the state a heartbeat reported when not operational; None while all is well
        self.nmt_event: str | None = None
        self._watch_nmt = False          # set once the drive is operational (start)
        network.subscribe(TPDOS[2][0] + node_id, self._on_tpdo)
        network.subscribe(HEARTBEAT_BASE + node_id, self._on_heartbeat)
        self._position_cob = RPDOS[2][0] + node_id
        self._velocity_cob = RPDOS[3][0] + node_id
        network.subscribe(EMCY_BASE + node_id, self._on_emcy)

    # -- callbacks (notifier thread) -------------------------------------------------------
    def _on_tpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        sw, pos = _SW_AND_POSITION.unpack_from(data, 0)
        self._state_lock.acquire()      # (not "with": twice the cost, three times a cycle)
        try:
            now = time.perf_counter()
            self.last_tpdo = (self.last_tpdo[0] + 1, now, pos, timestamp, sw)
            self.last_heard = now
            if self._waiting:
                self._cond.notify_all()
        finally:
            self._state_lock.release()

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.last_heard = time.perf_counter()
        if not self._watch_nmt or not data:
            return
        state = data[0] & 0x7F
        if state == 0x05:
            return
        event = "boot-up" if state == 0 else _NMT_NAMES.get(state, f"state 0x{state:02X}")
        with self._cond:
            self.nmt_event = event
            if self._waiting:
                self._cond.notify_all()

    def watch_nmt(self, on: bool = True) -> None:
        """From now on (the drive is operational), a boot-up frame or a heartbeat that is
        not "operational" is an event that ends a run (:attr:`nmt_event`)."""
        self.nmt_event = None
        self._watch_nmt = on

    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.last_heard = time.perf_counter()
        code, register = struct.unpack_from("<HB", data, 0)
        if code == 0:       # "error reset / no error" frames clear nothing here
            return
        with self._cond:
            self.emcy = (code, register)
            if self._waiting:
                self._cond.notify_all()

    def await_reading(self, seen: int, since: float, deadline: float) -> None:
        """Wait until a TPDO after the ``seen``-th has arrived no earlier than ``since``, an
        EMCY has come, or ``deadline`` has passed (times on ``time.perf_counter``)."""
        with self._cond:
            self._waiting += 1
            try:
                while not (self.last_tpdo[0] > seen and self.last_tpdo[1] >= since) \
                        and self.emcy is None and self.nmt_event is None:
                    left = deadline - time.perf_counter()
                    if left <= 0:
                        return
                    self._cond.wait(left)
            finally:
                self._waiting -= 1

    # -- SDO -------------------------------------------------------------------------------
    def _variable(self, index: int, subindex: int) -> Any:
        obj = self.node.object_dictionary[index]
        return obj if subindex == 0 and not hasattr(obj, "subindices") else obj[subindex]

    def _sdo(self, what: str, index: int, subindex: int, transfer: Any) -> Any:
        """Run one SDO transfer under the drive's lock; aborts and timeouts become
        SdoError naming node, object and abort code (the SDO client is not thread-safe).
        A transfer that timed out (a frame lost on a busy or lossy bus) is tried again
        after a growing pause (:data:`SDO_RETRIES`); an abort is the drive's answer and is
        not."""
        import canopen

        where = f"node {self.node_id}: SDO {what} 0x{index:04X}:{subindex:02X}"
        try:
            for attempt, pause in enumerate((*SDO_RETRIES, None)):
                try:
                    with self._sdo_lock:
                        return transfer()
                except canopen.SdoCommunicationError as exc:
                    if pause is None or "Unexpected response" in str(exc):
                        raise
                    self.sdo_retries += 1
                    time.sleep(pause * (1 + attempt))
            raise AssertionError("unreachable")       # (the loop returns or raises)
        except canopen.SdoAbortedError as exc:
            raise SdoError(f"{where} aborted: 0x{exc.code:08X} "
                           f"{ABORT_TEXT.get(exc.code, 'see CiA 301')}") from None
        except canopen.SdoCommunicationError as exc:
            if "Unexpected response" in str(exc):
                # two servers answering one request interleave their segments: the first
                # place a duplicated node id shows
                raise SdoError(f"{where} failed: {exc}: an answer that does not fit the "
                               f"request, most likely two devices with node id "
                               f"{self.node_id} on the bus (give each drive its own id: "
                               "axes.mN.node_id in drives.yaml and the drive's own "
                               "setting)") from None
            raise SdoError(f"{where} failed: {exc}") from None

    def sdo_write(self, index: int, subindex: int, value: int) -> None:
        raw = self._variable(index, subindex).encode_raw(value)
        self._sdo(f"write {value} to", index, subindex,
                  lambda: self.node.sdo.download(index, subindex, raw))

    def sdo_read(self, index: int, subindex: int = 0) -> int:
        raw = self._sdo("read", index, subindex, lambda: self.node.sdo.upload(index, subindex))
        return int(self._variable(index, subindex).decode_raw(raw))

    # -- configuration ---------------------------------------------------------------------
    def configure_pdos(self) -> None:
        """Write the PDO layout of :mod:`spfinger.drivers.od` by SDO (each map disabled while
        it is rewritten, then enabled): RPDO1-3 event-driven, TPDO2 on every SYNC; TPDO1,
        TPDO3 (statusword, velocity) and the drive's PDO4 (torque) are switched off, so the
        bus carries only the frames the cycle budgets for."""
        for comm, mapping, table, ttype in ((OD.RPDO_COMM, OD.RPDO_MAP, RPDOS, 255),
                                            (OD.TPDO_COMM, OD.TPDO_MAP, TPDOS, 1)):
            for n, (cob, entries) in table.items():
                cid = cob + self.node_id
                self.sdo_write(comm + n - 1, 1, cid | 0x80000000)   # invalid while mapping
                if comm == OD.TPDO_COMM and n not in CYCLIC_TPDOS:
                    continue                                       # and left off
                self.sdo_write(mapping + n - 1, 0, 0)
                for k, (idx, sub, bits) in enumerate(entries, start=1):
                    self.sdo_write(mapping + n - 1, k, (idx << 16) | (sub << 8) | bits)
                self.sdo_write(mapping + n - 1, 0, len(entries))
                self.sdo_write(comm + n - 1, 2, ttype)
                self.sdo_write(comm + n - 1, 1, cid)
            # the drive's other PDOs (the MC 3001's PDO4, for cyclic torque) off: their
            # frames are not in the cycle's budget, and an RPDO nobody sends is harmless
            # only while invalid
            od = self.node.object_dictionary
            for n in range(max(table) + 1, 5):
                if comm + n - 1 in od:
                    cob = self.sdo_read(comm + n - 1, 1)
                    if not cob & 0x80000000:
                        self.sdo_write(comm + n - 1, 1, cob | 0x80000000)

    def set_factor_group(self) -> dict[int, tuple[int, int]]:
        """Write the factor group (0x608F, 0x6091, 0x6092) that makes the drive's position
        unit one increment of its encoder (:func:`spfinger.drivers.config.factor_group`),
        so the counts this driver sends and reads mean what its units say whatever the
        drive was set to before; returns what was written."""
        from spfinger.drivers.config import factor_group

        group = factor_group(self.units)
        for index, (a, b) in group.items():
            self.sdo_write(index, 1, a)
            self.sdo_write(index, 2, b)
        return group

    def read_factor_group(self) -> dict[int, tuple[int, int]]:
        """The factor group as the drive holds it."""
        return {i: (self.sdo_read(i, 1), self.sdo_read(i, 2))
                for i in (OD.ENCODER_RESOLUTION, OD.GEAR_RATIO, OD.FEED_CONSTANT)}

    def set_software_limits(self, lo: float, hi: float) -> None:
        """0x607D in counts, so the drive refuses targets past the limits on its own too."""
        self.sdo_write(OD.SOFTWARE_LIMITS, 1, self.units.to_counts(lo))
        self.sdo_write(OD.SOFTWARE_LIMITS, 2, self.units.to_counts(hi))

    def arm_connection_watch(self, host_id: int, timeout_ms: int, action: int = 3) -> None:
        """Make the drive stop on its own when the host falls silent: consume the host's
        heartbeat (0x1016:01 = host id << 16 | timeout in ms) and, on its loss, run the
        abort-connection option 0x6007 (3: quick stop, CiA 402)."""
        if not (1 <= host_id <= 127 and 1 <= timeout_ms <= 0xFFFF and action in (1, 2, 3)):
            raise ValueError(f"bad connection watch: host {host_id}, {timeout_ms} ms, "
                             f"action {action}")
        self.sdo_write(OD.ABORT_CONNECTION, 0, action)
        self.sdo_write(OD.CONSUMER_HEARTBEAT, 1, (host_id << 16) | timeout_ms)
        self.heartbeat_timeout_s = timeout_ms / 1000.0

    def stopping_objects(self, option: int, stopping: Any) -> dict[int, int]:
        """The values (object → counts) :meth:`configure_stopping` writes."""
        return stopping_objects(self.units, option, stopping)

    def configure_stopping(self, option: int, stopping: Any) -> dict[int, int]:
        """Write how the drive stops and runs its profiles, in counts (the factor group
        makes the drive's user unit one count), and read every value back: 0x605A quick
        stop option, 0x6085 quick-stop deceleration, 0x6081 profile velocity, 0x6083 and
        0x6084 profile acceleration and deceleration. ``stopping``: a resolved
        :class:`spfinger.drivers.config.Stopping` in the axis' unit. Returns what was
        written (object → value)."""
        want = self.stopping_objects(option, stopping)
        for index, value in want.items():
            self.sdo_write(index, 0, value)
        for index, value in want.items():
            back = self.sdo_read(index)
            if back != value:
                from spfinger.drivers.errors import DriveError

                raise DriveError(f"node {self.node_id}: 0x{index:04X} reads back {back} "
                                 f"after {value} was written (the drive limits it: see its "
                                 "manual, or set a value it takes in drives.yaml)")
        return want

    def produce_heartbeat(self, period_s: float) -> None:
        """Make the drive send its heartbeat every ``period_s`` (0x1017, ms; 0: off): the
        host hears a drive that falls silent or restarts between its TPDOs."""
        self.sdo_write(OD.HEARTBEAT_TIME, 0, max(0, int(round(1000 * period_s))))

    def state(self) -> str:
        return state_of(self.sdo_read(OD.STATUSWORD))

    def _transition(self, controlword: int, expect: str, timeout: float) -> None:
        self.sdo_write(OD.CONTROLWORD, 0, controlword)
        deadline = time.monotonic() + timeout
        while True:
            sw = self.sdo_read(OD.STATUSWORD)
            if state_of(sw) == expect:
                return
            if time.monotonic() > deadline:
                raise DriveTimeoutError(
                    f"node {self.node_id}: timeout waiting for {expect!r} after controlword "
                    f"0x{controlword:04X} (statusword 0x{sw:04X}: {state_of(sw)})")
            time.sleep(0.001)

    def enable(self, timeout: float = 1.0) -> None:
        """Fault reset if needed, then shutdown → switch on → enable operation."""
        if self.state() == "fault":
            self._transition(CW.FAULT_RESET, "switch on disabled", timeout)
        self._transition(CW.SHUTDOWN, "ready to switch on", timeout)
        self._transition(CW.SWITCH_ON, "switched on", timeout)
        self._transition(CW.ENABLE_OPERATION, "operation enabled", timeout)
        with self._cond:
            self.emcy = None

    def disable(self, timeout: float = 1.0) -> None:
        """Back to "ready to switch on" (nothing to do for a drive already disabled, e.g.
        after a quick stop, which ends in "switch on disabled")."""
        state = self.state()
        if state in ("switch on disabled", "not ready to switch on", "fault",
                     "ready to switch on"):
            return
        if state == "quick stop active":      # transition 12: disable voltage
            self._transition(CW.DISABLE_VOLTAGE, "switch on disabled", timeout)
            return
        self._transition(CW.DISABLE_OPERATION, "switched on", timeout)
        self._transition(CW.SHUTDOWN, "ready to switch on", timeout)

    def set_mode(self, mode: str, timeout: float = 0.5) -> None:
        """Write 0x6060 and wait until 0x6061 shows it."""
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r} ({', '.join(MODES)})")
        code = MODES[mode]
        self.sdo_write(OD.MODES, 0, code)
        deadline = time.monotonic() + timeout
        while self.sdo_read(OD.MODES_DISPLAY) != code:
            if time.monotonic() > deadline:
                raise DriveTimeoutError(f"node {self.node_id}: mode {mode} not shown in 0x6061 "
                                        f"within {timeout} s")
            time.sleep(0.001)

    # -- cyclic ----------------------------------------------------------------------------
    def send_position(self, counts: int) -> None:
        """A cyclic position target (RPDO2, which sets the mode too, never the state)."""
        self.network.send_message(self._position_cob, _VALUE_MODE.pack(counts, _CSP))

    def send_velocity(self, counts_per_s: int) -> None:
        """A cyclic velocity target (RPDO3, which sets the mode too, never the state)."""
        self.network.send_message(self._velocity_cob, _VALUE_MODE.pack(counts_per_s, _CSV))

    def send_quick_stop(self) -> None:
        """Quick stop by RPDO1 (no SDO round trip: this is the emergency path)."""
        self.network.send_message(RPDOS[1][0] + self.node_id, struct.pack("<H", CW.QUICK_STOP))

    def raise_if_emergency(self) -> None:
        if self.emcy is not None:
            from spfinger.drivers.emcy import describe_emergency

            code, reg = self.emcy
            raise EmergencyError(f"node {self.node_id} ({self.units.name}): motors stopped on "
                                 + describe_emergency(code, reg, heartbeat_timeout_s=(
                                     self.heartbeat_timeout_s)))

"""CiA 402 objects of the MC3001 the driver uses, its PDO layout, and the bus budget.

One definition for the driver and for the simulated drives (``sim`` builds its
``canopen.LocalNode`` object dictionary from :func:`object_dictionary`).

Facts (docs/drivers.md, checked against CiA 402 where they matter here): 0x6040
controlword, 0x6041 statusword, 0x6060/0x6061 modes of operation (1 PP, 3 PV, 6 homing,
8 CSP, 9 CSV, 10 CST), 0x6064 position actual, 0x606C velocity actual, 0x607A target
position, 0x60FF target velocity, 0x6081 profile velocity, 0x6083/0x6084 profile
acceleration/deceleration, 0x607D software position limits, 0x6085 quick-stop deceleration,
0x6502 supported drive modes, 0x1017 producer heartbeat time, 0x2320 error word (Faulhaber).

PDO layout (the MC V3.0 defaults): RPDO1 controlword; RPDO2 controlword + target position;
RPDO3 controlword + target velocity; TPDO1 statusword; TPDO2 statusword + position actual;
TPDO3 statusword + velocity actual. Position in encoder counts, velocity in counts/s here
(a deployment sets the drive's factor group to match, or changes ``spfinger.drivers.units``).
Receive PDOs are event-driven (transmission type 255: with a synchronous RPDO the canopen
package does not send the controlword), transmit PDOs synchronous (type 1: one per SYNC).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["CW", "MODES", "OD", "BusBudget", "frame_bits", "object_dictionary",
           "state_of"]


class OD:
    """Object indices."""

    CONTROLWORD = 0x6040
    STATUSWORD = 0x6041
    MODES = 0x6060
    MODES_DISPLAY = 0x6061
    POSITION_ACTUAL = 0x6064
    VELOCITY_ACTUAL = 0x606C
    TARGET_POSITION = 0x607A
    SOFTWARE_LIMITS = 0x607D
    PROFILE_VELOCITY = 0x6081
    PROFILE_ACCEL = 0x6083
    PROFILE_DECEL = 0x6084
    QUICK_STOP_DECEL = 0x6085
    TARGET_VELOCITY = 0x60FF
    SUPPORTED_MODES = 0x6502
    HEARTBEAT_TIME = 0x1017
    CONSUMER_HEARTBEAT = 0x1016       # sub 1: (node id << 16) | time in ms (CiA 301)
    ABORT_CONNECTION = 0x6007         # CiA 402: what a lost connection does (3 quick stop)
    ERROR_WORD = 0x2320
    RPDO_COMM = 0x1400
    RPDO_MAP = 0x1600
    TPDO_COMM = 0x1800
    TPDO_MAP = 0x1A00


MODES = {"profile_position": 1, "profile_velocity": 3, "homing": 6,
         "cyclic_position": 8, "cyclic_velocity": 9, "cyclic_torque": 10}


class CW:
    """Controlword commands (CiA 402)."""

    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    ENABLE_OPERATION = 0x000F
    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    DISABLE_OPERATION = 0x0007
    FAULT_RESET = 0x0080
    NEW_SETPOINT = 0x0010       # bit 4 in profile position mode


# statusword patterns: (mask, value) → state
_STATES = (
    (0x4F, 0x00, "not ready to switch on"),
    (0x4F, 0x40, "switch on disabled"),
    (0x6F, 0x21, "ready to switch on"),
    (0x6F, 0x23, "switched on"),
    (0x6F, 0x27, "operation enabled"),
    (0x6F, 0x07, "quick stop active"),
    (0x4F, 0x0F, "fault reaction active"),
    (0x4F, 0x08, "fault"),
)

STATUS = {"switch on disabled": 0x0040, "ready to switch on": 0x0021,
          "switched on": 0x0023, "operation enabled": 0x0027, "quick stop active": 0x0007,
          "fault reaction active": 0x000F, "fault": 0x0008}


def command_of(controlword: int) -> str:
    """The CiA 402 device-control command a controlword gives (bits 0-3 and 7; bit 3
    does not matter for shutdown, disable voltage and quick stop)."""
    if controlword & 0x0082 == 0x0000:
        return "disable voltage"
    if controlword & 0x0086 == 0x0002:
        return "quick stop"
    if controlword & 0x0087 == 0x0006:
        return "shutdown"
    if controlword & 0x008F == 0x0007:
        return "switch on"                 # also "disable operation" from operation enabled
    if controlword & 0x008F == 0x000F:
        return "enable operation"
    return "fault reset" if controlword & 0x0080 else "none"


def state_of(statusword: int) -> str:
    """The CiA 402 state a statusword reports."""
    for mask, value, name in _STATES:
        if statusword & mask == value:
            return name
    return f"unknown (0x{statusword:04X})"


#: PDO number → (COB-ID base, mapped objects as (index, subindex, bits)).
RPDOS = {1: (0x200, [(OD.CONTROLWORD, 0, 16)]),
         2: (0x300, [(OD.CONTROLWORD, 0, 16), (OD.TARGET_POSITION, 0, 32)]),
         3: (0x400, [(OD.CONTROLWORD, 0, 16), (OD.TARGET_VELOCITY, 0, 32)])}
TPDOS = {1: (0x180, [(OD.STATUSWORD, 0, 16)]),
         2: (0x280, [(OD.STATUSWORD, 0, 16), (OD.POSITION_ACTUAL, 0, 32)]),
         3: (0x380, [(OD.STATUSWORD, 0, 16), (OD.VELOCITY_ACTUAL, 0, 32)])}
SYNC_ID = 0x080
EMCY_BASE = 0x080
HEARTBEAT_BASE = 0x700


def object_dictionary(node_id: int):  # -> canopen.ObjectDictionary
    """The MC3001's objects this toolchain uses, built in code (no EDS file needed)."""
    import canopen
    from canopen.objectdictionary import ODArray, ODRecord, ODVariable

    od = canopen.ObjectDictionary()
    od.node_id = node_id

    def var(index: int, name: str, dtype: int, default: int = 0, sub: int = 0,
            parent: object = None) -> ODVariable:
        v = ODVariable(name, index, sub)
        v.data_type = dtype
        v.access_type = "rw"
        v.default = default
        if parent is None:
            od.add_object(v)
        else:
            parent.add_member(v)  # type: ignore[attr-defined]
        return v

    from canopen.objectdictionary import (
        INTEGER8,
        INTEGER16,
        INTEGER32,
        UNSIGNED8,
        UNSIGNED16,
        UNSIGNED32,
    )

    var(OD.CONTROLWORD, "Controlword", UNSIGNED16)
    var(OD.STATUSWORD, "Statusword", UNSIGNED16, 0x0040)
    var(OD.MODES, "Modes of operation", INTEGER8)
    var(OD.MODES_DISPLAY, "Modes of operation display", INTEGER8)
    var(OD.POSITION_ACTUAL, "Position actual value", INTEGER32)
    var(OD.VELOCITY_ACTUAL, "Velocity actual value", INTEGER32)
    var(OD.TARGET_POSITION, "Target position", INTEGER32)
    var(OD.TARGET_VELOCITY, "Target velocity", INTEGER32)
    var(OD.PROFILE_VELOCITY, "Profile velocity", UNSIGNED32)
    var(OD.PROFILE_ACCEL, "Profile acceleration", UNSIGNED32)
    var(OD.PROFILE_DECEL, "Profile deceleration", UNSIGNED32)
    var(OD.QUICK_STOP_DECEL, "Quick stop deceleration", UNSIGNED32)
    var(OD.SUPPORTED_MODES, "Supported drive modes", UNSIGNED32,
        sum(1 << (m - 1) for m in (1, 3, 6, 8, 9)))
    var(OD.HEARTBEAT_TIME, "Producer heartbeat time", UNSIGNED16)
    hb = ODArray("Consumer heartbeat time", OD.CONSUMER_HEARTBEAT)
    od.add_object(hb)
    var(OD.CONSUMER_HEARTBEAT, "Number of entries", UNSIGNED8, 1, 0, hb)
    var(OD.CONSUMER_HEARTBEAT, "Consumer heartbeat time 1", UNSIGNED32, 0, 1, hb)
    var(OD.ABORT_CONNECTION, "Abort connection option code", INTEGER16, 1)
    var(OD.ERROR_WORD, "Faulhaber error word", UNSIGNED16)
    lim = ODArray("Software position limit", OD.SOFTWARE_LIMITS)
    od.add_object(lim)
    var(OD.SOFTWARE_LIMITS, "Number of entries", UNSIGNED8, 2, 0, lim)
    var(OD.SOFTWARE_LIMITS, "Min position limit", INTEGER32, -(2**31), 1, lim)
    var(OD.SOFTWARE_LIMITS, "Max position limit", INTEGER32, 2**31 - 1, 2, lim)
    for base_comm, base_map, pdos, cob in ((OD.RPDO_COMM, OD.RPDO_MAP, RPDOS, None),
                                           (OD.TPDO_COMM, OD.TPDO_MAP, TPDOS, None)):
        for n, (cob_base, entries) in pdos.items():
            comm = ODRecord(f"PDO communication {n}", base_comm + n - 1)
            od.add_object(comm)
            var(base_comm + n - 1, "Highest sub-index", UNSIGNED8, 5, 0, comm)
            var(base_comm + n - 1, "COB-ID", UNSIGNED32, cob_base + node_id, 1, comm)
            var(base_comm + n - 1, "Transmission type", UNSIGNED8,
                255 if base_comm == OD.RPDO_COMM else 1, 2, comm)
            mp = ODRecord(f"PDO mapping {n}", base_map + n - 1)
            od.add_object(mp)
            var(base_map + n - 1, "Number of entries", UNSIGNED8, len(entries), 0, mp)
            for k in range(1, 5):
                e = entries[k - 1] if k <= len(entries) else (0, 0, 0)
                var(base_map + n - 1, f"Entry {k}", UNSIGNED32,
                    (e[0] << 16) | (e[1] << 8) | e[2], k, mp)
        del cob
    return od


def frame_bits(data_bytes: int, worst_case_stuffing: bool = True) -> int:
    """Bits on the wire of one 11-bit-identifier CAN frame (incl. interframe space).

    47 + 8n without stuffing; worst-case stuffing adds ⌊(34 + 8n − 1)/4⌋ bits (SYNC: 47/55,
    8 bytes: 111/135).
    """
    base = 47 + 8 * data_bytes
    return base + ((34 + 8 * data_bytes - 1) // 4 if worst_case_stuffing else 0)


@dataclass(frozen=True)
class BusBudget:
    """Bus load of one control cycle: SYNC + one RPDO and one TPDO per drive."""

    bitrate: int
    drives: int = 3
    rpdo_bytes: int = 6
    tpdo_bytes: int = 6
    max_load: float = 0.70

    @property
    def cycle_bits(self) -> int:
        return frame_bits(0) + self.drives * (frame_bits(self.rpdo_bytes)
                                              + frame_bits(self.tpdo_bytes))

    def cycle_seconds(self) -> float:
        """Time one cycle occupies the bus (worst-case stuffing), s."""
        return self.cycle_bits / self.bitrate

    def load(self, period: float) -> float:
        """Fraction of the bus one cycle per ``period`` uses."""
        return self.cycle_seconds() / period

    def min_period(self) -> float:
        """Shortest period keeping the load at or below ``max_load``, s."""
        return self.cycle_seconds() / self.max_load

    def check(self, period: float) -> float:
        """Raise ValueError if ``period`` would load the bus above ``max_load``."""
        load = self.load(period)
        if load > self.max_load + 1e-12:
            raise ValueError(
                f"a {period * 1e3:.3g} ms cycle would load the {self.bitrate / 1e3:g} kbit/s "
                f"bus to {100 * load:.0f} % (limit {100 * self.max_load:.0f} %); the "
                f"shortest allowed period is {math.ceil(self.min_period() * 1e5) / 1e2:.2f} ms")
        return load

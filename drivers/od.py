"""CiA 402 objects of the MC3001 the driver uses, its PDO layout, and the bus budget.

The object dictionary is an EDS file shipped with the package (``drivers/data/mc3001.eds``),
read with canopen's own EDS reader by the driver and by the simulated drives alike
(:func:`object_dictionary`).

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

import functools
import math
from dataclasses import dataclass
from typing import Any

__all__ = ["ABORT", "ABORT_TEXT", "CW", "CYCLIC_TPDOS", "EDS_NAME", "MODES", "OD", "BusBudget",
           "eds_path", "frame_bits", "object_dictionary", "state_of"]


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
    DEVICE_TYPE = 0x1000
    ERROR_REGISTER = 0x1001
    ERROR_HISTORY = 0x1003            # sub 0: number of errors (write 0 to clear)
    SYNC_COB_ID = 0x1005
    CYCLE_PERIOD = 0x1006             # communication cycle period, µs
    GUARD_TIME = 0x100C
    LIFE_TIME_FACTOR = 0x100D
    EMCY_COB_ID = 0x1014
    IDENTITY = 0x1018                 # 1 vendor, 2 product, 3 revision, 4 serial
    ERROR_CODE = 0x603F
    QUICK_STOP_OPTION = 0x605A
    HOME_OFFSET = 0x607C
    ENCODER_RESOLUTION = 0x608F       # 1 increments, 2 motor revolutions
    GEAR_RATIO = 0x6091               # 1 motor revolutions, 2 shaft revolutions
    FEED_CONSTANT = 0x6092            # 1 feed, 2 shaft revolutions
    HOMING_METHOD = 0x6098
    HOMING_SPEEDS = 0x6099
    HEARTBEAT_TIME = 0x1017
    CONSUMER_HEARTBEAT = 0x1016       # sub 1: (node id << 16) | time in ms (CiA 301)
    ABORT_CONNECTION = 0x6007         # CiA 402: what a lost connection does (3 quick stop)
    ERROR_WORD = 0x2320
    RPDO_COMM = 0x1400
    RPDO_MAP = 0x1600
    TPDO_COMM = 0x1800
    TPDO_MAP = 0x1A00


class ABORT:
    """CiA 301 SDO abort codes (those this toolchain's drives and driver meet)."""

    UNSUPPORTED_ACCESS = 0x06010000
    WRITE_ONLY = 0x06010001
    READ_ONLY = 0x06010002
    NO_OBJECT = 0x06020000
    NOT_MAPPABLE = 0x06040041
    PDO_LENGTH = 0x06040042
    TYPE_LENGTH = 0x06070010
    NO_SUBINDEX = 0x06090011
    VALUE_RANGE = 0x06090030
    VALUE_HIGH = 0x06090031
    VALUE_LOW = 0x06090032
    DEVICE_STATE = 0x08000022
    NOT_STORED = 0x08000020


#: what each abort code means, for error messages
ABORT_TEXT = {
    ABORT.UNSUPPORTED_ACCESS: "unsupported access to an object",
    ABORT.WRITE_ONLY: "attempt to read a write-only object",
    ABORT.READ_ONLY: "attempt to write a read-only object",
    ABORT.NO_OBJECT: "object does not exist",
    ABORT.NOT_MAPPABLE: "object cannot be mapped to the PDO",
    ABORT.PDO_LENGTH: "the mapped objects exceed the PDO length",
    ABORT.TYPE_LENGTH: "data type length mismatch",
    ABORT.NO_SUBINDEX: "sub-index does not exist",
    ABORT.VALUE_RANGE: "value range of parameter exceeded",
    ABORT.VALUE_HIGH: "value of parameter written too high",
    ABORT.VALUE_LOW: "value of parameter written too low",
    ABORT.DEVICE_STATE: "not allowed in the present device state",
    ABORT.NOT_STORED: "data cannot be transferred or stored (a store/restore needs its "
                      "signature)",
}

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
#: RPDO2 and RPDO3 carry the target and the mode (0x6060), no controlword: switching between
#: cyclic position and velocity needs no SDO in the middle of a run, and no cyclic frame
#: can change a drive's state (a routine "enable operation" would resume a drive that
#: stopped itself, CiA 402 transition 16, whatever a frozen host had not yet seen). The
#: controlword goes by RPDO1 (the quick stop) and by SDO (enabling, explicitly).
RPDOS = {1: (0x200, [(OD.CONTROLWORD, 0, 16)]),
         2: (0x300, [(OD.TARGET_POSITION, 0, 32), (OD.MODES, 0, 8)]),
         3: (0x400, [(OD.TARGET_VELOCITY, 0, 32), (OD.MODES, 0, 8)])}
TPDOS = {1: (0x180, [(OD.STATUSWORD, 0, 16)]),
         2: (0x280, [(OD.STATUSWORD, 0, 16), (OD.POSITION_ACTUAL, 0, 32)]),
         3: (0x380, [(OD.STATUSWORD, 0, 16), (OD.VELOCITY_ACTUAL, 0, 32)])}
#: the TPDOs the driver's cycle uses (the others are switched off at configuration)
CYCLIC_TPDOS = (2,)
SYNC_ID = 0x080
EMCY_BASE = 0x080
HEARTBEAT_BASE = 0x700


#: the shipped EDS of the MC3001 (the objects and defaults this toolchain relies on)
EDS_NAME = "mc3001.eds"


def eds_path() -> Any:
    """Where the shipped EDS file is (a ``pathlib``-like resource path)."""
    from importlib.resources import files

    return files("spfinger.drivers").joinpath("data", EDS_NAME)


@functools.lru_cache(maxsize=64)
def object_dictionary(node_id: int, eds: str | None = None):  # -> canopen.ObjectDictionary
    """The MC3001's object dictionary, read from an EDS file by canopen's own reader:
    the shipped one, or ``eds`` (a drive's own, e.g. from the vendor's tool).

    Read once per node id and file (6 ms a parse; a study opens the bus many times) and
    shared: canopen's nodes only read their dictionary, so callers must not change it."""
    import canopen

    if eds is not None:
        import configparser

        from spfinger.kinematics.errors import InputError

        try:
            return canopen.import_od(str(eds), node_id)
        except (OSError, ValueError, KeyError, configparser.Error) as exc:
            raise InputError(f"not a readable EDS file: {exc}".splitlines()[0],
                             source=str(eds)) from None
    with eds_path().open("r", encoding="utf-8") as fh:
        return canopen.import_od(fh, node_id)


def frame_bits(data_bytes: int, worst_case_stuffing: bool = True) -> int:
    """Bits on the wire of one 11-bit-identifier CAN frame (incl. interframe space).

    47 + 8n without stuffing; worst-case stuffing adds ⌊(34 + 8n − 1)/4⌋ bits (SYNC: 47/55,
    8 bytes: 111/135).
    """
    base = 47 + 8 * data_bytes
    return base + ((34 + 8 * data_bytes - 1) // 4 if worst_case_stuffing else 0)


@dataclass(frozen=True)
class BusBudget:
    """Bus load of one control cycle: SYNC + one RPDO and one TPDO per drive, and with
    ``heartbeats`` each drive's heartbeat (a paced driver has them sent every period)."""

    bitrate: int
    drives: int = 3
    rpdo_bytes: int = 5
    tpdo_bytes: int = 6
    max_load: float = 0.70
    heartbeats: bool = True

    @property
    def cycle_bits(self) -> int:
        per_drive = frame_bits(self.rpdo_bytes) + frame_bits(self.tpdo_bytes)
        return frame_bits(0) + self.drives * (
            per_drive + (frame_bits(1) if self.heartbeats else 0))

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

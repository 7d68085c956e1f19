"""What an EMCY frame means, and what to change.

An emergency frame carries a CiA 301 error code (bytes 0–1), the error register 0x1001
(byte 2) and five manufacturer bytes (the MC V3.0 family puts its 0x2320 error word in
bytes 3–4). The codes below are CiA 301's and CiA 402's, with the ones Faulhaber's MC V3.0
manuals list for the family (7000.05050; confirm on the MC 3001); each message says what a
user can do about it, naming the drive configuration's key where one applies.
"""

from __future__ import annotations

__all__ = ["ERROR_REGISTER_BITS", "describe_emergency"]

#: error register 0x1001, bit → meaning (CiA 301)
ERROR_REGISTER_BITS = {0: "generic", 1: "current", 2: "voltage", 3: "temperature",
                       4: "communication", 5: "device profile", 7: "manufacturer"}

#: code → (what it means, what to do); "{timeout}" is the drive's heartbeat watch
_CODES: dict[int, tuple[str, str]] = {
    0x8130: ("heartbeat or node guarding lost: the drive heard no host heartbeat within "
             "its watch ({timeout})",
             "a loaded host or a slow adapter delays the heartbeat: raise "
             "heartbeat_timeout_s in drives.yaml (e.g. 0.3), or run on a quieter host"),
    0x8100: ("communication: SYNC stopped for the drive's SYNC watch (its 0x1006 cycle "
             "period)", "the control loop stalled: a loaded host (sync_watch: false in "
             "drives.yaml leaves the heartbeat watch alone), or a period_s there shorter "
             "than the host can keep"),
    0x8110: ("CAN overrun: frames were lost in the drive's receive buffer",
             "lower the bus load: a longer period_s or a higher bitrate in drives.yaml"),
    0x8120: ("CAN error passive", "check the wiring, the termination (120 Ω at both "
             "ends) and that bitrate in drives.yaml is the drive's"),
    0x8140: ("recovered from bus off", "check the wiring, the termination and that "
             "bitrate in drives.yaml is the drive's"),
    0x8210: ("a PDO was too short to process", "the PDO mapping differs from the drive's: "
             "check eds in drives.yaml"),
    0x8220: ("a PDO was longer than mapped", "the PDO mapping differs from the drive's: "
             "check eds in drives.yaml"),
    0x84F0: ("speed deviation: the motor cannot follow its speed command",
             "a blocked or overloaded axis, or speed_limits in the parameter file above "
             "what the motor can do"),
    0x8611: ("following error: the position fell too far behind its target",
             "a blocked or overloaded axis (a hard stop?), or speed_limits in the parameter "
             "file above what the motor can do"),
    0x2310: ("continuous overcurrent", "a blocked or overloaded motor: check the "
             "mechanism for a hard stop or a jam"),
    0x3210: ("overvoltage", "check the supply; braking energy fed back (a regen clamp)"),
    0x3220: ("undervoltage", "check the supply and its cabling"),
    0x4210: ("over temperature", "let the drive cool; lower the load or the duty"),
    0x5530: ("EEPROM / data storage fault", "restore the drive's parameters (0x1011)"),
    0x6100: ("internal software fault", "power-cycle the drive; report it to the vendor"),
    0x7300: ("sensor (encoder / Hall) fault", "check the motor's sensor cable"),
}

_CLASSES = {0x1: "generic", 0x2: "current", 0x3: "voltage", 0x4: "temperature",
            0x5: "device hardware", 0x6: "device software", 0x7: "additional modules",
            0x8: "monitoring / communication", 0x9: "external", 0xF: "device specific"}


def describe_emergency(code: int, register: int, *, heartbeat_timeout_s: float | None = None
                       ) -> str:
    """One line: the code and its meaning, the register's bits, what to do.

    Parameters
    ----------
    code : the EMCY error code (bytes 0–1).
    register : the error register (byte 2).
    heartbeat_timeout_s : the drive's heartbeat watch, when the host armed one (s).

    Examples
    --------
    >>> describe_emergency(0x8130, 0x11, heartbeat_timeout_s=0.06)[:40]
    'EMCY 0x8130 heartbeat or node guarding l'
    """
    bits = [name for bit, name in ERROR_REGISTER_BITS.items() if register >> bit & 1]
    reg = f"error register 0x{register:02X}" + (f": {', '.join(bits)}" if bits else "")
    known = _CODES.get(code)
    if known is None:
        cls = _CLASSES.get(code >> 12, "unknown class")
        return (f"EMCY 0x{code:04X} ({cls} error; {reg}): see the drive's manual for the "
                "code")
    what, todo = known
    timeout = (f"{heartbeat_timeout_s:g} s, heartbeat_timeout_s" if heartbeat_timeout_s
               else "0x1016")
    return f"EMCY 0x{code:04X} {what.format(timeout=timeout)} ({reg}): {todo}"

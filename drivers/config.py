"""The drive configuration: bus, node ids, per-axis units and factor group, homing.

A YAML file (``spfinger can-check --config drives.yaml``; every CAN command takes
``--drives drives.yaml``). Without one the shipped defaults apply (the paper's 250 kbit/s
and 10 ms; node ids 1, 2, 3; the units of :data:`spfinger.drivers.units.FINGER_UNITS`,
which are assumptions). Limits are not here: they come from the parameter file in use.

Example (every key optional)::

    bus: {interface: pcan, channel: PCAN_USBBUS1}   # the adapter: every CAN command's
                             # default for --interface/--channel/--bus-kwargs (kwargs: {...})
    bitrate: 250000          # bit/s
    period_s: 0.01           # control (SYNC) period
    host_id: 127             # the host's node id for its heartbeat
    heartbeat_s: 0.01
    heartbeat_timeout_s: 0.06  # a drive that hears no host heartbeat this long stops
    sync_watch: true         # tell the drives the SYNC period (0x1006): a stalled loop stops
                             # them too (false on a host too busy to keep it)
    overrun_budget: [10, 100]  # a paced loop later than a period on more of the last 100
                             # cycles than this stops the motors
    silent_periods: 3        # a drive not heard (TPDO, heartbeat) this many periods while
                             # the others are stops the motors (simulated drives on a busy
                             # host: 10)
    eds: null                # a drive's own EDS file instead of the shipped one
    expect: {vendor_id: 0x147, product_code: 0x3001}   # checked by can-check
    quick_stop_option: 2     # 0x605A: 1/2 ramp then disabled, 5/6 ramp then hold (1/5 on
                             # the profile deceleration, 2/6 on the quick-stop deceleration)
    axes:
      m1: {node_id: 1, counts_per_motor_rev: 3000, gear_ratio: 16,
           output_per_rev: 6.283185307179586, feedback: hall, homing_method: 37}
      m2: {node_id: 2, counts_per_motor_rev: 4096, gear_ratio: 16, output_per_rev: 0.5}
      m3: {node_id: 3, counts_per_motor_rev: 4096, gear_ratio: 16, output_per_rev: 0.5,
           quick_stop_decel: 200, profile_velocity: 10, profile_accel: 100,
           stop_margin: 0.5}
    # per axis, in its unit (rad or mm) per s / s²: quick_stop_decel 0x6085 (default: the
    # speed limit to rest in 50 ms), profile_velocity 0x6081 (default the speed limit),
    # profile_accel 0x6083 = 0x6084 (default the speed limit in 0.1 s); stop_margin: how
    # far past the software limit the hard stop is (can-check compares the braking
    # distance at the speed limit with it; default 2° / 0.5 mm, measure yours)
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from fractions import Fraction
from typing import Any

from spfinger.drivers.units import FINGER_UNITS, AxisUnits

__all__ = ["QUICK_STOP_OPTIONS", "STOP_TIME_S", "AxisConfig", "DriveConfig", "Stopping",
           "factor_group", "load_drive_config"]

_TOP = {"bus", "bitrate", "period_s", "host_id", "heartbeat_s", "heartbeat_timeout_s",
        "sync_watch", "overrun_budget", "eds", "expect", "axes", "quick_stop_option",
        "silent_periods"}
_BUS = {"interface", "channel", "kwargs"}
_AXIS = {"node_id", "counts_per_motor_rev", "gear_ratio", "output_per_rev", "feedback",
         "hall_cycles_per_motor_rev", "homing_method", "quick_stop_decel", "profile_velocity",
         "profile_accel", "stop_margin"}
#: 0x605A values the driver writes (CiA 402): 1/5 brake on 0x6084, 2/6 on 0x6085; 1/2 end
#: "switch on disabled", 5/6 hold "quick stop active"
QUICK_STOP_OPTIONS = (1, 2, 5, 6)
#: the default quick-stop deceleration brings the speed limit to rest in this time
STOP_TIME_S = 0.05
#: the default profile acceleration reaches the speed limit in this time
PROFILE_RAMP_S = 0.1


@dataclass(frozen=True)
class Stopping:
    """How one drive brakes and moves on its own profile (axis units: rad or mm per s or
    s²); None: derived from the motor's speed limit (:meth:`resolved`)."""

    quick_stop_decel: float | None = None
    profile_velocity: float | None = None
    profile_accel: float | None = None
    #: distance from the software limit to the hard stop (None: 2° or 0.5 mm)
    stop_margin: float | None = None

    def resolved(self, speed_limit: float, rotary: bool) -> Stopping:
        """Every value set: the quick stop brings ``speed_limit`` to rest in
        :data:`STOP_TIME_S`, the profile runs at the speed limit and reaches it in
        :data:`PROFILE_RAMP_S`."""
        import math

        v = float(speed_limit)
        return Stopping(
            self.quick_stop_decel if self.quick_stop_decel is not None else v / STOP_TIME_S,
            self.profile_velocity if self.profile_velocity is not None else v,
            self.profile_accel if self.profile_accel is not None else v / PROFILE_RAMP_S,
            self.stop_margin if self.stop_margin is not None else (
                math.radians(2.0) if rotary else 0.5))

    def braking(self, speed: float) -> tuple[float, float]:
        """(distance, time) a quick stop from ``speed`` takes at the set deceleration."""
        a = float(self.quick_stop_decel)  # type: ignore[arg-type]
        return speed * speed / (2.0 * a), abs(speed) / a


@dataclass(frozen=True)
class AxisConfig:
    """One drive: its node id, its units, its homing method (None: no homing), how it
    stops."""

    node_id: int
    units: AxisUnits
    homing_method: int | None = None
    stopping: Stopping = Stopping()


@dataclass(frozen=True)
class DriveConfig:
    """Everything the CAN side needs to know that is not in the parameter file."""

    bitrate: int = 250_000
    period_s: float = 0.01
    host_id: int = 0x7F
    # a dead host: the drives quick-stop 60 ms after its last heartbeat (measured: at rest
    # 62-66 ms after a SIGKILL); six heartbeats of patience for a busy host
    heartbeat_s: float = 0.01
    heartbeat_timeout_s: float = 0.06
    #: the paced loop writes its period to the drives' 0x1006, whose SYNC watch then stops
    #: them when SYNC stalls; off, the heartbeat watch alone guards a dead host
    sync_watch: bool = True
    #: (late cycles, of the last cycles): more stops a paced run
    overrun_budget: tuple[int, int] = (10, 100)
    #: periods a drive may be silent while the others answer (paced runs)
    silent_periods: int = 3
    eds: str | None = None
    expect: dict[str, int] = field(default_factory=dict)
    #: 0x605A for every drive (:data:`QUICK_STOP_OPTIONS`): 2 brakes on 0x6085 and ends
    #: "switch on disabled" (5/6 hold "quick stop active")
    quick_stop_option: int = 2
    #: the adapter (python-can's interface, channel, further bus arguments); None: the
    #: command line's, else the in-process simulated drives
    interface: str | None = None
    channel: str | None = None
    bus_kwargs: dict[str, Any] = field(default_factory=dict)
    axes: tuple[AxisConfig, AxisConfig, AxisConfig] = tuple(  # type: ignore[assignment]
        AxisConfig(i + 1, u) for i, u in enumerate(FINGER_UNITS))
    source: str = "the shipped defaults"

    @property
    def node_ids(self) -> tuple[int, int, int]:
        return tuple(a.node_id for a in self.axes)  # type: ignore[return-value]

    @property
    def units(self) -> tuple[AxisUnits, AxisUnits, AxisUnits]:
        return tuple(a.units for a in self.axes)  # type: ignore[return-value]

    def stopping(self, speed_limits: Any) -> tuple[Stopping, Stopping, Stopping]:
        """Each axis' stopping settings, defaults derived from ``speed_limits`` (3,)."""
        return tuple(a.stopping.resolved(float(v), a.units.unit == "rad")  # type: ignore
                     for a, v in zip(self.axes, speed_limits, strict=True))


def factor_group(units: AxisUnits) -> dict[int, tuple[int, int]]:
    """The CiA 402 factor group that makes the drive's position unit one increment of its
    encoder: 0x608F encoder resolution (increments, motor revolutions), 0x6091 gear ratio
    (motor, shaft revolutions), 0x6092 feed constant (feed, shaft revolutions); the
    driver's counts are then the encoder's, whatever the drive was set to before."""
    res = Fraction(units.counts_per_motor_rev).limit_denominator(1000)
    gear = Fraction(units.gear_ratio).limit_denominator(1000)
    feed = res * gear                    # increments per shaft revolution
    return {0x608F: (res.numerator, res.denominator),
            0x6091: (gear.numerator, gear.denominator),
            0x6092: (feed.numerator, feed.denominator)}


def _number(source: str, key: str, value: Any, lo: float, hi: float,
            integer: bool = False) -> Any:
    from spfinger.kinematics.errors import InputError
    from spfinger.kinematics.fileio import is_real_number

    ok = is_real_number(value) and lo <= value <= hi and (
        not integer or float(value).is_integer())
    if not ok:
        kind = "a whole number" if integer else "a number"
        raise InputError(f"must be {kind} in {lo:g}..{hi:g}", source=source, column=key,
                         value=value)
    return int(value) if integer else float(value)


def load_drive_config(path: str | None) -> DriveConfig:
    """Read and check a drive configuration (None: the defaults).

    Raises
    ------
    spfinger.kinematics.errors.InputError
        Naming the file, the key and the value on anything unusable.
    """
    if path is None:
        return DriveConfig()
    from spfinger.kinematics.errors import InputError
    from spfinger.kinematics.fileio import read_yaml

    data = read_yaml(path) or {}
    if not isinstance(data, dict):
        raise InputError("a drive configuration is a mapping of keys", source=path)
    unknown = sorted(set(map(str, data)) - _TOP)
    if unknown:
        raise InputError(f"unknown key (known: {', '.join(sorted(_TOP))})", source=path,
                         column=unknown[0])
    cfg = DriveConfig(source=str(path))
    top: dict[str, Any] = {}
    if "bitrate" in data:
        top["bitrate"] = _number(path, "bitrate", data["bitrate"], 10_000, 1_000_000, True)
    if "period_s" in data:
        top["period_s"] = _number(path, "period_s", data["period_s"], 1e-4, 1.0)
    if "host_id" in data:
        top["host_id"] = _number(path, "host_id", data["host_id"], 1, 127, True)
    for key in ("heartbeat_s", "heartbeat_timeout_s"):
        if key in data:
            top[key] = _number(path, key, data[key], 1e-3, 65.0)
    if "overrun_budget" in data:
        b = data["overrun_budget"]
        if not (isinstance(b, list) and len(b) == 2
                and all(isinstance(x, int) and not isinstance(x, bool) for x in b)
                and 0 <= b[0] <= b[1] and 1 <= b[1] <= 100_000):
            raise InputError("is [late cycles, of the last cycles], 0 <= late <= cycles",
                             source=path, column="overrun_budget", value=b)
        top["overrun_budget"] = (int(b[0]), int(b[1]))
    if "sync_watch" in data:
        if not isinstance(data["sync_watch"], bool):
            raise InputError("is true or false", source=path, column="sync_watch",
                             value=data["sync_watch"])
        top["sync_watch"] = data["sync_watch"]
    if data.get("eds") is not None:
        if not isinstance(data["eds"], str):
            raise InputError("must be a file name", source=path, column="eds",
                             value=data["eds"])
        from pathlib import Path

        eds = Path(path).parent / data["eds"]        # relative to the configuration
        if not eds.is_file():
            raise InputError("no such EDS file", source=path, column="eds",
                             value=data["eds"])
        top["eds"] = str(eds)
    if "expect" in data:
        exp = data["expect"] or {}
        if not isinstance(exp, dict) or set(exp) - {"vendor_id", "product_code"}:
            raise InputError("takes vendor_id and product_code", source=path,
                             column="expect", value=exp)
        top["expect"] = {k: _number(path, f"expect.{k}", v, 0, 2**32 - 1, True)
                         for k, v in exp.items()}
    if "silent_periods" in data:
        top["silent_periods"] = _number(path, "silent_periods", data["silent_periods"], 1,
                                        1000, True)
    if "quick_stop_option" in data:
        if data["quick_stop_option"] not in QUICK_STOP_OPTIONS or isinstance(
                data["quick_stop_option"], bool):
            raise InputError(f"is one of {', '.join(map(str, QUICK_STOP_OPTIONS))} (CiA 402 "
                             "0x605A)", source=path, column="quick_stop_option",
                             value=data["quick_stop_option"])
        top["quick_stop_option"] = int(data["quick_stop_option"])
    if "axes" in data:
        top["axes"] = _axes(path, data["axes"], cfg.axes)
    if "bus" in data:
        top.update(_bus(path, data["bus"]))
    cfg = replace(cfg, **top)
    if len(set(cfg.node_ids)) != 3 or cfg.host_id in cfg.node_ids:
        raise InputError("node ids must differ from each other and from host_id",
                         source=path, column="axes", value=list(cfg.node_ids))
    if cfg.heartbeat_timeout_s < 2 * cfg.heartbeat_s:
        raise InputError("must be at least two heartbeat periods", source=path,
                         column="heartbeat_timeout_s", value=cfg.heartbeat_timeout_s)
    return cfg


def _bus(path: str, data: Any) -> dict[str, Any]:
    from spfinger.kinematics.errors import InputError

    if not isinstance(data, dict):
        raise InputError("must be a mapping (interface, channel, kwargs)", source=path,
                         column="bus", value=data)
    unknown = sorted(set(map(str, data)) - _BUS)
    if unknown:
        raise InputError(f"unknown key (known: {', '.join(sorted(_BUS))})", source=path,
                         column=f"bus.{unknown[0]}")
    out: dict[str, Any] = {}
    for key in ("interface", "channel"):
        if data.get(key) is not None:
            if not isinstance(data[key], str | int) or isinstance(data[key], bool):
                raise InputError("must be a name", source=path, column=f"bus.{key}",
                                 value=data[key])
            out[key] = str(data[key])
    kwargs = data.get("kwargs") or {}
    if not isinstance(kwargs, dict):
        raise InputError("must be a mapping of python-can bus arguments", source=path,
                         column="bus.kwargs", value=kwargs)
    out["bus_kwargs"] = {str(k): v for k, v in kwargs.items()}
    return out


def _axes(path: str, data: Any, default: tuple[AxisConfig, ...]) -> tuple[AxisConfig, ...]:
    from spfinger.kinematics.errors import InputError

    if not isinstance(data, dict) or set(map(str, data)) - {"m1", "m2", "m3"}:
        raise InputError("takes m1, m2 and m3", source=path, column="axes",
                         value=sorted(map(str, data)) if isinstance(data, dict) else data)
    out = []
    for ax in default:
        entry = data.get(ax.units.name) or {}
        name = f"axes.{ax.units.name}"
        if not isinstance(entry, dict):
            raise InputError("must be a mapping", source=path, column=name, value=entry)
        unknown = sorted(set(map(str, entry)) - _AXIS)
        if unknown:
            raise InputError(f"unknown key (known: {', '.join(sorted(_AXIS))})",
                             source=path, column=f"{name}.{unknown[0]}")
        u: dict[str, Any] = {}
        for key, lo, hi in (("counts_per_motor_rev", 1, 1e9), ("gear_ratio", 1e-3, 1e6),
                            ("output_per_rev", 1e-6, 1e6),
                            ("hall_cycles_per_motor_rev", 1, 1000)):
            if key in entry:
                u[key] = _number(path, f"{name}.{key}", entry[key], lo, hi)
        if "feedback" in entry:
            if entry["feedback"] not in ("encoder", "hall"):
                raise InputError("is encoder or hall", source=path,
                                 column=f"{name}.feedback", value=entry["feedback"])
            u["feedback"] = entry["feedback"]
        node_id = ax.node_id if "node_id" not in entry else _number(
            path, f"{name}.node_id", entry["node_id"], 1, 127, True)
        homing = ax.homing_method if "homing_method" not in entry else _number(
            path, f"{name}.homing_method", entry["homing_method"], -128, 127, True)
        stop = {key: _number(path, f"{name}.{key}", entry[key], 1e-9, 1e9)
                for key in ("quick_stop_decel", "profile_velocity", "profile_accel",
                            "stop_margin") if key in entry}
        out.append(AxisConfig(node_id, replace(ax.units, **u), homing,
                              replace(ax.stopping, **stop)))
    return tuple(out)

"""A ROS 2 configuration of the calibrated finger: ros2_canopen's bus, ros2_control's system.

:func:`ros2_files` writes, from a parameter file and the drive configuration (``drives.yaml``):

- ``bus.yml``: ros2_canopen's bus configuration (the keys its manual documents, Lely's
  master and slave options and the CiA 402 driver's): the host as master with its SYNC
  period and heartbeat, one ``ros2_canopen::Cia402Driver`` per drive with the EDS, the
  PDOs that driver reads and writes, the unit scales and offsets from ROS joint units to
  drive counts (so a ROS joint position is spfinger's joint value: ``q1`` rad; the sliders
  ``m2``, ``m3`` in metres of travel from their zero), and the SDOs spfinger's own driver
  writes at start-up (factor group, software limits, stopping, the host heartbeat watch);
- ``mc3001.eds``: the EDS the bus names;
- ``finger.urdf``: the calibrated URDF (:func:`spfinger.calib.robot_files.urdf_text`) with a
  ``<ros2_control>`` system (``canopen_ros2_control/Cia402RobotSystem``): the three driven
  joints with their node ids and position/velocity interfaces;
- ``ros2_controllers.yaml``: the controller manager at the SYNC rate, a joint state
  broadcaster and a forward position controller for the driven joints.

Nothing here runs ROS: the files are generated and checked against what those packages
document (tests/spfinger/test_ros2.py says what is and is not checked).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from spfinger.drivers.cia402 import stopping_objects
from spfinger.drivers.config import DriveConfig, factor_group
from spfinger.drivers.od import OD, eds_path
from spfinger.kinematics import FingerModel, FingerParams

__all__ = ["ROS_JOINTS", "joint_scales", "ros2_files", "write_ros2"]

#: the URDF joint each drive moves (m1 turns q1 through the miter gears)
ROS_JOINTS = ("q1", "m2", "m3")
_MM = 1e-3


def joint_scales(params: FingerParams, config: DriveConfig) -> list[dict[str, float]]:
    """Per drive, ros2_canopen's conversions between the ROS joint and drive counts:
    ``counts = joint·scale_pos_to_dev + offset_pos_to_dev`` and
    ``joint = counts·scale_pos_from_dev + offset_pos_from_dev``; velocities scale alone.

    m1: ``q1 = r (m1 − o1)``, counts = m1·c; a slider joint is its travel in metres,
    ``(m − o)/1000``, counts = m·c (c: the axis' counts per rad or mm)."""
    out = []
    o, r = params.offsets, float(params.abduction_ratio)
    for k, axis in enumerate(config.axes):
        c = axis.units.counts_per_unit
        per = r if k == 0 else _MM           # joint units per motor unit
        out.append({"scale_pos_to_dev": c / per, "offset_pos_to_dev": float(o[k]) * c,
                    "scale_pos_from_dev": per / c, "offset_pos_from_dev": -float(o[k]) * per,
                    "scale_vel_to_dev": c / per, "scale_vel_from_dev": per / c})
    return out


def _sdo(index: int, sub: int, value: int, why: str) -> dict[str, Any]:
    return {"index": index, "sub_index": sub, "value": int(value), "why": why}


def _drive_sdos(params: FingerParams, config: DriveConfig, k: int) -> list[dict[str, Any]]:
    axis = config.axes[k]
    units = axis.units
    rotary = units.unit == "rad"
    out = []
    for index, (num, den) in factor_group(units).items():
        out += [_sdo(index, 1, num, "factor group: one user unit = one encoder count"),
                _sdo(index, 2, den, "factor group")]
    lo, hi = (float(v) for v in params.limits[k])
    out += [_sdo(OD.SOFTWARE_LIMITS, 1, units.to_counts(lo), "software limit, min (counts)"),
            _sdo(OD.SOFTWARE_LIMITS, 2, units.to_counts(hi), "software limit, max (counts)")]
    stop = axis.stopping.resolved(float(params.speed_limits[k]), rotary)
    names = {OD.QUICK_STOP_OPTION: "quick-stop option", OD.QUICK_STOP_DECEL:
             "quick-stop deceleration", OD.PROFILE_VELOCITY: "profile velocity",
             OD.PROFILE_ACCEL: "profile acceleration", OD.PROFILE_DECEL: "profile deceleration"}
    for index, value in stopping_objects(units, config.quick_stop_option, stop).items():
        out.append(_sdo(index, 0, value, names[index]))
    timeout_ms = max(1, round(config.heartbeat_timeout_s * 1000))
    out += [_sdo(OD.ABORT_CONNECTION, 0, 3, "on a lost host heartbeat: quick stop"),
            _sdo(OD.CONSUMER_HEARTBEAT, 1, (config.host_id << 16) | timeout_ms,
                 f"consume the host's heartbeat, {timeout_ms} ms")]
    if config.sync_watch:
        out.append(_sdo(OD.CYCLE_PERIOD, 0, round(config.period_s * 1e6),
                        "SYNC period, µs: a stalled SYNC stops the drive"))
    # no 0x60C2 (interpolation time period): the shipped EDS has none (the MC 3001's
    # manual would have to say); the cycle the drive interpolates over is 0x1006's
    return out


def _yaml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    return f'"{v}"'


def bus_text(params: FingerParams, config: DriveConfig, *, eds_name: str) -> str:
    """ros2_canopen's ``bus.yml`` (hand-written YAML: object indices in hex, a comment per
    SDO, as the package's own examples are written)."""
    period_ms = round(config.period_s * 1000)
    lines = [
        "# Generated by spfinger (spfinger.ros2) from the drive configuration "
        f"({config.source}) and the parameter file: ros2_canopen's bus configuration.",
        f"# Bitrate: bring the interface up at {config.bitrate} bit/s, e.g.",
        f"#   ip link set can0 up type can bitrate {config.bitrate}",
        "options:",
        '  dcf_path: "@BUS_CONFIG_PATH@"',
        "",
        "master:",
        f"  node_id: {config.host_id}",
        '  driver: "ros2_canopen::MasterDriver"',
        '  package: "canopen_master_driver"',
        f"  baudrate: {config.bitrate // 1000}",
        f"  sync_period: {round(config.period_s * 1e6)}",
        f"  heartbeat_producer: {max(1, round(config.heartbeat_s * 1000))}",
        "",
    ]
    scales = joint_scales(params, config)
    for k, axis in enumerate(config.axes):
        lines += [
            f"{ROS_JOINTS[k]}:",
            f"  node_id: {axis.node_id}",
            f'  dcf: "{eds_name}"',
            '  driver: "ros2_canopen::Cia402Driver"',
            '  package: "canopen_402_driver"',
            f"  period: {period_ms}",
            "  enable_lazy_load: false",
            "  heartbeat_consumer: true",
            f"  heartbeat_producer: {max(1, period_ms)}",
            "  switching_state: 2",
            "  position_mode: 8              # cyclic synchronous position",
            "  velocity_mode: 9              # cyclic synchronous velocity",
        ]
        for key, value in scales[k].items():
            lines.append(f"  {key}: {value!r}")
        lines.append("  sdo:")
        for s in _drive_sdos(params, config, k):
            lines.append(f"    - {{index: 0x{s['index']:04X}, sub_index: {s['sub_index']}, "
                         f"value: {s['value']}}}  # {s['why']}")
        lines += [
            "  tpdo:  # what the driver reads: statusword + mode, position + velocity",
            "    1:",
            "      enabled: true",
            '      cob_id: "auto"',
            "      transmission: 0x01",
            "      mapping:",
            "        - {index: 0x6041, sub_index: 0}",
            "        - {index: 0x6061, sub_index: 0}",
            "    2:",
            "      enabled: true",
            '      cob_id: "auto"',
            "      transmission: 0x01",
            "      mapping:",
            "        - {index: 0x6064, sub_index: 0}",
            "        - {index: 0x606C, sub_index: 0}",
            "  rpdo:  # what it writes: controlword + mode, the targets",
            "    1:",
            "      enabled: true",
            '      cob_id: "auto"',
            "      mapping:",
            "        - {index: 0x6040, sub_index: 0}",
            "        - {index: 0x6060, sub_index: 0}",
            "    2:",
            "      enabled: true",
            '      cob_id: "auto"',
            "      mapping:",
            "        - {index: 0x607A, sub_index: 0}",
            "        - {index: 0x60FF, sub_index: 0}",
            "",
        ]
    return "\n".join(lines)


def _ros2_control_block(params: FingerParams, config: DriveConfig, name: str,
                        can_interface: str) -> str:
    model = FingerModel(params)
    from spfinger.kinematics.tree import tree_from_model

    tree = tree_from_model(model)
    lines = [
        f'  <ros2_control name="{name}" type="system">',
        "    <hardware>",
        "      <plugin>canopen_ros2_control/Cia402RobotSystem</plugin>",
        "      <param name=\"bus_config\">bus.yml</param>",
        "      <param name=\"master_config\">master.dcf</param>",
        f"      <param name=\"can_interface_name\">{can_interface}</param>",
        "      <param name=\"master_bin\">\"\"</param>",
        "    </hardware>",
    ]
    for k, joint in enumerate(ROS_JOINTS):
        lo, hi = tree.limits[joint]
        scale = _MM if joint != "q1" else 1.0
        v = float(params.speed_limits[k]) * (float(params.abduction_ratio) if k == 0 else _MM)
        lines += [
            f'    <joint name="{joint}">',
            f'      <param name="node_id">{config.axes[k].node_id}</param>',
            '      <command_interface name="position">',
            f'        <param name="min">{lo * scale!r}</param>',
            f'        <param name="max">{hi * scale!r}</param>',
            "      </command_interface>",
            '      <command_interface name="velocity">',
            f'        <param name="min">{-abs(v)!r}</param>',
            f'        <param name="max">{abs(v)!r}</param>',
            "      </command_interface>",
            '      <state_interface name="position"/>',
            '      <state_interface name="velocity"/>',
            "    </joint>",
        ]
    lines.append("  </ros2_control>")
    return "\n".join(lines)


def controllers_text(config: DriveConfig) -> str:
    """ros2_control's controller configuration for the driven joints."""
    import yaml

    doc = {
        "controller_manager": {"ros__parameters": {
            "update_rate": round(1.0 / config.period_s),
            "joint_state_broadcaster": {"type": "joint_state_broadcaster/JointStateBroadcaster"},
            "forward_position_controller": {
                "type": "forward_command_controller/ForwardCommandController"},
        }},
        "forward_position_controller": {"ros__parameters": {
            "joints": list(ROS_JOINTS), "interface_name": "position"}},
    }
    return ("# Generated by spfinger: the driven joints' controllers. The passive joints (q2, "
            "q3, q4, beta) follow\n# from the loops: spfinger.kinematics.tree."
            "joint_values_from_motors computes them.\n" + yaml.safe_dump(doc, sort_keys=False))


def ros2_files(params: FingerParams, config: DriveConfig, *, name: str = "spfinger",
               source: str = "", can_interface: str = "can0") -> dict[str, str]:
    """The configuration's files, name → text."""
    from spfinger.calib.robot_files import urdf_text

    eds = Path(config.eds) if config.eds else None
    eds_name = eds.name if eds is not None else "mc3001.eds"
    eds_text = eds.read_text() if eds is not None else eds_path().read_text()
    urdf = urdf_text(FingerModel(params), name=name, source=source)
    urdf = urdf.replace("</robot>", _ros2_control_block(params, config, name, can_interface)
                        + "\n</robot>")
    return {"bus.yml": bus_text(params, config, eds_name=eds_name), eds_name: eds_text,
            "finger.urdf": urdf, "ros2_controllers.yaml": controllers_text(config)}


def write_ros2(params: FingerParams, config: DriveConfig, directory: str | os.PathLike[str],
               *, source: str = "", can_interface: str = "can0") -> list[Path]:
    """Write :func:`ros2_files` into ``directory`` (all or nothing); returns the paths."""
    from spfinger.kinematics.fileio import atomic_write_text, staged_outputs

    out = Path(directory)
    files = ros2_files(params, config, source=source, can_interface=can_interface)
    with staged_outputs() as staged:
        folder = staged.dir(out)
        for fname, text in files.items():
            atomic_write_text(folder / fname, text)
    return [out / f for f in files]


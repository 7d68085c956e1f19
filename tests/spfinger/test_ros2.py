"""The ROS 2 configuration against what ros2_canopen and ros2_control document, with the
EDS read by canopen's own parser. No ROS is installed here: nothing is launched; what is
checked is the files' structure, keys, objects, PDO mappings and unit conversions."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

import canopen
import numpy as np
import pytest
import yaml
import yourdfpy

from spfinger.drivers.config import load_drive_config
from spfinger.kinematics import FingerModel, save_params
from spfinger.kinematics.tree import joint_values_from_motors
from spfinger.ros2 import ROS_JOINTS, joint_scales, write_ros2
from spfinger.sim.truth import draw_truth
from tests.conftest import box_samples

PARAMS = draw_truth(seed=5).replace(registration=None)
MODEL = FingerModel(PARAMS)

# ros2_canopen's manual (user-guide/configuration.rst, cia402-driver.rst): Lely's master and
# slave options and the CiA 402 driver's own
MASTER_KEYS = {"node_id", "driver", "package", "baudrate", "vendor_id", "product_code",
               "revision_number", "serial_number", "heartbeat_multiplier",
               "heartbeat_consumer", "heartbeat_producer", "emcy_inhibit_time", "sync_period",
               "sync_window", "sync_overflow", "error_behavior", "nmt_inhibit_time", "start",
               "start_nodes", "start_all_nodes", "reset_all_nodes", "stop_all_nodes",
               "boot_time"}
DEVICE_KEYS = {"driver", "package", "enable_lazy_load", "dcf", "dcf_path", "node_id",
               "revision_number", "serial_number", "heartbeat_multiplier",
               "heartbeat_consumer", "heartbeat_producer", "error_behavior", "rpdo", "tpdo",
               "boot", "mandatory", "reset_communication", "software_file",
               "software_version", "configuration_file", "restore_configuration",
               "sdo_timeout_ms", "sdo"}
CIA402_KEYS = {"polling", "period", "switching_state", "scale_pos_to_dev", "scale_vel_to_dev",
               "scale_pos_from_dev", "scale_vel_from_dev", "position_mode", "velocity_mode",
               "torque_mode", "offset_pos_to_dev", "offset_pos_from_dev"}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("ros2") / "finger_bus"
    write_ros2(PARAMS, load_drive_config(None), out, source="cal.json")
    return out


def test_bus_yml_keys_are_the_documented_ones(folder):
    bus = yaml.safe_load((folder / "bus.yml").read_text())
    assert set(bus) == {"options", "master", *ROS_JOINTS}
    assert bus["options"] == {"dcf_path": "@BUS_CONFIG_PATH@"}
    assert set(bus["master"]) <= MASTER_KEYS
    config = load_drive_config(None)
    assert bus["master"]["sync_period"] == round(config.period_s * 1e6)
    assert bus["master"]["baudrate"] * 1000 == config.bitrate
    ids = []
    for k, joint in enumerate(ROS_JOINTS):
        dev = bus[joint]
        assert set(dev) <= DEVICE_KEYS | CIA402_KEYS, set(dev) - DEVICE_KEYS - CIA402_KEYS
        assert (folder / dev["dcf"]).exists()
        assert dev["node_id"] == config.axes[k].node_id
        assert dev["driver"] == "ros2_canopen::Cia402Driver"
        assert dev["period"] == round(config.period_s * 1000)
        ids.append(dev["node_id"])
        for pdo in (*dev["tpdo"].values(), *dev["rpdo"].values()):
            assert set(pdo) <= {"enabled", "cob_id", "transmission", "mapping"}
    assert len(set(ids)) == 3 and bus["master"]["node_id"] not in ids


def test_every_sdo_and_pdo_entry_exists_in_the_eds_as_canopen_reads_it(folder):
    bus = yaml.safe_load((folder / "bus.yml").read_text())
    od = canopen.import_od(str(folder / bus["q1"]["dcf"]))
    for joint in ROS_JOINTS:
        dev = bus[joint]
        for s in dev["sdo"]:
            obj = od[s["index"]]
            var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) \
                else obj[s["sub_index"]]
            assert "w" in var.access_type, (hex(s["index"]), var.access_type)
            lo = var.min if var.min is not None else -(2 ** 31)
            hi = var.max if var.max is not None else 2 ** 32
            assert lo <= s["value"] <= hi, (hex(s["index"]), s["value"])
            var.encode_raw(s["value"])          # fits the object's data type
        for kind, count in (("tpdo", 4), ("rpdo", 4)):
            assert len(dev[kind]) <= count
            for pdo in dev[kind].values():
                bits = 0
                for entry in pdo["mapping"]:
                    var = od[entry["index"]]
                    assert var.pdo_mappable, hex(entry["index"])
                    bits += len(var)
                assert bits <= 64


def test_unit_conversions_give_spfingers_joints(folder):
    config = load_drive_config(None)
    scales = joint_scales(PARAMS, config)
    M = box_samples(MODEL, 50, seed=2)
    values = joint_values_from_motors(MODEL, M)
    for k, joint in enumerate(ROS_JOINTS):
        units = config.axes[k].units
        s = scales[k]
        counts = M[:, k] * units.counts_per_unit
        ros = counts * s["scale_pos_from_dev"] + s["offset_pos_from_dev"]
        want = values[joint] * (1e-3 if joint != "q1" else 1.0)
        np.testing.assert_allclose(ros, want, atol=1e-12)
        back = ros * s["scale_pos_to_dev"] + s["offset_pos_to_dev"]
        np.testing.assert_allclose(back, counts, rtol=1e-12, atol=1e-6)
    bus = yaml.safe_load((folder / "bus.yml").read_text())
    # the software limits are the parameter file's motor limits in counts
    for k, joint in enumerate(ROS_JOINTS):
        sdo = {(s["index"], s["sub_index"]): s["value"] for s in bus[joint]["sdo"]}
        c = config.axes[k].units.counts_per_unit
        assert sdo[(0x607D, 1)] == round(PARAMS.limits[k, 0] * c)
        assert sdo[(0x607D, 2)] == round(PARAMS.limits[k, 1] * c)
        # the default quick stop brings the speed limit to rest in 50 ms
        assert sdo[(0x6085, 0)] == round(PARAMS.speed_limits[k] / 0.05 * c)
        assert sdo[(0x1016, 1)] >> 16 == config.host_id


def test_urdf_ros2_control_and_controllers_agree(folder):
    root = ET.parse(folder / "finger.urdf").getroot()
    urdf_joints = {j.get("name") for j in root.findall("joint")}
    (rc,) = root.findall("ros2_control")
    assert rc.find("hardware/plugin").text == "canopen_ros2_control/Cia402RobotSystem"
    params = {p.get("name") for p in rc.findall("hardware/param")}
    assert params == {"bus_config", "master_config", "can_interface_name", "master_bin"}
    bus = yaml.safe_load((folder / "bus.yml").read_text())
    for j in rc.findall("joint"):
        assert j.get("name") in urdf_joints
        assert int(j.find("param[@name='node_id']").text) == bus[j.get("name")]["node_id"]
        assert {c.get("name") for c in j.findall("command_interface")} == {"position",
                                                                           "velocity"}
    assert [j.get("name") for j in rc.findall("joint")] == list(ROS_JOINTS)
    ctl = yaml.safe_load((folder / "ros2_controllers.yaml").read_text())
    assert ctl["controller_manager"]["ros__parameters"]["update_rate"] == 100
    assert set(ctl["forward_position_controller"]["ros__parameters"]["joints"]) <= urdf_joints
    # a URDF library still reads the file with its ros2_control tag, and its FK is spfinger's
    urdf = yourdfpy.URDF.load(str(folder / "finger.urdf"), load_meshes=False)
    m = box_samples(MODEL, 1, seed=1)[-1]
    v = joint_values_from_motors(MODEL, m)
    urdf.update_cfg({j: float(v[j][0]) * (1e-3 if j in ("m2", "m3") else 1.0)
                     for j in urdf.actuated_joint_names})
    np.testing.assert_allclose(urdf.get_transform("fingertip", "palm")[:3, 3] * 1e3,
                               MODEL.tip_from_motors(m), atol=1e-9)


def test_cli_ros2_export_and_refusals(tmp_path):
    src = tmp_path / "cal.json"
    save_params(PARAMS, src)
    run = subprocess.run([sys.executable, "-m", "spfinger", "export", "--params", str(src),
                          "--format", "ros2", "--out", str(tmp_path / "ros"),
                          "--can-interface", "can1"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "nothing was run in ROS" in run.stdout
    assert "<param name=\"can_interface_name\">can1</param>" in (
        tmp_path / "ros" / "finger.urdf").read_text()
    bad = subprocess.run([sys.executable, "-m", "spfinger", "export", "--params", str(src),
                          "--format", "json", "--drives", str(src),
                          "--out", str(tmp_path / "x.json")], capture_output=True, text=True)
    assert bad.returncode != 0 and "--drives is for --format ros2" in bad.stderr
    assert not (tmp_path / "x.json").exists()

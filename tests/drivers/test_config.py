"""The drive configuration file, and the driver and the simulated drives following it."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from spfinger.drivers.config import DriveConfig, factor_group, load_drive_config
from spfinger.drivers.units import FINGER_UNITS
from spfinger.kinematics.errors import InputError
from spfinger.sim.truth import default_truth
from spfinger.workflows import open_backend


def test_defaults_are_the_shipped_units_and_node_ids():
    cfg = load_drive_config(None)
    assert cfg.node_ids == (1, 2, 3) and cfg.units == FINGER_UNITS
    assert cfg.period_s == 0.01 and cfg.bitrate == 250_000


def test_a_file_overrides_what_it_names(tmp_path):
    f = tmp_path / "drives.yaml"
    f.write_text("period_s: 0.005\nbitrate: 1000000\nexpect: {vendor_id: 0x147}\n"
                 "axes:\n  m2: {node_id: 12, gear_ratio: 20, output_per_rev: 0.25}\n"
                 "  m3: {node_id: 13, homing_method: -1}\n")
    cfg = load_drive_config(str(f))
    assert cfg.node_ids == (1, 12, 13) and cfg.period_s == 0.005
    assert cfg.bitrate == 1_000_000 and cfg.expect == {"vendor_id": 0x147}
    m2 = cfg.units[1]
    assert m2.counts_per_unit == pytest.approx(4096 * 20 / 0.25)
    assert cfg.axes[2].homing_method == -1 and cfg.units[2] == FINGER_UNITS[2]


@pytest.mark.parametrize("text, needle", [
    ("speed: 3\n", "column 'speed': unknown key"),
    ("axes:\n  m2: {node_id: 200}\n", "column 'axes.m2.node_id': must be a whole number"),
    ("axes:\n  m2: {node_id: 1}\n", "node ids must differ"),
    ("axes:\n  m4: {}\n", "column 'axes': takes m1, m2 and m3"),
    ("axes:\n  m1: {gear: 3}\n", "column 'axes.m1.gear': unknown key"),
    ("axes:\n  m1: {feedback: optical}\n", "column 'axes.m1.feedback': is encoder or hall"),
    ("period_s: fast\n", "column 'period_s': must be a number"),
    ("heartbeat_s: 0.1\nheartbeat_timeout_s: 0.15\n", "at least two heartbeat periods"),
    ("bitrate: [1\n", "not valid YAML"),
])
def test_a_bad_file_is_one_clear_error(tmp_path, text, needle):
    f = tmp_path / "drives.yaml"
    f.write_text(text)
    with pytest.raises(InputError) as err:
        load_drive_config(str(f))
    assert str(f) in str(err.value) and needle in str(err.value)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("gear", [16.0, 15.9, 3.7])
def test_the_factor_group_makes_the_position_unit_one_encoder_increment(gear):
    from dataclasses import replace

    units = replace(FINGER_UNITS[1], gear_ratio=gear)
    group = factor_group(units)
    res, g, feed = (Fraction(*group[i]) for i in (0x608F, 0x6091, 0x6092))
    assert res * g / feed == 1
    assert float(g) == pytest.approx(gear, rel=1e-6)
    assert all(0 < v < 2**32 for pair in group.values() for v in pair)


def test_the_driver_and_the_in_process_drives_follow_the_configuration():
    from dataclasses import replace

    truth = default_truth()
    cfg = DriveConfig(period_s=0.005)
    cfg = replace(cfg, axes=tuple(replace(a, node_id=a.node_id + 20) for a in cfg.axes))
    with open_backend("can", truth, drives=cfg) as (finger, sim):
        assert [d.node_id for d in finger.drives] == [21, 22, 23]
        assert finger.period == 0.005 and sim.period == 0.005
        group = finger.drives[2].read_factor_group()
        assert group == factor_group(cfg.units[2])
        m0 = finger.read_encoders()
        finger.command_velocities(np.array([0.0, -1.0, 0.0]))
        for _ in range(200):                               # 1 s of 5 ms cycles
            finger.sync()
        # 1 s of simulated time (2 mm had the drives kept 10 ms): the lag and gain cost 3 %
        assert finger.read_encoders()[1] - m0[1] == pytest.approx(-1.0, abs=0.05)


def test_a_drives_own_eds_is_read_and_a_bad_one_named(tmp_path):
    from spfinger.drivers.od import eds_path, object_dictionary

    (tmp_path / "mine.eds").write_text(eds_path().read_text(encoding="utf-8"))
    f = tmp_path / "drives.yaml"
    f.write_text("eds: mine.eds\n")
    cfg = load_drive_config(str(f))
    assert cfg.eds == str(tmp_path / "mine.eds")
    assert object_dictionary(2, cfg.eds)[0x1800][1].default == 0x182
    f.write_text("eds: missing.eds\n")
    with pytest.raises(InputError, match="no such EDS file"):
        load_drive_config(str(f))
    (tmp_path / "bad.eds").write_text("[1000\nnot an eds\n")
    with pytest.raises(InputError, match="not a readable EDS file") as err:
        object_dictionary(2, str(tmp_path / "bad.eds"))
    assert "bad.eds" in str(err.value) and "\n" not in str(err.value)


def test_the_bus_section_is_every_can_commands_adapter(tmp_path):
    import argparse

    from spfinger.commands._args import bus_settings

    cfg_file = tmp_path / "drives.yaml"
    cfg_file.write_text("bus: {interface: udp_multicast, channel: 239.1.2.3, "
                        "kwargs: {port: 43001}}\n")
    cfg = load_drive_config(str(cfg_file))
    assert (cfg.interface, cfg.channel, cfg.bus_kwargs) == ("udp_multicast", "239.1.2.3",
                                                            {"port": 43001})

    def args(interface=None, channel=None, kwargs=()):
        return argparse.Namespace(interface=interface, channel=channel,
                                  bus_kwargs=list(kwargs))

    assert bus_settings(args(), cfg) == ("udp_multicast", "239.1.2.3", {"port": 43001})
    # the command line's port over the file's; another interface drops the file's bus
    assert bus_settings(args(kwargs=["port=43002"]), cfg)[2] == {"port": 43002}
    assert bus_settings(args("pcan", "PCAN_USBBUS1"), cfg) == ("pcan", "PCAN_USBBUS1", {})
    # no bus section: the in-process simulated drives
    assert bus_settings(args(), load_drive_config(None)) == ("synchronous", None, {})
    cfg_file.write_text("bus: {interface: pcan, chanel: PCAN_USBBUS1}\n")
    with pytest.raises(InputError, match=r"bus\.chanel"):
        load_drive_config(str(cfg_file))

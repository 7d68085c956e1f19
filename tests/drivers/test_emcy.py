"""EMCY frames decoded into what they mean and what to change."""

from __future__ import annotations

from spfinger.drivers.emcy import describe_emergency


def test_a_heartbeat_loss_names_the_setting_to_change():
    line = describe_emergency(0x8130, 0x11, heartbeat_timeout_s=0.06)
    assert line.startswith("EMCY 0x8130 heartbeat or node guarding lost")
    assert "0.06 s, heartbeat_timeout_s" in line
    assert "error register 0x11: generic, communication" in line
    assert "raise heartbeat_timeout_s in drives.yaml" in line


def test_codes_by_class_and_unknown_codes():
    assert "CAN overrun" in describe_emergency(0x8110, 0x11)
    assert "following error" in describe_emergency(0x8611, 0x21)
    assert "device profile" in describe_emergency(0x8611, 0x21)
    unknown = describe_emergency(0xFF42, 0x80)
    assert "device specific error" in unknown and "manufacturer" in unknown
    assert "0x1016" in describe_emergency(0x8130, 0x11)      # no watch armed by this host

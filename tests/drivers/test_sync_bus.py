"""The synchronous in-process bus: python-can's interface, canopen's own client on it, and
the same study frames as python-can's threaded virtual bus."""

from __future__ import annotations

import itertools
import time

import can
import numpy as np
import pytest

from spfinger.drivers.bus import open_bus
from spfinger.sim.truth import default_truth
from spfinger.workflows import open_backend

_channels = itertools.count()


def _channel() -> str:
    return f"sync-test-{next(_channels)}"


def _msg(can_id: int, *data: int) -> can.Message:
    return can.Message(arbitration_id=can_id, data=list(data), is_extended_id=False)


def test_frames_reach_the_other_buses_on_the_channel_in_order_and_at_once():
    ch = _channel()
    a, b, c = open_bus("synchronous", ch), open_bus("synchronous", ch), \
        open_bus("synchronous", _channel())
    heard: list[int] = []
    notifier = can.Notifier(b, [lambda m: heard.append(m.arbitration_id)])
    try:
        for i in range(1, 6):
            a.send(_msg(0x100 + i, i))
            assert heard[-1] == 0x100 + i        # delivered before send returned
        b.send(_msg(0x200))                      # never to the sender itself
        assert heard == [0x101, 0x102, 0x103, 0x104, 0x105]
        assert a.recv(0.01).arbitration_id == 0x200   # a has no notifier: queued
        assert a.recv(0.01) is None
        assert c.recv(0.01) is None              # another channel hears nothing
    finally:
        notifier.stop()
        for bus in (a, b, c):
            bus.shutdown()


def test_a_shut_down_bus_refuses_to_send_and_is_not_delivered_to():
    ch = _channel()
    a, b = open_bus("synchronous", ch), open_bus("synchronous", ch)
    b.shutdown()
    a.send(_msg(0x123))                          # nobody listening: no error, no queue
    a.shutdown()
    with pytest.raises(can.CanOperationError):
        a.send(_msg(0x123))


def test_canopens_own_sdo_client_talks_to_a_local_node():
    canopen = pytest.importorskip("canopen")
    from spfinger.drivers.od import OD, object_dictionary

    ch = _channel()
    server_net, client_net = canopen.Network(open_bus("synchronous", ch)), \
        canopen.Network(open_bus("synchronous", ch))
    server_net.connect()
    client_net.connect()
    try:
        local = canopen.LocalNode(5, object_dictionary(5))
        server_net.add_node(local)
        remote = canopen.RemoteNode(5, object_dictionary(5))
        client_net.add_node(remote)
        remote.sdo.RESPONSE_TIMEOUT = 0.2     # an answer is there at once, or never
        remote.sdo[OD.SOFTWARE_LIMITS][1].raw = -12345
        assert local.sdo[OD.SOFTWARE_LIMITS][1].raw == -12345
        assert remote.sdo[OD.SOFTWARE_LIMITS][1].raw == -12345
    finally:
        for net in (server_net, client_net):
            bus = net.bus
            net.disconnect()
            bus.shutdown()


def _encoder_log(interface: str, cycles: int = 150) -> np.ndarray:
    truth = default_truth()
    out = []
    with open_backend("can", truth, interface=interface, channel=_channel()) as (finger, _):
        for k in range(cycles):
            if k < 60:
                finger.command_velocities([0.05 * np.sin(0.1 * k), -2.0, 1.5])
            else:
                finger.command_positions([-0.05, -4.0, -3.0])
            finger.sync()
            out.append(finger.read_encoders())
    return np.array(out)


def test_the_same_frames_as_the_threaded_virtual_bus():
    # the driver waits for every drive's answer each cycle, so python-can's threaded
    # virtual bus and the synchronous one must give the same readings to the last count:
    # a bus that delivered SYNC before the targets sent ahead of it would not
    sync = _encoder_log("synchronous")
    np.testing.assert_array_equal(sync, _encoder_log("synchronous"))    # reproducible
    np.testing.assert_array_equal(sync, _encoder_log("virtual"))
    assert np.ptp(sync, axis=0).min() > 0    # every motor moved


def _networks(ch: str, n: int = 2) -> list:
    from spfinger.drivers.bus import network_on

    nets = [network_on(open_bus("synchronous", ch)) for _ in range(n)]
    for net in nets:
        net.connect()
    return nets


def _close(nets: list) -> None:
    for net in nets:
        bus = net.bus
        net.disconnect()
        bus.shutdown()


def test_canopen_networks_exchange_data_frames_without_python_can_frames(monkeypatch):
    from spfinger.drivers.sync_bus import SynchronousNetwork

    a, b = _networks(_channel())
    heard: list[tuple] = []
    b.subscribe(0x181, lambda cid, data, stamp: heard.append((cid, data, stamp)))
    built: list[int] = []
    real = can.Message.__init__

    def counting(self, *args, **kwargs):
        built.append(kwargs.get("arbitration_id", -1))
        real(self, *args, **kwargs)

    monkeypatch.setattr(can.Message, "__init__", counting)
    try:
        assert isinstance(a, SynchronousNetwork)
        a.send_message(0x181, b"\x27\x02\x10\x00\x00\x00")
        assert heard and heard[0][:2] == (0x181, bytearray(b"\x27\x02\x10\x00\x00\x00"))
        assert isinstance(heard[0][1], bytearray)        # as python-can frames carry it
        assert abs(heard[0][2] - time.time()) < 5.0      # stamped like a received frame
        assert built == []                               # no python-can frame on the way
        a.send_message(0x701, b"", remote=True)          # remote frames: the usual way
        assert built == [0x701]
    finally:
        _close([a, b])


def test_a_bus_with_another_listener_gets_every_frame_the_python_can_way():
    # a logger (or a test) listening on the receiving bus must hear the frames canopen
    # does: then the fast path stands aside, for that bus and for every frame
    a, b = _networks(_channel())
    canopen_heard: list[int] = []
    recorded: list[int] = []
    b.subscribe(0x281, lambda cid, data, stamp: canopen_heard.append(cid))
    try:
        a.send_message(0x281, b"\x01")
        b.notifier.add_listener(lambda msg: recorded.append(msg.arbitration_id))
        a.send_message(0x281, b"\x02")
        a.send_message(0x080, b"")
        assert canopen_heard == [0x281, 0x281]
        assert recorded == [0x281, 0x080]
        b.notifier.listeners.pop()          # the recorder gone: the fast path again
        a.send_message(0x281, b"\x03")
        assert canopen_heard == [0x281, 0x281, 0x281] and recorded == [0x281, 0x080]
    finally:
        _close([a, b])


def test_a_failing_canopen_callback_is_logged_not_raised_at_the_sender(caplog):
    a, b = _networks(_channel())

    def broken(cid, data, stamp):
        raise RuntimeError("callback broke")

    b.subscribe(0x181, broken)
    try:
        with caplog.at_level("ERROR"):
            a.send_message(0x181, b"\x00")       # as canopen's own listener: logged
        assert "callback broke" in caplog.text
    finally:
        _close([a, b])


def test_networks_on_other_buses_are_canopens_own():
    import canopen

    from spfinger.drivers.bus import network_on
    from spfinger.drivers.sync_bus import SynchronousNetwork

    bus = open_bus("virtual", _channel())
    try:
        net = network_on(bus)
        assert type(net) is canopen.Network and not isinstance(net, SynchronousNetwork)
    finally:
        bus.shutdown()


def test_on_a_channel_of_three_each_receiving_bus_gets_the_frame_its_own_way():
    a, b, c = _networks(_channel(), 3)
    heard: dict[str, list[int]] = {"b": [], "c": []}
    recorded: list[int] = []
    b.subscribe(0x181, lambda cid, data, stamp: heard["b"].append(cid))
    c.subscribe(0x181, lambda cid, data, stamp: heard["c"].append(cid))
    c.notifier.add_listener(lambda msg: recorded.append(msg.arbitration_id))
    try:
        a.send_message(0x181, b"\x01")
        assert heard == {"b": [0x181], "c": [0x181]} and recorded == [0x181]
    finally:
        _close([a, b, c])

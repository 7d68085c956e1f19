"""Transports chosen by name, like python-can itself.

``synchronous`` (in-process, the default for studies:
:class:`~spfinger.drivers.sync_bus.SynchronousBus`), ``virtual``
(python-can's in-process bus: a thread hand-off per frame, as with real adapters),
``udp_multicast`` (simulated drives in another process; it echoes a sender's own frames,
which the driver ignores by COB-ID), or any real python-can interface (``pcan`` with
channel ``PCAN_USBBUS1``, ``socketcan`` ``can0``, ``kvaser`` ...). SocketCAN/vcan is not
available on the build machines.
"""

from __future__ import annotations

import gc
import logging
from typing import Any

__all__ = ["DEFAULT_CHANNELS", "ECHOING", "IN_PROCESS", "network_on", "open_bus",
           "parse_bus_kwargs", "stop_notifier"]

DEFAULT_CHANNELS = {"synchronous": "spfinger", "virtual": "spfinger",
                    "udp_multicast": "239.74.163.2"}
#: the interfaces on which simulated drives answer in this process
IN_PROCESS = ("synchronous", "virtual")
#: the interfaces on which a bus hears its own frames (udp_multicast loops them back)
ECHOING = ("udp_multicast",)


def open_bus(interface: str = "synchronous", channel: str | None = None,
             bitrate: int = 250_000, **kwargs: Any) -> Any:
    """Open a python-can bus (a :class:`~spfinger.drivers.sync_bus.SynchronousBus` for
    ``synchronous``); raises DriveError with the interface named on failure."""
    import can

    from spfinger.drivers.errors import DriveError

    ch = channel if channel is not None else DEFAULT_CHANNELS.get(interface)
    # a bus whose constructor fails half-way warns "not properly shut down" when it is
    # collected, a second line after the error: keep python-can quiet until it is gone
    log = logging.getLogger("can")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        try:
            if interface == "synchronous":
                from spfinger.drivers.sync_bus import SynchronousBus

                return SynchronousBus(channel=ch, **kwargs)
            if interface in ("virtual", "udp_multicast"):
                return can.Bus(interface=interface, channel=ch, **kwargs)
            return can.Bus(interface=interface, channel=ch, bitrate=bitrate, **kwargs)
        except (can.CanError, OSError, ImportError, ValueError, TypeError) as exc:
            message = f"cannot open CAN interface {interface!r} channel {ch!r}: {exc}"
        gc.collect()
    finally:
        log.setLevel(level)
    raise DriveError(message)


def network_on(bus: Any) -> Any:
    """A ``canopen.Network`` on an open bus: on a
    :class:`~spfinger.drivers.sync_bus.SynchronousBus`, a
    :class:`~spfinger.drivers.sync_bus.SynchronousNetwork` (data frames between canopen
    networks without python-can frame objects in between); on any other, canopen's own."""
    import canopen

    from spfinger.drivers.sync_bus import SynchronousBus, SynchronousNetwork

    return SynchronousNetwork(bus) if isinstance(bus, SynchronousBus) else canopen.Network(bus)


def stop_notifier(network: Any) -> None:
    """Stop a connected ``canopen.Network``'s notifier (its listeners hear no more frames).

    On a :class:`~spfinger.drivers.sync_bus.SynchronousBus` the reader thread is not waited
    for: frames reach the listeners on the sender's thread, never on the reader's, which
    only sleeps and ends at its next wake; joining it cost an in-process study up to a
    reader slice per network closed. On any other bus the reader is joined (a frame it is
    delivering is delivered before the listeners stop).
    """
    notifier = network.notifier
    if notifier is None:
        return
    from spfinger.drivers.sync_bus import SynchronousBus

    notifier.stop(timeout=0.0 if isinstance(network.bus, SynchronousBus) else 5.0)


def parse_bus_kwargs(items: list[str] | None) -> dict[str, Any]:
    """``["port=43250", "fd=false"]`` → ``{"port": 43250, "fd": False}`` (python-can's own
    ``--bus-kwargs`` convention: whole numbers, floats and true/false are converted).

    Raises
    ------
    spfinger.kinematics.errors.InputError
        On an item without ``=``.
    """
    from spfinger.kinematics.errors import InputError

    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise InputError("a bus argument is KEY=VALUE", column="--bus-kwargs", value=item)
        value: Any = text
        if text.lower() in ("true", "false"):
            value = text.lower() == "true"
        else:
            for conv in (int, float):
                try:
                    value = conv(text)
                    break
                except ValueError:
                    continue
        out[key.strip()] = value
    return out

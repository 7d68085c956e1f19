"""An in-process CAN bus with synchronous delivery (the ``synchronous`` interface), and
the canopen network that sends on it without building python-can frames where nothing
but canopen listens."""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any, ClassVar

import can
import canopen
from canopen.network import MessageListener

__all__ = ["SynchronousBus", "SynchronousNetwork"]

_log = logging.getLogger(__name__)
_READER_SLICE = 0.25   # s


class SynchronousBus(can.BusABC):
    """An in-process bus that hands every frame to the other buses on its channel at once,
    on the sender's thread.

    python-can's ``virtual`` bus queues a deep copy of each frame for every receiver,
    whose notifier thread then wakes to take it: an in-process study spent 42 % of its
    time in those hand-offs. Here ``send`` calls the receivers' listeners (those of the
    :class:`can.Notifier` that canopen attaches, found through python-can's notifier
    registry) directly, so a SYNC returns with the simulated drives' answers already
    delivered; without a notifier, frames queue for ``recv``. The order of delivery is
    the order of sending, so in-process studies are reproducible frame for frame.

    The frame object itself is delivered (no copy): listeners must not modify it, which
    canopen's do not.

    :class:`SynchronousNetwork` (a canopen network on this bus) goes one step further for
    data frames: see :meth:`send_data`.

    Parameters
    ----------
    channel : str
        Buses on the same channel hear each other (never themselves).
    """

    # channel → its buses, replaced (never changed in place) on join and leave, so that
    # send reads it without a lock
    _channels: ClassVar[dict[str, tuple[SynchronousBus, ...]]] = {}
    _registry_lock = threading.Lock()

    def __init__(self, channel: str = "spfinger", **kwargs: Any) -> None:
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"synchronous in-process channel {channel!r}"
        self._channel = str(channel)
        self._queue: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        # one delivery at a time into this bus (the heartbeat thread sends too); reentrant
        # because a delivery can make this bus's own node answer, which delivers back
        self._delivering = threading.RLock()
        self._notifier: can.Notifier | None = None     # the running one reading this bus
        # its listeners as last seen, what to call for each (see _handlers), and the
        # canopen network that is all a data frame reaches (see send_data)
        self._listeners: list[Any] = []
        self._calls: tuple[Any, ...] = ()
        self._network: canopen.Network | None = None
        self._peers: tuple[SynchronousBus, ...] = ()   # the other buses on the channel
        self._open = True
        self._closed = threading.Event()
        with self._registry_lock:
            self._join(self._channel, (*self._channels.get(self._channel, ()), self))

    @classmethod
    def _join(cls, channel: str, buses: tuple[SynchronousBus, ...]) -> None:
        """Set the channel's buses, and each one's peers (the registry lock held)."""
        if buses:
            cls._channels[channel] = buses
        else:
            cls._channels.pop(channel, None)
        for bus in buses:
            bus._peers = tuple(b for b in buses if b is not bus)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        if not msg.timestamp:
            msg.timestamp = time.time()      # what an adapter stamps a received frame with
        for peer in self._peers:
            peer._deliver(msg)

    def send_data(self, can_id: int, data: bytes) -> None:
        """Send a data frame (11-bit id) to the other buses of the channel. Where a
        canopen network is all that listens to data frames, it goes as canopen's own
        listener would hand it on, straight to ``Network.notify`` (canopen's hook for
        custom transports), and no python-can frame is built; a bus with another listener
        (a logger, a test recording frames), or none, gets it as :meth:`send` delivers.

        A frame through here costs a third of one through ``send`` (the frame object, the
        notifier's listener and canopen's send path are a study's largest single cost)."""
        if not self._open:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        stamp = time.time()              # what an adapter stamps a received frame with
        for peer in self._peers:
            # (each bus decides under its own lock: a listener added meanwhile still
            # hears the frame)
            if not peer._notify(can_id, data, stamp):
                peer._deliver(can.Message(arbitration_id=can_id, data=data,
                                          is_extended_id=False, timestamp=stamp))

    def _canopen_network(self) -> canopen.Network | None:
        """The canopen network that alone hears data frames on this bus, or None."""
        notifier = self._current_notifier()
        if notifier is None:
            return None
        if notifier.listeners != self._listeners:
            self._calls = self._handlers(notifier.listeners)
        return self._network

    def _notify(self, can_id: int, data: bytes, stamp: float) -> bool:
        """A data frame to this bus's canopen network (stamped ``stamp``, time.time());
        False, delivering nothing, when something else listens here too (or nothing)."""
        self._delivering.acquire()      # (not "with": twice the cost, on every frame)
        try:
            network = self._canopen_network()
            if network is None:
                return False
            if self._open:
                try:
                    # a bytearray, as python-can's frames carry their data
                    network.notify(can_id, bytearray(data), stamp)
                except Exception as exc:   # as canopen's listener does: log it
                    _log.error("canopen network failed on frame 0x%03X: %s", can_id, exc)
            return True
        finally:
            self._delivering.release()

    def _current_notifier(self) -> can.Notifier | None:
        notifier = self._notifier
        if notifier is None or notifier.stopped:
            # python-can lets one running notifier read a bus; looked up again only
            # when it stops (the registry's lookup, a lock and a scan, on every frame
            # was a tenth of a frame's cost)
            notifier = self._notifier = next(
                (n for n in can.Notifier.find_instances(self) if not n.stopped), None)
        return notifier

    def _deliver(self, msg: can.Message) -> None:
        self._delivering.acquire()      # (not "with": twice the cost, on every frame)
        try:
            if not self._open:
                return
            notifier = self._current_notifier()
            if notifier is None:
                self._queue.put(msg)
                return
            if notifier.listeners != self._listeners:
                self._calls = self._handlers(notifier.listeners)
            for call in self._calls:
                try:
                    call(msg)
                except Exception as exc:       # as a notifier thread would: log it
                    _log.error("listener %r failed on %s: %s", call, msg, exc)
        finally:
            self._delivering.release()

    def _handlers(self, listeners: list[Any]) -> tuple[Any, ...]:
        """What delivering a frame calls for each listener: as python-can's notifier
        calls ``listener(msg)``, but a :class:`can.Listener` that keeps the base class's
        ``__call__`` (which only calls ``on_message_received``) gets that method itself,
        one Python frame less on every frame for every listener.

        Also sets the canopen network that alone hears data frames (for
        :meth:`send_data`): one of canopen's own listeners, and besides it only listeners
        that say they act on remote frames alone (a true ``remote_frames_only``)."""
        self._listeners = list(listeners)
        data_listeners = [lst for lst in listeners
                          if not getattr(lst, "remote_frames_only", False)]
        only = data_listeners[0] if len(data_listeners) == 1 else None
        self._network = (only.network if type(only) is MessageListener
                         and isinstance(only.network, canopen.Network) else None)
        return tuple(
            lst.on_message_received if isinstance(lst, can.Listener)
            and type(lst).__call__ is can.Listener.__call__ else lst
            for lst in listeners)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if can.Notifier.find_instances(self):
            # the notifier's reader thread: deliveries go straight to its listeners and
            # nothing ever queues here. It looks for its stop between calls, so the slice
            # is what a join of it can take (spfinger.drivers.bus.stop_notifier does not
            # join it; canopen's Network.disconnect does); each wake takes the GIL from the
            # study (a wake every 5 ms made a study 10 % slower), hence a quarter second.
            self._closed.wait(_READER_SLICE if timeout is None
                              else min(timeout, _READER_SLICE))
            return None
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            return self._queue.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def shutdown(self) -> None:
        self._open = False
        self._closed.set()
        with self._registry_lock:
            self._join(self._channel, tuple(
                b for b in self._channels.get(self._channel, ()) if b is not self))
        self._peers = ()
        super().shutdown()


class SynchronousNetwork(canopen.Network):
    """A canopen network whose data frames on a :class:`SynchronousBus` go by
    :meth:`SynchronousBus.send_data` (straight to the receiving networks' ``notify``,
    canopen's documented way to feed it frames from a custom transport, wherever canopen
    alone listens), and every other frame, or any frame on another bus, the way
    ``canopen.Network`` sends it."""

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        bus = self.bus
        # (canopen's own send then checks for a failed notifier thread: on this bus that
        # thread carries no frames, only sleeps, and has nothing to fail on)
        if not remote and can_id <= 0x7FF and isinstance(bus, SynchronousBus):
            bus.send_data(can_id, data)
            return
        super().send_message(can_id, data, remote)

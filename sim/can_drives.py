"""The finger's three simulated MC3001 drives on one CAN bus.

Each drive is a :class:`spfinger.sim.mc3001.SimulatedMC3001` (a CiA 301/402 device on
canopen's ``LocalNode``, its object dictionary the shipped EDS). This module is the glue a
bus and a finger need: on SYNC every drive takes up its synchronous RPDOs and hands its
command to the motor, the finger's physics advance one period, and every drive sends the
TPDOs due; RTR frames (node guarding, which canopen's listener drops) reach the drives
through a listener of their own; a watch thread runs the drives' heartbeat, guarding and
SYNC watches and event timers on wall-clock time.

With ``clock="wall"`` (drives in a process of their own, ``spfinger sim-drives``)
the motors move on wall-clock time, whether or not SYNC comes, so a dead host is a real
event for them: they run on at their last command until a watch stops them. With
``clock="sync"`` (in-process studies) the physics step once per SYNC, on simulated time.
"""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Callable
from typing import Any

from spfinger.drivers.bus import network_on, stop_notifier
from spfinger.drivers.od import SYNC_ID
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.mc3001 import Faults, SimulatedMC3001

__all__ = ["Faults", "SimulatedBusDrives", "SimulatedMC3001"]


class SimulatedBusDrives:
    """The finger's three simulated drives on one CAN network.

    Parameters
    ----------
    bus : a python-can bus (``open_bus("synchronous", ch)``, python-can's ``virtual``, ...).
    finger : the simulated finger whose axes the drives move (its period is the cycle), or
        a :class:`spfinger.sim.hand.SimulatedHand` (every finger's axes, one per node id).
    node_ids : drive node ids, one per axis (a finger's m1, m2, m3 by default).
    sync_loss : probability that a SYNC is lost before it reaches the drives (they keep
        their targets and do not answer that cycle; their motors run on).
    on_step : called with the finger after every wall-clock physics step (the simulated
        lab's world file: what its tracker and camera film).
    """

    def __init__(self, bus: Any, finger: SimulatedFinger | Any,
                 node_ids: tuple[int, ...] = (1, 2, 3),
                 faults: dict[int, Faults] | None = None, clock: str = "sync",
                 sync_loss: float = 0.0, seed: int = 0,
                 on_step: Callable[[SimulatedFinger], None] | None = None) -> None:
        if clock not in ("sync", "wall"):
            raise ValueError(f"clock is 'sync' or 'wall' (got {clock!r})")
        self.clock = clock
        self._on_step = on_step
        self._physics = threading.Lock()
        self._stop = threading.Event()
        self._rearmed = threading.Event()      # a drive armed a watch: look again now
        self.finger = finger
        self.network = network_on(bus)
        # the notifier's receive timeout is how long stopping it can take (default 1 s)
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.connect()  # the bus is open already: this starts the notifier
        self.drives = [SimulatedMC3001(self.network, nid, finger.axes[i], finger.axes[i].units,
                                       (faults or {}).get(nid), on_armed=self._rearmed.set)
                       for i, nid in enumerate(node_ids)]
        self.syncs = 0
        # a SYNC lost on the bus: the drives neither take up new targets nor answer that
        # cycle, while their motors run on (with clock="sync" time still passes)
        self.sync_loss = float(sync_loss)
        self.syncs_lost = 0
        self._sync_rng = random.Random(seed)
        self.network.subscribe(SYNC_ID, self._on_sync)
        self.network.notifier.add_listener(_RemoteFrames(self.drives))
        self._threads = [threading.Thread(target=self._watch_loop, daemon=True,
                                          name="sim-drives-watch")]
        if clock == "wall":
            self._threads.append(threading.Thread(target=self._physics_loop, daemon=True,
                                                  name="sim-drives-physics"))
        for t in self._threads:
            t.start()

    def _step(self) -> None:
        with self._physics:
            for d in self.drives:
                d.apply()
            self.finger.sync()
            if self._on_step is not None:
                self._on_step(self.finger)

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.sync_loss and self._sync_rng.random() < self.sync_loss:
            with self._physics:
                self.syncs_lost += 1
                if self.clock == "sync":
                    self.finger.sync()
            return
        self._physics.acquire()         # (not "with": twice the cost, every cycle)
        try:
            on_sync_clock = self.clock == "sync"
            for d in self.drives:          # (each drive's own: one pass does both)
                d.take_sync_rpdos()
                if on_sync_clock:
                    d.apply()
            if on_sync_clock:
                self.finger.sync()
            self.syncs += 1
            for d in self.drives:
                d.on_sync()
        finally:
            self._physics.release()

    def _physics_loop(self) -> None:
        """clock="wall": the motors move every period of wall-clock time, SYNC or not."""
        period = self.finger.period
        nxt = time.monotonic()
        while not self._stop.is_set():
            nxt += period
            self._step()
            wait = nxt - time.monotonic()
            if wait > 0:
                self._stop.wait(wait)
            else:
                nxt = time.monotonic()          # fell behind: keep the period from here

    def _watch_loop(self) -> None:
        # a tenth of the shortest armed timeout (2-100 ms): a loss is caught within 10 % of
        # its timeout, and in-process studies (1 s timeouts) are not woken every 2 ms (each
        # wake takes the GIL from the study); a drive arming a watch wakes the loop, so a
        # short watch armed during a long wait is kept from its start
        while not self._stop.is_set():
            self._rearmed.wait(self._watch_interval())
            self._rearmed.clear()
            now = time.monotonic()
            for d in self.drives:
                d.watch(now)

    def _watch_interval(self) -> float:
        armed = [t for t in (d.shortest_watch() for d in self.drives) if t is not None]
        return min(max(0.1 * min(armed), 0.002), 0.1) if armed else 0.1

    def drive(self, node_id: int) -> SimulatedMC3001:
        return next(d for d in self.drives if d.node_id == node_id)

    def close(self) -> None:
        self._stop.set()
        self._rearmed.set()
        for t in self._threads:
            t.join(1.0)
        for d in self.drives:
            d.close()
        stop_notifier(self.network)


class _RemoteFrames:
    """A python-can listener for the RTR frames canopen's own listener drops: node
    guarding requests (0x700 + node id)."""

    #: it acts on remote frames alone: a synchronous bus need not show it data frames
    #: (:meth:`spfinger.drivers.sync_bus.SynchronousBus.send_data`)
    remote_frames_only = True

    def __init__(self, drives: list[SimulatedMC3001]) -> None:
        self._by_cob = {0x700 + d.node_id: d for d in drives}

    def __call__(self, msg: Any) -> None:
        # called for every frame on the bus: the check itself, not a call to it
        if msg.is_remote_frame:
            drive = self._by_cob.get(msg.arbitration_id)
            if drive is not None:
                drive.on_guard_request()

    on_message_received = __call__

    def on_error(self, exc: Exception) -> None:
        """python-can's listener interface; a bus error is the notifier's to report."""

    def stop(self) -> None:
        """python-can's listener interface: nothing to release."""

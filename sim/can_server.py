"""Simulated drives served until stopped (``spfinger sim-drives``).

Runs the simulated finger's three MC3001 drives on a python-can bus (``udp_multicast`` to
reach a driver in another process): they boot like real drives (boot-up frames,
pre-operational) and, on ``clock="wall"``, move their motors on their own real-time clock
whether or not SYNC comes, so any CANopen tool can be pointed at them and a dead master is
a real event for them.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from spfinger.sim.can_drives import SimulatedBusDrives
from spfinger.sim.drive import DriveEffects
from spfinger.sim.finger import SimulatedFinger

__all__ = ["FOLLOWING_ERROR", "serve"]

#: the EMCY code of the fault ``serve(fault=...)`` raises: a following error, one of the
#: codes the MC V3.0 manuals list
FOLLOWING_ERROR = 0x8611


def serve(bus: Any, truth: Any, *, node_ids: tuple[int, ...] = (1, 2, 3),
          period: float = 0.01, ideal: bool = False, clock: str = "wall",
          stop: threading.Event, seconds: float = 600.0,
          on_ready: Callable[[], None] | None = None, world: str | None = None,
          truth_spec: str | None = None, unplug: tuple[int, float] | None = None,
          fault: tuple[int, float] | None = None, finger: Any = None) -> int:
    """Serve the drives on ``bus`` until ``stop`` is set or ``seconds`` pass; the number of
    SYNC cycles served. ``world``: a file the true motor positions go to as they move
    (:class:`spfinger.sim.lab.WorldWriter`; ``truth_spec`` names the truth in it).
    ``unplug``: (node id, s) the drive whose cable is pulled that long after the first
    SYNC (:meth:`spfinger.sim.mc3001.SimulatedMC3001.unplug`); ``fault``: (node id, s) the
    drive that faults then (a following error, EMCY 0x8611: it brakes on its quick-stop
    ramp and enters "fault"). ``finger``: what the drives move instead of a simulated
    finger of ``truth`` (a :class:`spfinger.sim.hand.SimulatedHand`: one drive per node
    id, every finger's)."""
    import sys

    from spfinger.sim.lab import WorldWriter

    # three drives, their physics, watch, heartbeat and receive threads share one GIL: at
    # the default 5 ms switch interval a frame waits for the interpreter longer than a
    # real drive ever takes to answer (gaps of 20-35 ms seen at 10 ms periods)
    sys.setswitchinterval(0.0005)
    if finger is None:
        finger = SimulatedFinger(truth, period=period,
                                 effects=DriveEffects.ideal() if ideal else DriveEffects())
    writer = WorldWriter(world, truth_spec) if world else None
    drives = SimulatedBusDrives(bus, finger, node_ids=node_ids, clock=clock,
                                on_step=None if writer is None else writer.step)
    def after_first_sync(node: int, after: float, act: Callable[[Any], None], what: str
                         ) -> None:
        def run() -> None:
            while drives.syncs == 0 and not stop.wait(0.002):
                pass
            if not stop.wait(after):
                act(drives.drive(node))
                print(f"node {node} {what}", flush=True)

        threading.Thread(target=run, daemon=True).start()

    if unplug is not None:
        after_first_sync(*unplug, lambda d: d.unplug(), "unplugged")
    if fault is not None:
        after_first_sync(*fault, lambda d: d.send_emcy(FOLLOWING_ERROR, 0x20),
                         "faulted (following error, EMCY 0x8611)")
    try:
        if on_ready is not None:
            on_ready()
        stop.wait(seconds)
    finally:
        drives.close()
        if writer is not None:
            writer.close()
    return drives.syncs

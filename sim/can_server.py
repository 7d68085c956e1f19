"""Simulated drives in their own process: ``python -m spfinger.sim.can_server``.

Runs the simulated finger's three MC3001 drives on a python-can bus (``udp_multicast`` to
reach a driver in another process) until stopped (SIGTERM/SIGINT) or ``--seconds`` pass.
Prints ``ready`` on stdout once listening, so a caller can wait for it.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m spfinger.sim.can_server", description=__doc__)
    ap.add_argument("--interface", default="udp_multicast")
    ap.add_argument("--channel", default=None)
    ap.add_argument("--bus-kwargs", nargs="*", default=[], metavar="KEY=VALUE",
                    help="python-can bus arguments, e.g. port=43250 for udp_multicast")
    ap.add_argument("--period", type=float, default=0.01, help="physics step per SYNC, s")
    ap.add_argument("--truth", help="true geometry (default: the default truth)")
    ap.add_argument("--ideal", action="store_true", help="ideal drives")
    ap.add_argument("--seconds", type=float, default=600.0, help="give up after this long")
    ap.add_argument("--clock", choices=("wall", "sync"), default="wall",
                    help="wall (default): the motors move on wall-clock time, SYNC or not, "
                         "like real drives; sync: one physics step per SYNC")
    args = ap.parse_args(argv)

    from spfinger.drivers.bus import open_bus, parse_bus_kwargs
    from spfinger.kinematics import load_params
    from spfinger.sim.can_drives import SimulatedBusDrives
    from spfinger.sim.drive import DriveEffects
    from spfinger.sim.finger import SimulatedFinger
    from spfinger.sim.truth import default_truth

    truth = load_params(args.truth) if args.truth else default_truth()
    finger = SimulatedFinger(truth, period=args.period,
                             effects=DriveEffects.ideal() if args.ideal else DriveEffects())
    bus = open_bus(args.interface, args.channel, **parse_bus_kwargs(args.bus_kwargs))
    drives = SimulatedBusDrives(bus, finger, clock=args.clock)
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    print("ready", flush=True)
    done.wait(args.seconds)
    drives.close()
    bus.shutdown()
    print(f"served {drives.syncs} SYNC cycles", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

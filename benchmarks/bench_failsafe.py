"""How fast the drives stop on their own when the controller dies.

``spfinger sim-drives`` in one process, ``spfinger run-path --backend can`` (the flexion
square) over ``udp_multicast`` in another; once a slider moves, the controller is
SIGKILLed and all three drives are polled by SDO through upstream ``canopen.RemoteNode``
(statusword, velocity actual 0x606C, position against 0x607D): when each left "operation
enabled", when its velocity actual reached 0, whether any position passed the software
limits. Medians over ``--runs`` kills (default 5), with the machine's load.

    python benchmarks/bench_failsafe.py [--runs 5] [--drives DRIVES.yaml]
"""

from __future__ import annotations

import argparse
import math
import os
import random
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import time

from _machine import describe


def one_kill(drives_yaml: str | None) -> dict[str, float | bool]:
    import can
    import canopen

    from spfinger.drivers.od import object_dictionary

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        port = s.getsockname()[1]
    group = f"239.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}"
    bus = ["--interface", "udp_multicast", "--channel", group, "--bus-kwargs", f"port={port}"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    cli = [sys.executable, "-m", "spfinger.cli"]
    server = subprocess.Popen([*cli, "sim-drives", *bus], stdout=subprocess.PIPE, text=True,
                              env=env)
    watcher = net = None
    try:
        assert server.stdout is not None and server.stdout.readline().strip() == "ready"
        extra = ["--drives", drives_yaml] if drives_yaml else []
        with tempfile.TemporaryDirectory() as out:
            controller = subprocess.Popen(
                [*cli, "run-path", "--path", "square", "--trials", "1", "--backend", "can",
                 *bus, *extra, "--no-plots", "--out", os.path.join(out, "run")],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
            watcher = can.Bus(interface="udp_multicast", channel=group, port=port)
            # wait until a slider moves (its TPDO2 positions; no SDO while the controller
            # lives: its own transfers would cross ours), then a random moment later
            deadline, last, moving = time.monotonic() + 60, None, 0
            while moving < 20:
                if time.monotonic() > deadline or controller.poll() is not None:
                    raise RuntimeError("the controller never got the finger moving")
                msg = watcher.recv(0.5)
                if msg is not None and msg.arbitration_id == 0x282:
                    pos = struct.unpack_from("<i", msg.data, 2)[0]
                    moving = moving + 1 if last is not None and abs(pos - last) > 50 else 0
                    last = pos
            time.sleep(random.uniform(0.0, 0.3))
            t_kill = time.monotonic()
            controller.send_signal(signal.SIGKILL)
            net = canopen.Network(watcher)
            net.NOTIFIER_CYCLE = 0.05
            net.connect()
            nodes = []
            for nid in (1, 2, 3):
                node = canopen.RemoteNode(nid, object_dictionary(nid))
                net.add_node(node)
                node.sdo.RESPONSE_TIMEOUT = 0.5
                nodes.append(node)

            def read(node, index, fmt="<i"):
                return struct.unpack(fmt, node.sdo.upload(index, 0))[0]

            limits = [(struct.unpack("<i", n.sdo.upload(0x607D, 1))[0],
                       struct.unpack("<i", n.sdo.upload(0x607D, 2))[0]) for n in nodes]
            out_of_oe = [float("nan")] * 3
            moving_until = [0.0] * 3
            inside = True
            while time.monotonic() - t_kill < 0.5:
                for i, n in enumerate(nodes):
                    sw, v = read(n, 0x6041, "<H"), read(n, 0x606C)
                    t = time.monotonic() - t_kill
                    if sw & 0x6F != 0x27 and math.isnan(out_of_oe[i]):
                        out_of_oe[i] = t
                    if v != 0:
                        moving_until[i] = t
            for i, n in enumerate(nodes):
                pos = read(n, 0x6064)
                inside &= limits[i][0] <= pos <= limits[i][1]
            controller.wait(10)
            return {"out_of_oe_ms": 1e3 * max(out_of_oe), "at_rest_ms": 1e3 * max(moving_until),
                    "inside_limits": inside}
    finally:
        if net is not None:
            net.disconnect()
        elif watcher is not None:
            watcher.shutdown()
        server.send_signal(signal.SIGTERM)
        server.wait(10)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5, help="kills (default 5)")
    ap.add_argument("--drives", default=None,
                    help="drive configuration for the controller (default: the defaults)")
    args = ap.parse_args()
    rows = [one_kill(args.drives) for _ in range(args.runs)]
    oe = [r["out_of_oe_ms"] for r in rows]
    rest = [r["at_rest_ms"] for r in rows]
    print(f"SIGKILL of run-path against spfinger sim-drives, {args.runs} runs "
          f"(the slowest of the three drives each run):")
    print(f"  out of 'operation enabled': median {statistics.median(oe):.0f} ms, "
          f"range {min(oe):.0f}-{max(oe):.0f} ms")
    print(f"  at rest (velocity actual 0): median {statistics.median(rest):.0f} ms, "
          f"range {min(rest):.0f}-{max(rest):.0f} ms   (target: within 100 ms)")
    print(f"  inside the software limits: {sum(bool(r['inside_limits']) for r in rows)}/"
          f"{len(rows)}")


if __name__ == "__main__":
    print(describe("start"), flush=True)
    main()
    print(describe("end"))

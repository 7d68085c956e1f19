"""A CAN bridge that impairs what it forwards (``spfinger can-bridge``).

Two buses, the host's side and the drives' side (two udp_multicast groups and ports, say),
and every frame forwarded both ways through what a real USB adapter and a real bus add:
loss by frame class, a latency with a random part (each direction in order: a frame never
overtakes an earlier one, as on one bus and one adapter queue), and a low-priority babbler
on both sides. What it cannot be is a bus with arbitration: a babbler here costs the
receivers' time, not the bus's bandwidth.

Frame classes by COB-ID (CiA 301 predefined connection set): ``nmt`` 0x000, ``sync``
0x080, ``emcy`` 0x081-0x0FF, ``tpdo`` 0x180/0x280/0x380/0x480 + node, ``rpdo``
0x200/0x300/0x400/0x500 + node, ``sdo`` 0x580-0x67F, ``heartbeat`` 0x700-0x77F (the
host's and the drives'), ``other`` the rest.
"""

from __future__ import annotations

import heapq
import random
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

__all__ = ["FRAME_CLASSES", "BridgedDrives", "Impairment", "frame_class", "parse_loss",
           "run_bridge"]

FRAME_CLASSES = ("nmt", "sync", "emcy", "tpdo", "rpdo", "sdo", "heartbeat", "other")


def frame_class(can_id: int) -> str:
    """The CiA 301 class of an 11-bit COB-ID (see the module's table)."""
    if can_id == 0:
        return "nmt"
    if can_id == 0x080:
        return "sync"
    if can_id < 0x100:
        return "emcy"
    if 0x180 <= can_id < 0x580:
        return "tpdo" if (can_id >> 7) % 2 == 1 else "rpdo"
    if can_id < 0x680:
        return "sdo" if can_id >= 0x580 else "other"
    if 0x700 <= can_id < 0x780:
        return "heartbeat"
    return "other"


@dataclass(frozen=True)
class Impairment:
    """What the bridge does to the frames.

    Parameters
    ----------
    loss : frame class → probability that a frame of it is lost (each direction).
    latency_s : fixed one-way delay, s. jitter_s : a uniform random part on top, s.
    babble_hz : frames per second a babbler sends on each side (id ``babble_id``, 8 bytes:
        low priority, nobody's object).
    seed : the random draws'.
    """

    loss: dict[str, float] = field(default_factory=dict)
    latency_s: float = 0.0
    jitter_s: float = 0.0
    babble_hz: float = 0.0
    babble_id: int = 0x7F0
    seed: int = 0
    #: (node id, s): every frame from and to that node dropped from this long after the
    #: first SYNC on (a drive's cable pulled in the middle of a run); None: nothing cut
    cut: tuple[int, float] | None = None

    def __post_init__(self) -> None:
        unknown = sorted(set(self.loss) - set(FRAME_CLASSES))
        if unknown:
            raise ValueError(f"unknown frame class {unknown[0]!r} (known: "
                             f"{', '.join(FRAME_CLASSES)})")
        bad = {k: v for k, v in self.loss.items() if not 0.0 <= v <= 1.0}
        if bad:
            raise ValueError(f"loss of {next(iter(bad))} must be in 0..1 (got "
                             f"{next(iter(bad.values()))})")
        if self.latency_s < 0 or self.jitter_s < 0 or self.babble_hz < 0:
            raise ValueError("latency, jitter and babble rate must not be negative")

    def describe(self) -> str:
        lost = ", ".join(f"{k} {100 * v:g} %" for k, v in sorted(self.loss.items()) if v)
        return (f"loss {lost or 'none'}; latency {1e3 * self.latency_s:g} ms + U(0, "
                f"{1e3 * self.jitter_s:g}) ms; babbler {self.babble_hz:g} frames/s")


def parse_loss(text: str) -> dict[str, float]:
    """``"sync=0.01,rpdo=0.01,tpdo=0.01"`` (or ``"all=0.1"``: every class but NMT and SDO,
    the configuration before the run) → a loss table."""
    out: dict[str, float] = {}
    for item in filter(None, (p.strip() for p in text.split(","))):
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"{item!r} is not CLASS=PROBABILITY")
        try:
            p = float(value)
        except ValueError:
            raise ValueError(f"{item!r}: {value!r} is not a number") from None
        names = ("sync", "emcy", "tpdo", "rpdo", "heartbeat") if name == "all" else (name,)
        for n in names:
            out[n] = p
    Impairment(loss=out)            # the checks
    return out


class _Echoes:
    """The frames the bridge sent on one bus, until that bus hands them back: a
    udp_multicast socket hears its own datagrams, and forwarding those would loop."""

    def __init__(self) -> None:
        self._pending: Counter = Counter()
        self._lock = threading.Lock()

    def sent(self, msg: Any) -> None:
        with self._lock:
            self._pending[(msg.arbitration_id, bytes(msg.data))] += 1

    def is_echo(self, msg: Any) -> bool:
        key = (msg.arbitration_id, bytes(msg.data))
        with self._lock:
            if self._pending[key] > 0:
                self._pending[key] -= 1
                return True
            return False


#: when the first SYNC passed the bridge (the cut's clock; one bridge per process)
_FIRST_SYNC: list[float | None] = [None]


class _Direction:
    """One way through the bridge: loss, then a delay that keeps the order."""

    def __init__(self, out: Any, imp: Impairment, rng: random.Random, stats: Counter,
                 name: str, echoes: _Echoes) -> None:
        self.out, self.imp, self.rng, self.stats, self.name = out, imp, rng, stats, name
        self.echoes = echoes
        self.queue: list[tuple[float, int, Any]] = []
        self.seq = 0
        self.last_due = 0.0
        self.cond = threading.Condition()

    def take(self, msg: Any) -> None:
        cls = frame_class(msg.arbitration_id)
        if self.imp.cut is not None and self._cut(msg, cls):
            self.stats[f"{self.name} cut"] += 1
            return
        p = self.imp.loss.get(cls, 0.0)
        if p and self.rng.random() < p:
            self.stats[f"{self.name} {cls} lost"] += 1
            return
        self.stats[f"{self.name} {cls}"] += 1
        if not (self.imp.latency_s or self.imp.jitter_s):
            self._send(msg)
            return
        due = time.monotonic() + self.imp.latency_s + self.rng.uniform(0, self.imp.jitter_s)
        with self.cond:
            due = max(due, self.last_due)          # in order: nothing overtakes
            self.last_due = due
            self.seq += 1
            heapq.heappush(self.queue, (due, self.seq, msg))
            self.cond.notify()

    def _cut(self, msg: Any, cls: str) -> bool:
        """Whether a frame belongs to the cut node, once the cut is due."""
        node, after = self.imp.cut  # type: ignore[misc]
        if cls == "sync" and _FIRST_SYNC[0] is None:
            _FIRST_SYNC[0] = time.monotonic()
        if _FIRST_SYNC[0] is None or time.monotonic() - _FIRST_SYNC[0] < after:
            return False
        cid = msg.arbitration_id
        if cls == "nmt":
            return len(msg.data) > 1 and msg.data[1] == node
        return cls not in ("sync", "other") and (cid & 0x7F) == node

    def _send(self, msg: Any) -> None:
        try:
            self.echoes.sent(msg)
            self.out.send(msg)
        except Exception:                          # a full queue: lost, as on an adapter
            self.stats[f"{self.name} send failed"] += 1

    def pump(self, stop: threading.Event) -> None:
        while not stop.is_set():
            with self.cond:
                if not self.queue:
                    self.cond.wait(0.05)
                    continue
                due, _, msg = self.queue[0]
                wait = due - time.monotonic()
                if wait > 0:
                    self.cond.wait(wait)
                    continue
                heapq.heappop(self.queue)
            self._send(msg)


def run_bridge(host: Any, drives: Any, imp: Impairment, stop: threading.Event, *,
               on_ready: Any = None) -> Counter:
    """Forward between the ``host`` and ``drives`` buses until ``stop`` is set; the counts
    of frames forwarded and lost per direction and class."""
    import can

    stats: Counter = Counter()
    rng = random.Random(imp.seed)
    echoes = {id(host): _Echoes(), id(drives): _Echoes()}
    down = _Direction(drives, imp, random.Random(rng.random()), stats, "host→drives",
                      echoes[id(drives)])
    up = _Direction(host, imp, random.Random(rng.random()), stats, "drives→host",
                    echoes[id(host)])
    threads = []

    def receive(bus: Any, way: _Direction) -> None:
        mine = echoes[id(bus)]
        while not stop.is_set():
            msg = bus.recv(0.05)
            if msg is None or msg.arbitration_id == imp.babble_id or mine.is_echo(msg):
                continue
            way.take(msg)

    def babble() -> None:
        period = 1.0 / imp.babble_hz
        msg = can.Message(arbitration_id=imp.babble_id, data=bytes(8), is_extended_id=False)
        nxt = time.monotonic()
        while not stop.is_set():
            for bus in (host, drives):
                try:
                    bus.send(msg)          # (its echo is dropped by its id)
                except Exception:
                    stats["babble send failed"] += 1
            stats["babble"] += 1
            nxt += period
            wait = nxt - time.monotonic()
            if wait > 0:
                stop.wait(wait)
            else:
                nxt = time.monotonic()

    for target, targs in ((receive, (host, down)), (receive, (drives, up)),
                          (down.pump, (stop,)), (up.pump, (stop,))):
        threads.append(threading.Thread(target=target, args=targs, daemon=True))
    if imp.babble_hz > 0:
        threads.append(threading.Thread(target=babble, daemon=True))
    for t in threads:
        t.start()
    if on_ready is not None:
        on_ready()
    try:
        stop.wait()
    finally:
        stop.set()
        for way in (down, up):
            with way.cond:
                way.cond.notify_all()
        for t in threads:
            t.join(1.0)
    return stats


class BridgedDrives:
    """``spfinger sim-drives`` on one side of ``spfinger can-bridge`` and the host's bus on
    the other, each in a process of its own (tests and benchmarks: a driver on an impaired
    transport, the drives elsewhere). A context manager; :attr:`bridge_report` holds the
    bridge's counts once closed.

    Parameters
    ----------
    host, drives : (multicast group, port) of the host's side and the drives' side.
    impairment : the bridge's command-line options (``["--loss", "all=0.1", ...]``).
    sim_args : more ``sim-drives`` options (``["--drives", "drives.yaml"]``).
    """

    def __init__(self, host: tuple[str, int], drives: tuple[str, int],
                 impairment: list[str] | None = None, sim_args: list[str] | None = None,
                 seconds: float = 600.0) -> None:
        self.host, self.drives = host, drives
        self.impairment = list(impairment or [])
        self.sim_args = list(sim_args or [])
        self.seconds = seconds
        self.bridge_report = ""
        self._procs: list[Any] = []

    @property
    def host_args(self) -> list[str]:
        """The CAN options of a command on the host's side."""
        return ["--interface", "udp_multicast", "--channel", self.host[0], "--bus-kwargs",
                f"port={self.host[1]}"]

    def __enter__(self) -> BridgedDrives:
        import os
        import subprocess
        import sys

        env = dict(os.environ, PYTHONUNBUFFERED="1")
        cli = [sys.executable, "-m", "spfinger.cli"]
        g, p = self.drives
        cmds = [[*cli, "sim-drives", "--interface", "udp_multicast", "--channel", g,
                 "--bus-kwargs", f"port={p}", "--seconds", str(self.seconds), *self.sim_args],
                [*cli, "can-bridge", "--host-channel", self.host[0], "--host-bus-kwargs",
                 f"port={self.host[1]}", "--drives-channel", g, "--drives-bus-kwargs",
                 f"port={p}", "--seconds", str(self.seconds), *self.impairment]]
        try:
            for cmd in cmds:
                proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        text=True, env=env)
                self._procs.append(proc)
                line = proc.stdout.readline().strip()
                if line != "ready":
                    proc.wait(10)
                    raise RuntimeError(f"{cmd[3]} did not start: {proc.stderr.read()[-800:]}")
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc: Any) -> None:
        import subprocess

        for proc in reversed(self._procs):
            proc.terminate()
        for proc in self._procs:
            try:
                _, err = proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                _, err = proc.communicate()
            if "can-bridge" in " ".join(proc.args):
                self.bridge_report = err
        self._procs = []

"""The CAN driver on an imperfect transport: fault → outcome, time to stop, tracking error.

``spfinger run-path`` (the flexion square, path following, one trial) on the host's side of
``spfinger can-bridge``, ``spfinger sim-drives`` (wall clock, the simulator's drive
effects) on the other, three processes. Per case: the outcome (completed, or the error's
first words), the largest tracking error of the task phase as the driver saw it (the
model fingertip from the readings against the path's reference, mm; the median of the
repeats) and its ratio to the clean bridge's. For the faults that must stop the finger (a
pulled cable, a drive reset by another node), the time from the fault until every drive
stands still, read by a third process on the drives' side from the drives' own velocity
(0x606C by SDO every few ms: a drive's own word, not the host's).

Then, optionally, the false-stop rate: clean runs with busy processes beside them.

Run: ``python benchmarks/bench_can_faults.py [--repeats 3] [--no-transport] [--load-runs 10
--busy 2 --load-trials 3 --nice -10 --nice-lab -19]``.
"""

from __future__ import annotations

import argparse
import csv
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from _machine import describe

from spfinger.sim.bridge import BridgedDrives

LATENCY = ["--latency-ms", "2", "--jitter-ms", "3"]
CASES = [
    ("clean bridge", []),
    ("1 % SYNC/RPDO/TPDO loss, 2 + U(0,3) ms", ["--loss", "sync=0.01,rpdo=0.01,tpdo=0.01",
                                                *LATENCY]),
    ("10 % loss (all cyclic classes), 2 + U(0,3) ms", ["--loss", "all=0.1", *LATENCY]),
    ("2 + U(0,8) ms latency", ["--latency-ms", "2", "--jitter-ms", "8"]),
    ("1500 frames/s babbler", ["--babble-hz", "1500"]),
    ("30 % loss (all cyclic classes)", ["--loss", "all=0.3"]),
]
CUT_AFTER_S = 4.0


def _port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return s.getsockname()[1]


def _sides(k: int) -> tuple[tuple[str, int], tuple[str, int]]:
    return (f"239.71.{k % 250 + 1}.1", _port()), (f"239.71.{k % 250 + 1}.2", _port())


def _tracking(log: Path) -> float:
    """Largest |model tip − reference| of the task phase, mm."""
    with log.open() as fh:
        rows = [r for r in csv.DictReader(fh) if float(r["phase"]) == 1.0]
    m = np.array([[float(r[f"{a}_model"]) for a in "xyz"] for r in rows])
    ref = np.array([[float(r[f"{a}_ref"]) for a in "xyz"] for r in rows])
    return float(np.max(np.linalg.norm(m - ref, axis=1)))


def run_case(k: int, bridge_args: list[str], drives_yaml: str | None = None, *,
             trials: int = 1, nice: int | None = None, nice_lab: int | None = None
             ) -> tuple[str, float | None]:
    host, drives = _sides(k)
    niced = [] if nice is None else ["--nice", str(nice)]
    lab_niced = [] if nice_lab is None else ["--nice", str(nice_lab)]
    with tempfile.TemporaryDirectory() as tmp, BridgedDrives(
            host, drives, [*bridge_args, *lab_niced], sim_args=lab_niced) as lab:
        extra = ["--drives", drives_yaml] if drives_yaml else []
        run = subprocess.run(
            [sys.executable, "-m", "spfinger.cli", "run-path", "--path", "square", "--trials",
             str(trials), "--backend", "can", *lab.host_args, "--out", f"{tmp}/run",
             "--no-plots", *extra, *niced], capture_output=True, text=True, timeout=600)
        if run.returncode == 0:
            return "completed", _tracking(Path(tmp) / "run" / "trial1_log.csv")
        line = run.stderr.strip().splitlines()[-1].removeprefix("spfinger run-path: error: ")
        return f"stopped: {line}", None


class _FirstSync:
    """On the drives' side: when the first SYNC passed (wall clock), read from the bus
    without a word on it (no SDO: the controller's own transfers would cross ours)."""

    def __init__(self, side: tuple[str, int]) -> None:
        import can

        self.bus = can.Bus(interface="udp_multicast", channel=side[0], port=side[1])
        self.t: float | None = None
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._listen, daemon=True)
        self.thread.start()

    def _listen(self) -> None:
        while not self.stop.is_set() and self.t is None:
            msg = self.bus.recv(0.05)
            if msg is not None and msg.arbitration_id == 0x80:
                self.t = time.time()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.bus.shutdown()


def _moved_on(world_file: Path, t0: float) -> list[float]:
    """Per motor: how long after ``t0`` (wall clock) it settled where it stopped, from the
    drives' own world file (the true joint-side positions every physics step)."""
    from spfinger.sim.lab import read_world

    w = read_world(world_file)
    keep = w.t >= t0 - 0.05
    t, m = w.t[keep], w.motors[keep]
    # settled: within the simulated joint play's noise (redrawn every step, σ 0.35 mrad,
    # 4 µm) of where it ends, 1.5 mrad / 15 µm
    out = []
    for j, eps in enumerate((1.5e-3, 0.015, 0.015)):
        final = float(np.median(m[t >= t[-1] - 0.1, j]))
        away = np.flatnonzero(np.abs(m[:, j] - final) > eps)
        out.append(max(0.0, float(t[away[-1]] - t0)) if away.size else 0.0)
    return out


def stop_case(k: int, kind: str) -> str:
    """Node 2's cable pulled (``sim-drives --unplug``: it sends and hears nothing from
    ``CUT_AFTER_S`` after the first SYNC, and stops by its own heartbeat watch), an NMT
    reset of node 2 sent by a third node at that time, or node 2 in fault then
    (``sim-drives --fault``): the outcome and how long each motor moved on, from the
    drives' own positions."""
    host, drives = _sides(k)
    with tempfile.TemporaryDirectory() as tmp:
        world = Path(tmp) / "world.csv"
        event = {"cut": ["--unplug", f"2@{CUT_AFTER_S}"],
                 "fault": ["--fault", f"2@{CUT_AFTER_S}"]}.get(kind, [])
        sim = ["--world", str(world), *event]
        with BridgedDrives(host, drives, [], sim) as lab:
            first = _FirstSync(drives)
            proc = subprocess.Popen(
                [sys.executable, "-m", "spfinger.cli", "run-path", "--path", "square",
                 "--trials", "1", "--backend", "can", *lab.host_args, "--out", f"{tmp}/run",
                 "--no-plots"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            try:
                while first.t is None and proc.poll() is None:
                    time.sleep(0.01)
                t0 = (first.t or time.time()) + CUT_AFTER_S
                time.sleep(max(0.0, t0 - time.time()))
                if kind == "reset":
                    import can

                    t0 = time.time()
                    first.bus.send(can.Message(arbitration_id=0, data=[0x81, 2],
                                               is_extended_id=False))
                _, err = proc.communicate(timeout=120)
                time.sleep(0.5)
            finally:
                if proc.poll() is None:
                    proc.kill()
                first.close()
        moved = _moved_on(world, t0)
    line = err.strip().splitlines()[-1].removeprefix("spfinger run-path: error: ")
    return (f"{line[:90]}… | each motor moved on after the fault: "
            + ", ".join(f"m{j + 1} {1e3 * t:.0f} ms" for j, t in enumerate(moved)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="runs per loss/latency case")
    ap.add_argument("--load-runs", type=int, default=0,
                    help="clean runs with --busy busy processes beside them (false stops)")
    ap.add_argument("--busy", type=int, default=2)
    ap.add_argument("--load-trials", type=int, default=1,
                    help="trials of the square per clean run beside the busy processes "
                         "(13 s each)")
    ap.add_argument("--nice", type=int, default=None,
                    help="the clean runs' controller at this niceness (the busy processes "
                         "stay at the default)")
    ap.add_argument("--nice-lab", type=int, default=None,
                    help="the clean runs' simulated drives and bridge at this niceness "
                         "(what stands in for hardware, which no busy process delays)")
    ap.add_argument("--drives", metavar="DRIVES.yaml",
                    help="drive configuration of every run (e.g. silent_periods: 10, the "
                         "simulated lab's; default the shipped defaults)")
    ap.add_argument("--no-stop-cases", action="store_true",
                    help="skip the pulled cable and the reset")
    ap.add_argument("--no-transport", action="store_true",
                    help="skip the loss/latency table (the stop cases and --load-runs only)")
    args = ap.parse_args()
    print(describe("start"))
    if args.drives:
        print(f"drive configuration: {args.drives}: " + " ".join(
            Path(args.drives).read_text().split()))
    k = 0
    clean = None
    print(f"\n{'case':<48} {'outcome':<12} {'tracking max':>13} {'× clean':>8}")
    for name, bridge_args in [] if args.no_transport else CASES:
        outcomes, errs = [], []
        for _ in range(args.repeats if "30 %" not in name else 1):
            k += 1
            outcome, err = run_case(k, bridge_args, args.drives)
            outcomes.append(outcome)
            if err is not None:
                errs.append(err)
        med = statistics.median(errs) if errs else None
        if name == "clean bridge":
            clean = med
        done = sum(o == "completed" for o in outcomes)
        ratio = f"{med / clean:.2f}" if med is not None and clean else "—"
        print(f"{name:<48} {done}/{len(outcomes)} done   "
              f"{'—' if med is None else f'{med:.3f} mm':>13} {ratio:>8}")
        for o in sorted(set(outcomes) - {"completed"}):
            print(f"    {o}")
    for kind, name in () if args.no_stop_cases else (
            ("cut", "node 2's cable pulled mid-run"),
            ("reset", "node 2 reset (NMT) by a third node mid-run"),
            ("fault", "node 2 in fault mid-run (following error, EMCY 0x8611)")):
        k += 1
        print(f"{name}: {stop_case(k, kind)}")
    if args.load_runs:
        busy = [subprocess.Popen([sys.executable, "-c", "while 1: pass"])
                for _ in range(args.busy)]
        try:
            time.sleep(1.0)
            print(f"\nclean runs of {args.load_trials} trial(s) beside {args.busy} busy "
                  f"processes ({os.getloadavg()[0]:.1f} load), niceness "
                  f"{0 if args.nice is None else args.nice} (drives and bridge "
                  f"{0 if args.nice_lab is None else args.nice_lab}):", flush=True)
            stops = []
            for i in range(args.load_runs):
                k += 1
                t0 = time.monotonic()
                outcome, _err = run_case(k, [], args.drives, trials=args.load_trials,
                                         nice=args.nice, nice_lab=args.nice_lab)
                print(f"  run {i + 1}: {time.monotonic() - t0:.0f} s, {outcome}", flush=True)
                if outcome != "completed":
                    stops.append(outcome)
            print(f"  {args.load_runs - len(stops)}/{args.load_runs} completed; false stops: "
                  f"{len(stops)}")
            for o in stops:
                print(f"    {o}")
        finally:
            for p in busy:
                p.kill()
    print(describe("end"))


if __name__ == "__main__":
    main()

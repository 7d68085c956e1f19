"""CAN cycle: sustained rate, jitter and missed cycles with three simulated drives.

The driver paces SYNC to wall-clock periods (``realtime=True``) on the in-process virtual
bus, with the three simulated MC3001 drives answering each SYNC: at the paper's 100 Hz and
at the fastest period the 70 % bus-load budget allows at 1 Mbit/s. Printed: achieved rate,
period jitter (p50/p99 of |period − nominal|), missed TPDO cycles, and the bus load the
budget computes for that period (worst-case bit stuffing); "late" intervals are over 1.5
periods, "overruns" cycles that started a whole period late (the driver then restarts
its schedule instead of bursting). Medians of 3 runs of 5 s.

Then an in-process study (one trial of each paper path, with the nominal parameters and
with a perfect calibration, the truth itself, as the repeatability command has them), for
each planner the repeatability command runs (path following, the paper's), on
the bare simulator, on the CAN driver over the synchronous bus and over python-can's
threaded virtual bus: wall time (the bare simulator and the synchronous bus alternating
study by study, median of 7 rounds, and the median and range of each round's ratio over
the same studies; the virtual bus in 3 rounds of its own), and the largest difference of
the paper's metrics of the true fingertip (trajectory, path, start-end) against the bare
simulator.
Run: ``python benchmarks/bench_can.py [--studies-only]``.
"""

from __future__ import annotations

import itertools
import statistics
import sys
import time

import numpy as np
from _machine import describe

from spfinger.drivers.bus import open_bus
from spfinger.drivers.finger import CANFinger
from spfinger.drivers.od import BusBudget
from spfinger.sim.can_drives import SimulatedBusDrives
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.truth import default_truth

_ch = itertools.count()


def run(period: float, bitrate: int, seconds: float = 5.0) -> dict[str, float]:
    truth = default_truth()
    ch = f"bench-{next(_ch)}"
    a, b = open_bus("virtual", ch), open_bus("virtual", ch)
    sim = SimulatedBusDrives(a, SimulatedFinger(truth, period=period))
    cf = CANFinger(b, truth.limits, truth.speed_limits, period=period, bitrate=bitrate,
                   realtime=True, response_timeout=max(period, 0.002))
    try:
        cf.start()
        n = int(seconds / period)
        cf.cycle_times.clear()
        cf.overruns.clear()
        missed0 = cf.missed_total
        for k in range(n):
            cf.command_velocities([0.02 * np.sin(k * period), 0.5, -0.5])
            cf.sync()
        t = np.asarray(cf.cycle_times)
        d = np.diff(t)
        jit = np.abs(d - period)
        return {"rate": (len(t) - 1) / (t[-1] - t[0]),
                "p50": float(np.percentile(jit, 50)), "p99": float(np.percentile(jit, 99)),
                "missed": cf.missed_total - missed0, "cycles": n,
                "late": int(np.sum(d > 1.5 * period)), "overruns": len(cf.overruns),
                "load": BusBudget(bitrate).load(period)}
    finally:
        cf.close()
        sim.close()
        a.shutdown()
        b.shutdown()


def main() -> None:
    fastest = BusBudget(1_000_000).min_period()
    cases = [("100 Hz at 250 kbit/s (the paper)", 0.01, 250_000),
             ("100 Hz at 1 Mbit/s", 0.01, 1_000_000),
             (f"fastest budget period {fastest * 1e3:.2f} ms at 1 Mbit/s", fastest, 1_000_000)]
    print(f"{'case':44s} {'rate Hz':>9} {'jitter p50':>11} {'p99':>8} {'missed':>7} "
          f"{'late':>5} {'overruns':>9} {'bus load':>9}")
    for name, period, br in cases:
        runs = [run(period, br) for _ in range(3)]
        med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        print(f"{name:44s} {med['rate']:9.1f} {med['p50'] * 1e6:9.0f}µs "
              f"{med['p99'] * 1e6:6.0f}µs {med['missed']:7.0f} {med['late']:5.0f} "
              f"{med['overruns']:9.0f} {100 * med['load']:8.1f}%")


def studies(rounds: int = 7) -> None:
    from spfinger.kinematics import nominal_params
    from spfinger.studies import PATH_NAMES, PLANE_NAMES, Backend, run_path_study

    truth = default_truth()
    bare, sync = Backend("sim"), Backend("can", interface="synchronous")
    virtual = Backend("can", interface="virtual")
    # the controller's parameters as the repeatability command has them: the nominal
    # file (off the simulated finger) and a perfect calibration (the truth itself)
    controllers = (nominal_params(), truth)

    def one(backend: Backend, planner: str, plane: str, path: str) -> tuple[float, list]:
        t = time.perf_counter()
        errs = []
        for params in controllers:
            st = run_path_study(params, path, plane, trials=1, backend=backend, truth=truth,
                                planner=planner)
            errs += [st.scores[0]["true"][key] or 0.0 for key in (
                "traj_max_mm", "path_max_mm", "start_end_mm")]
        return time.perf_counter() - t, errs

    def timed_round(order: list[tuple[str, Backend]], planner: str,
                    times: dict[str, list[float]], errors: dict[str, list[float]] | None
                    ) -> None:
        """One round of the six paths, the backends of ``order`` study by study: each
        backend's sum to ``times``, its metrics to ``errors`` (when given)."""
        total = dict.fromkeys((name for name, _ in order), 0.0)
        for plane in PLANE_NAMES:
            for path in PATH_NAMES:
                for name, backend in order:
                    dt, errs = one(backend, planner, plane, path)
                    total[name] += dt
                    if errors is not None:
                        errors[name] += errs
        for name, dt in total.items():
            times[name].append(dt)

    # the repeatability command runs both planners; each is timed on its own. The bare
    # simulator and the synchronous bus alternate study by study (each well under a
    # second), in the order A B, then B A, so that the slow drifts of a shared machine
    # fall on both alike; a round's ratio pairs their sums over the same six paths.
    # python-can's virtual bus is timed in rounds of its own afterwards: its threads
    # wind down after a study (bare studies interleaved with it took 1.4× as long as without,
    # in one comparison)
    summary = {}
    for planner in ("follow", "paper"):
        times: dict[str, list[float]] = {"bare": [], "sync": [], "virtual": []}
        errors: dict[str, list[float]] = {"bare": [], "sync": [], "virtual": []}
        for rnd in range(rounds):
            timed_round([("bare", bare), ("sync", sync)][:: 1 if rnd % 2 == 0 else -1],
                        planner, times, errors if rnd == 0 else None)
        for rnd in range(3):
            timed_round([("virtual", virtual)], planner, times, errors if rnd == 0 else None)
        base = statistics.median(times["bare"])
        ratios = sorted(t / b for t, b in zip(times["sync"], times["bare"], strict=True))
        summary[planner] = (base, statistics.median(times["sync"]))
        print(f"in-process study, {planner} planner, six paper paths × 1 trial, the nominal "
              "and the true parameters")
        for name, label in (("bare", "bare simulator"), ("sync", "CAN, synchronous bus"),
                            ("virtual", "CAN, virtual bus")):
            diff = max(abs(a - b) for a, b in zip(errors[name], errors["bare"], strict=True))
            med = statistics.median(times[name])
            if name == "sync":
                spread = (f"paired ratio median {statistics.median(ratios):.2f}x "
                          f"(range {ratios[0]:.2f}–{ratios[-1]:.2f}, {rounds} rounds)")
            elif name == "virtual":
                spread = f"{med / base:.2f}x the bare median (3 rounds of its own)"
            else:
                spread = f"median of {rounds} rounds"
            print(f"  {label:22s} {med:6.2f} s  {spread:52s} max |Δ metric| vs bare "
                  f"{diff:.4f} mm")
    both = [sum(v[i] for v in summary.values()) for i in (0, 1)]
    print(f"both planners, as the repeatability command runs them: {both[0]:.2f} s bare, "
          f"{both[1]:.2f} s on the synchronous bus: {both[1] / both[0]:.2f}x (target ≤ 1.5x; "
          "metrics within 0.01 mm)")


if __name__ == "__main__":
    print(describe("start"), flush=True)
    if "--studies-only" not in sys.argv:
        main()
    studies()
    print(describe("end"))

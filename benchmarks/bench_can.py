"""CAN cycle: sustained rate, jitter and missed cycles with three simulated drives.

The driver paces SYNC to wall-clock periods (``realtime=True``) on the in-process virtual
bus, with the three simulated MC3001 drives answering each SYNC: at the paper's 100 Hz and
at the fastest period the 70 % bus-load budget allows at 1 Mbit/s. Printed: achieved rate,
period jitter (p50/p99 of |period − nominal|), missed TPDO cycles, and the bus load the
budget computes for that period (worst-case bit stuffing); "late" intervals are over 1.5
periods, "overruns" cycles that started a whole period late (the driver then restarts
its schedule instead of bursting). Medians of 3 runs of 5 s.

Then an in-process study (one trial of each paper path, the calibrated controller = the
truth), for each planner the repeatability command runs (path following, the paper's), on
the bare simulator, on the CAN driver over the synchronous bus and over python-can's
threaded virtual bus: wall time (median of 5 interleaved rounds) and the largest
difference of the paper's metrics of the true fingertip (trajectory, path, start-end)
against the bare simulator.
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


def studies() -> None:
    from spfinger.studies import PATH_NAMES, PLANE_NAMES, Backend, run_path_study

    truth = default_truth()
    backends = {"bare simulator": Backend("sim"),
                "CAN, synchronous bus": Backend("can", interface="synchronous"),
                "CAN, virtual bus": Backend("can", interface="virtual")}
    # the repeatability command runs both planners; each is timed on its own
    for planner in ("follow", "paper"):
        times: dict[str, list[float]] = {k: [] for k in backends}
        errors: dict[str, list[float]] = {k: [] for k in backends}
        for rnd in range(5):
            for name, backend in backends.items():
                t = time.perf_counter()
                errs = []
                for plane in PLANE_NAMES:
                    for path in PATH_NAMES:
                        st = run_path_study(truth, path, plane, trials=1, backend=backend,
                                            truth=truth, planner=planner)
                        for key in ("traj_max_mm", "path_max_mm", "start_end_mm"):
                            errs.append(st.scores[0]["true"][key] or 0.0)
                times[name].append(time.perf_counter() - t)
                if rnd == 0:
                    errors[name] = errs
        base = statistics.median(times["bare simulator"])
        print(f"in-process study, {planner} planner, six paper paths × 1 trial (median of 5 "
              "rounds)")
        for name, ts in times.items():
            diff = max(abs(a - b) for a, b in zip(errors[name], errors["bare simulator"],
                                                  strict=True))
            print(f"  {name:24s} {statistics.median(ts):7.2f} s   "
                  f"{statistics.median(ts) / base:5.2f}x   max |Δ metric| vs bare {diff:.4f} mm"
                  "   (target ≤ 1.5x, ≤ 0.01 mm)")


if __name__ == "__main__":
    print(describe("start"), flush=True)
    if "--studies-only" not in sys.argv:
        main()
    studies()
    print(describe("end"))

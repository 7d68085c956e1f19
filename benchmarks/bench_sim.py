"""Simulator speed: simulated seconds per wall second at a 100 Hz control period.

A planner-like loop (read encoders, command velocities, sync) runs for 20 simulated
seconds with every drive effect on and with all off; the ratio against real time (1.0)
is what a planner run on the simulated finger can afford. Medians of 5 runs.
Run: ``python benchmarks/bench_sim.py``.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from _machine import describe

from spfinger.sim.drive import DriveEffects
from spfinger.sim.finger import SimulatedFinger


def run(effects: DriveEffects, seconds: float = 20.0) -> float:
    f = SimulatedFinger(effects=effects, period=0.01)
    f.move_to([0.0, -6.0, -4.0])
    n = int(seconds / f.period)
    t0 = time.perf_counter()
    for k in range(n):
        m = f.read_encoders()
        s = np.sin(0.5 * k * f.period)
        f.command_velocities([0.05 * s - 0.1 * m[0], 1.0 * s, 0.6 * s])
        f.sync()
    return seconds / (time.perf_counter() - t0)


def main() -> None:
    for name, eff in (("all effects on", DriveEffects()), ("ideal drives", DriveEffects.ideal())):
        rates = [run(eff) for _ in range(5)]
        print(f"{name:16s} {statistics.median(rates):8.1f} simulated s per wall s at 100 Hz "
              f"(real time = 1.0; 1 ms physics substeps)")


if __name__ == "__main__":
    print(describe("start"), flush=True)
    main()
    print(describe("end"))

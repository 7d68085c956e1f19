"""A hand calibrated from one take, measured against each finger calibrated alone.

For ``--truths`` hidden hands (``spfinger.sim.hand``: every finger of the example hand
drawn from the printed finger's tolerances, every mount moved ~0.5 mm / 0.5°, the tracker
anywhere) and one take of ``--poses`` poses per finger (marker σ 0.1 mm per axis):

- the hand fit (``calib.hand_fit.fit_hand``: all fingers, mounts and the registration
  at once) against each finger fitted alone with its own registration, and, for the paper
  fingers, against ``spfinger calibrate``'s pipeline on the same points: held-out RMS over
  300 noise-free poses per finger, ratios per finger (median and worst);
- each mount against its truth in units of the fit's posterior σ (|z| per component);
- the fit's wall time (median) and, as the baseline in the same run, one finger alone.

With ``--run`` instead: the coordinated run of the example hand (16 drives, 1 Mbit/s,
10 ms) paced at 100 Hz, ``--runs`` times with ``--load`` busy processes beside it, first
with the simulated drives in the host's process (synchronous bus), then in a process of
their own (``spfinger sim-drives --hand`` over udp_multicast, as a lab runs it): overruns,
rate, jitter, the host process's CPU per cycle, and the bus load measured from the frames a
listening node heard against the budget.

    python benchmarks/bench_hand.py [--truths 5] [--poses 60]
    python benchmarks/bench_hand.py --run [--runs 3] [--load 2] [--nice -10]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from _machine import describe

ROOT = Path(__file__).resolve().parents[1]


def _rms(e):
    return float(np.sqrt(np.mean(np.sum(e * e, 1))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--truths", type=int, default=5)
    ap.add_argument("--poses", type=int, default=60)
    ap.add_argument("--run", action="store_true", help="the paced run instead")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--load", type=int, default=2, help="busy processes beside the run")
    ap.add_argument("--nice", type=int, default=None,
                    help="with --run: the host's and the drives' process at this niceness "
                         "(the busy processes stay at the default)")
    args = ap.parse_args()
    print(describe("start"), flush=True)
    if args.run:
        return run_rows(args.runs, args.load, args.nice)

    from spfinger.calib.datasets import Dataset
    from spfinger.calib.hand_fit import FingerSet, fit_hand
    from spfinger.calib.measurement import so3_log
    from spfinger.calib.pipeline import CalibrationOptions, calibrate
    from spfinger.hand import load_hand, sim_fingers
    from spfinger.sim.hand import draw_hand_truth, simulate_take

    hand = load_hand(ROOT / "datasets" / "hand" / "hand.yaml")
    fingers = sim_fingers(hand)
    vs_alone, vs_pipeline, z, t_hand, t_alone, held_mm = [], [], [], [], [], []
    for seed in range(1, args.truths + 1):
        truth = draw_hand_truth(fingers, seed=100 + seed)
        take = simulate_take(truth, args.poses, sigma_mm=0.1, seed=seed)
        held = simulate_take(truth, 300, sigma_mm=0.0, seed=seed + 1000)
        sets = [FingerSet(f.name, f.mechanism, f.nominal, f.R, f.t, *take[f.name])
                for f in fingers]
        t0 = time.perf_counter()
        fit = fit_hand(sets)
        t_hand.append(time.perf_counter() - t0)
        for s in sets:
            M, P = held[s.name]
            together = _rms(fit.predict(s.name, M) - P)
            held_mm.append(together)
            t0 = time.perf_counter()
            alone = fit_hand([s], mount_tolerance=None)
            t_alone.append(time.perf_counter() - t0)
            vs_alone.append(together / _rms(alone.predict(s.name, M) - P))
            if len(s.mechanism.motors) == 3:
                res = calibrate([Dataset("3d", s.motors, s.points, None, {}, "take", {}, "")],
                                s.nominal, CalibrationOptions(folds=0))
                b = res.problem.blocks[0]
                tips = res.problem.model_at(res.fit.z).tip_from_motors(M)
                vs_pipeline.append(together / _rms(b.model.predict(tips, res.fit.z[b.cols]) - P))
            f = fit.finger(s.name)
            R, t = truth.mounts[s.name]
            z.extend(np.abs((f.t - t) / f.mount_sigma[:3]))
            z.extend(np.abs(so3_log(R.T @ f.R) / f.mount_sigma[3:]))
        print(f"  hand {seed}: held-out " + ", ".join(
            f"{s.name} {h:.3f}" for s, h in zip(sets, held_mm[-len(sets):], strict=True))
            + f" mm; fit {t_hand[-1]:.2f} s", flush=True)
    print(f"{args.truths} hidden hands × {len(fingers)} fingers, {args.poses} poses each, "
          "σ 0.1 mm; held-out RMS over 300 poses per finger")
    print(f"  held-out RMS: median {statistics.median(held_mm):.3f} mm, worst "
          f"{max(held_mm):.3f} mm")
    print(f"  hand / alone: median {statistics.median(vs_alone):.3f}, worst "
          f"{max(vs_alone):.3f} ({sum(r <= 1.1 for r in vs_alone)}/{len(vs_alone)} ≤ 1.1×)")
    print(f"  hand / calibrate pipeline (paper fingers): median "
          f"{statistics.median(vs_pipeline):.3f}, worst {max(vs_pipeline):.3f}")
    print(f"  mounts vs truth, |z| per component: median {statistics.median(z):.2f}, "
          f"worst {max(z):.2f}, {sum(v <= 2 for v in z)}/{len(z)} within 2σ")
    print(f"  time: hand fit median {statistics.median(t_hand):.2f} s; one finger alone "
          f"{statistics.median(t_alone):.2f} s (ratio "
          f"{statistics.median(t_hand) / statistics.median(t_alone):.1f}× for "
          f"{len(fingers)} fingers)")
    print(describe("end"), flush=True)


def run_rows(runs: int, load: int, nice: int | None = None) -> None:
    import socket
    import subprocess

    from spfinger.hand import load_hand, sim_fingers
    from spfinger.hand_run import run_hand_on_bus, run_simulated_hand
    from spfinger.sim.hand import draw_hand_truth

    hand_file = ROOT / "datasets" / "hand" / "hand.yaml"
    hand = load_hand(hand_file)

    def line(label, run):
        t = run.timing
        worst = (f"; worst finger tracking {max(f['max_mm'] for f in run.fingers.values()):.2f}"
                 " mm" if run.fingers else "")
        print(f"  {label}: {t['cycles']} cycles at {t['rate_hz']:.2f} Hz, jitter p50 "
              f"{1e3 * t['jitter_p50_s']:.2f} ms / p99 {1e3 * t['jitter_p99_s']:.2f} ms, "
              f"{t['overruns']} overruns; CPU {1e3 * run.cpu_s_per_cycle:.2f} ms per cycle; "
              f"bus {100 * run.bus_load:.1f} % measured vs {100 * run.budget_load:.1f} % "
              f"budgeted{worst}", flush=True)

    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
            for _ in range(load)]
    drives = None
    nice_args: list[str] = []
    try:
        if nice is not None:
            from spfinger.drivers.priority import raise_priority

            now, note = raise_priority(nice)
            print(f"host and drives at niceness {now} {note}".rstrip(), flush=True)
            nice_args = ["--nice", str(nice)]
        time.sleep(3.0)
        print(describe(f"with {load} busy processes"), flush=True)
        print("drives in the host's process (synchronous bus; their work counts as the "
              "host's):")
        for k in range(runs):
            truth = draw_hand_truth(sim_fingers(hand), 100 + k)
            line(f"run {k + 1}", run_simulated_hand(hand, truth, realtime=True, seed=k))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("", 0))
            port = s.getsockname()[1]
        group = f"239.{port % 250 + 1}.{os.getpid() % 250 + 1}.7"
        drives = subprocess.Popen([sys.executable, "-m", "spfinger", "sim-drives", "--hand",
                                   str(hand_file), "--channel", group, "--bus-kwargs",
                                   f"port={port}", "--seconds", "600", *nice_args],
                                  stdout=subprocess.PIPE, text=True)
        assert drives.stdout is not None and drives.stdout.readline().strip() == "ready"
        print("drives in a process of their own (sim-drives --hand, udp_multicast; no "
              "per-period drive heartbeats):")
        for k in range(runs):
            line(f"run {k + 1}", run_hand_on_bus(hand, "udp_multicast", group,
                                                 {"port": port}, heartbeat_timeout_s=0.5))
    finally:
        if drives is not None:
            drives.terminate()
            drives.wait(30)
        for p in busy:
            p.kill()
    print(describe("end"), flush=True)


if __name__ == "__main__":
    sys.exit(main())

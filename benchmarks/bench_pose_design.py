"""Does pose design pay off on the paper's paths? Random vs D-optimal vs path-variance poses.

For each of three simulated truths the calibration never reads, 20 or 60 poses of each
design are measured by the 3-D device (σ 0.1 mm; ideal drives, or every drive effect on;
each pose approached from below and from above as the shipped set is), the finger is
calibrated, and the calibrated controller's *static* error on the paper's six paths is
measured: the motors its IK gives for 40 points along each path, the true fingertip there,
its in-plane displacement from the path's start against the path's (what the start-aligned
metrics see; no dynamics). The designs use only the nominal finger. Printed: per design,
the median over truths of the worst path's max error and of the RMS over all points (mm),
and the ratio to random poses. Run: ``python benchmarks/bench_pose_design.py``.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from _machine import describe

from spfinger.calib.datasets import Dataset
from spfinger.calib.design import DOptimal, PathVariance, design_poses
from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.kinematics import FingerModel, nominal_params
from spfinger.planners.paths import PLANES, paper_path
from spfinger.sim.collect import collect_static, random_poses
from spfinger.sim.drive import DriveEffects
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.measure import PointDevice
from spfinger.sim.truth import DEFAULT_TRUTH_SEED, draw_truth
from spfinger.studies import paper_task_paths


def measure(truth, poses, seed, effects):
    rng = np.random.default_rng(seed)
    f = SimulatedFinger(truth, effects=effects, seed=seed)
    s = collect_static(f, poses, approach="both")
    dev = PointDevice.of(truth, 0.1)
    return Dataset("3d", s.readings, dev.measure(s.tips, rng), np.full(len(s.readings), 0.1),
                   {}, "bench", {"pose": s.pose, "approach": s.approach}, "")


def path_errors(cal, truth):
    """(worst path max, RMS over all points) of the static in-plane displacement error."""
    model, true = FingerModel(cal), FingerModel(truth)
    worst, sq = 0.0, []
    for plane in ("flexion", "abduction"):
        eu, ev, _ = PLANES[plane]
        A = np.stack([eu, ev])
        for name in ("square", "circle", "step"):
            path = paper_path(name, plane)
            want = path.point_at(np.linspace(0.0, path.length, 40))
            got = true.tip_from_motors(model.motors_from_tip(want))
            e = np.linalg.norm(((got - got[0]) - (want - want[0])) @ A.T, axis=1)
            worst = max(worst, float(e.max()))
            sq.append(e**2)
    return worst, float(np.sqrt(np.mean(np.concatenate(sq))))


def main() -> None:
    nominal = nominal_params()
    truths = [draw_truth(seed=s) for s in (DEFAULT_TRUTH_SEED, 51, 52)]
    task = paper_task_paths(nominal, ["flexion", "abduction"])
    print(f"static error on the paper's six paths after calibration, mm (median of "
          f"{len(truths)} truths; both approach sides)")
    print(f"{'poses':>5} {'drives':12s} {'design':15s} {'worst max':>10} {'RMS':>8} "
          f"{'max/random':>11} {'RMS/random':>11}")
    for n in (20, 60):
        t0 = time.perf_counter()
        designs = {
            "random": random_poses(nominal.limits, n, np.random.default_rng(1)),
            "D-optimal": design_poses(nominal, n, criterion=DOptimal()).motors,
            "path variance": design_poses(nominal, n, criterion=PathVariance(
                FingerModel(nominal), task)).motors,
        }
        t_design = time.perf_counter() - t0
        for eff_name, eff in (("ideal", DriveEffects.ideal()), ("all effects", DriveEffects())):
            res: dict[str, list[tuple[float, float]]] = {k: [] for k in designs}
            for i, truth in enumerate(truths):
                for name, poses in designs.items():
                    ds = measure(truth, poses, 10 + i, eff)
                    cal = calibrate([ds], nominal, CalibrationOptions(folds=0)).params
                    res[name].append(path_errors(cal, truth))
            base = res["random"]
            for name, rows in res.items():
                wm = statistics.median(r[0] for r in rows)
                rm = statistics.median(r[1] for r in rows)
                q0 = statistics.median(r[0] / b[0] for r, b in zip(rows, base, strict=True))
                q1 = statistics.median(r[1] / b[1] for r, b in zip(rows, base, strict=True))
                print(f"{n:5d} {eff_name:12s} {name:15s} {wm:10.3f} {rm:8.3f} {q0:11.2f} "
                      f"{q1:11.2f}")
        print(f"      (designs for {n} poses in {t_design:.1f} s)")


if __name__ == "__main__":
    print(describe("start"), flush=True)
    main()
    print(describe("end"))

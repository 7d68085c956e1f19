"""Planners: control-step cost, joint planners, and tracking on the simulated finger.

1. one control step (compiled FK + J, speed-scaled solve, guard, scaling), µs, against the
   same step on the numpy model;
2. joint planner: the direct minimum duration against the paper's δ-search — wall time
   ratio and how much shorter the motion is (200 random moves);
3. the six paper paths on the simulated finger with perfect calibration (the controller
   knows the true geometry; every drive imperfection on): max trajectory and path errors
   of the true tip in the path's plane (30 fps, until the path is complete) for the paper's
   planner and for path following, and what the abduction Kalman filter changes.
Run: ``python benchmarks/bench_planners.py``.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from _machine import describe

from spfinger.calib.drives import identify_drives
from spfinger.kinematics import FingerModel
from spfinger.planners.control import Kinematics, motor_velocities
from spfinger.planners.joint import plan_min_duration, plan_paper
from spfinger.planners.metrics import score_track
from spfinger.planners.paths import PLANES, paper_path, paper_speed
from spfinger.planners.task import DriveModel, run_path
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.truth import default_truth


def step_cost(kin: Kinematics, m: np.ndarray, lim, vmax, reps=3000) -> float:
    xdot = np.array([0.0, 5.0, 5.0])
    times = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(reps):
            _, J = kin.tip_and_jacobian(m)
            motor_velocities(J, xdot, m, lim, vmax, damping=2.0, sigma_threshold=5.0)
        times.append((time.perf_counter() - t) / reps)
    return statistics.median(times)


def main() -> None:
    truth = default_truth()
    model = FingerModel(truth)
    lim, vmax = truth.limits, truth.speed_limits
    m = np.array([0.05, -9.0, -6.0])
    fast, slow = Kinematics(model), Kinematics(model, compiled=False)
    c_fast = step_cost(fast, m, lim, vmax)
    c_slow = step_cost(slow, m, lim, vmax, reps=300)
    print("1. control step (FK + J + solve + scaling)")
    print(f"   compiled FK+J      {c_fast * 1e6:7.1f} µs")
    print(f"   numpy FK+J         {c_slow * 1e6:7.1f} µs   ratio {c_slow / c_fast:5.1f}x")

    rng = np.random.default_rng(0)
    tp, tc, saved = [], [], []
    for _ in range(200):
        a = lim[:, 0] + rng.random(3) * (lim[:, 1] - lim[:, 0])
        b = lim[:, 0] + rng.random(3) * (lim[:, 1] - lim[:, 0])
        q = model.joints_from_motors(b)
        t = time.perf_counter()
        p = plan_paper(model, a, q)
        tp.append(time.perf_counter() - t)
        t = time.perf_counter()
        c = plan_min_duration(model, a, q)
        tc.append(time.perf_counter() - t)
        saved.append(p.duration - c.duration)
    print("2. joint planner, 200 random moves (medians)")
    print(f"   paper δ-search     {statistics.median(tp) * 1e3:7.2f} ms")
    print(f"   direct minimum     {statistics.median(tc) * 1e3:7.2f} ms   ratio "
          f"{statistics.median(tc) / statistics.median(tp):5.2f}x the search's time; motion "
          f"shorter by {statistics.median(saved):.3f} s median, {max(saved):.3f} s max")

    ident = identify_drives(SimulatedFinger(truth), truth.limits, truth.speed_limits)
    dm = DriveModel(np.array([a.tau_s for a in ident.axes]),
                    np.array([a.velocity_gain for a in ident.axes]))
    print("3. six paths, perfect calibration, all drive effects (max error, mm); the drive "
          "model identified on the simulator first")
    print(f"   {'path':20s} {'paper traj':>10} {'path':>6} | {'follow traj':>11} {'path':>6}"
          f" | {'follow+KF traj':>14} | {'follow+drives traj':>18} {'path':>6}")
    for plane in ("flexion", "abduction"):
        for name in ("square", "circle", "step"):
            path = paper_path(name, plane)
            v = paper_speed(plane, name)
            row = []
            eu, ev, c = PLANES[plane]
            for mode, kf, drives in (("paper", False, None), ("follow", False, None),
                                     ("follow", True, None), ("follow", False, dm)):
                f = SimulatedFinger(truth)
                log = run_path(f, fast, path, v, mode=mode, estimator=kf, drives=drives)
                ts = np.arange(log.task_start, log.task_end, 1 / 30)
                rel = f.tips_at(ts) - c       # in the path's plane, as a camera sees it
                tips = c + (rel @ eu)[:, None] * eu + (rel @ ev)[:, None] * ev
                moving = int(np.searchsorted(ts, log.path_done + 1e-9))
                row.append(score_track(path, tips, v, 30.0, moving_frames=moving))
            print(f"   {plane + ' ' + name:20s} {row[0].traj_max:10.3f} {row[0].path_max:6.3f}"
                  f" | {row[1].traj_max:11.3f} {row[1].path_max:6.3f} | "
                  f"{row[2].traj_max:14.3f} | {row[3].traj_max:18.3f} {row[3].path_max:6.3f}")


if __name__ == "__main__":
    print(describe("start"), flush=True)
    main()
    print(describe("end"))

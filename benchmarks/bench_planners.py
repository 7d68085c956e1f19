"""Planners: control-step cost, joint planners, and tracking on the simulated finger.

1. one control step (compiled FK + J, speed-scaled solve, guard, scaling), µs, against the
   same step on the numpy model;
2. joint planner: the direct minimum duration against the paper's δ-search — wall time
   ratio (the search as implemented on the batched model, and on the same one-pose
   primitives as the direct plan) and how much shorter the motion is (200 random moves);
3. the six paper paths on the simulated finger with perfect calibration (the controller
   knows the true geometry; every drive imperfection on): max trajectory and path errors
   of the true tip in the path's plane (30 fps, until the path is complete) for the paper's
   planner and for path following, and what the abduction Kalman filter changes.
Run: ``python benchmarks/bench_planners.py``.
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np
from _machine import describe

from spfinger.calib.drives import identify_drives
from spfinger.kinematics import FingerModel
from spfinger.planners.control import Kinematics, motor_velocities
from spfinger.planners.joint import plan_min_duration, plan_paper, steps_feasible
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


def paper_on_one_pose(model: FingerModel, m_cur: np.ndarray, q_goal: np.ndarray,
                      dt: float = 0.01, delta: float = 0.25):
    """Algorithm 1 on the same one-pose primitives as the direct plan (M2Q in plain floats,
    the path in one numpy pass), so the comparison separates algorithm from primitives."""
    one, vmax = model.one_pose, model.params.speed_limits
    q_cur = one.joints_from_motors(m_cur)
    m_goal = one.motors_from_joints(q_goal)
    t = float(np.max(np.abs(m_goal - m_cur) / vmax))
    while True:
        n = max(1, math.ceil(t / dt - 1e-9))
        M = one.motors_on_joint_line(q_cur, q_goal, n)
        if steps_feasible(M, vmax, dt):
            return M
        t += delta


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
    moves = []
    for _ in range(200):
        a = lim[:, 0] + rng.random(3) * (lim[:, 1] - lim[:, 0])
        b = lim[:, 0] + rng.random(3) * (lim[:, 1] - lim[:, 0])
        moves.append((a, model.joints_from_motors(b)))
    planners = {"paper δ-search (batched model)": plan_paper,
                "paper δ-search (one-pose maps)": paper_on_one_pose,
                "direct minimum": plan_min_duration}
    times: dict[str, list[float]] = {k: [] for k in planners}
    saved = []
    for _ in range(5):              # interleaved rounds: every planner sees the same load
        for name, plan in planners.items():
            t = time.perf_counter()
            for a, q in moves:
                plan(model, a, q)
            times[name].append((time.perf_counter() - t) / len(moves))
    for a, q in moves:
        saved.append(plan_paper(model, a, q).duration - plan_min_duration(model, a, q).duration)
    direct = statistics.median(times["direct minimum"])
    print("2. joint planner, 200 random moves (median of 5 rounds, per move)")
    for name, ts in times.items():
        t = statistics.median(ts)
        print(f"   {name:32s} {t * 1e3:7.3f} ms   {t / direct:5.2f}x the direct plan's time")
    print(f"   the direct plan's motion is shorter by {statistics.median(saved):.3f} s median, "
          f"{max(saved):.3f} s max (target: the search ≥ 3x the direct plan's time)")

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

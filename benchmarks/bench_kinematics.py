"""Kinematics speed: one-pose FK+J latency, batch FK and batch FK+J+∂X/∂p throughput.

Each figure is printed beside the baseline it beats, measured in the same process:
- one-pose FK+J: compiled CasADi C (ctypes) vs the batched numpy model on one pose, and vs
  numpy FK + central-difference J (7 FK calls);
- batch FK: numpy model, poses/s;
- batch FK + J + ∂X/∂p (forward-mode tangents) vs central differences over the 51
  parameters and 3 motors (108 extra batch FK passes);
- a fit's batch (60 poses, FK + J + ∂X/∂p of all 51 parameters at a new geometry each
  call): the compiled batch path (parameters as inputs) vs the numpy model with the 41
  tangents a drawn finger's fit seeds;
- one-pose IK: plain floats vs the batched model on one point vs scipy's fsolve on the
  same loops;
- the finger as data (``kinematics.mechanism``, the shipped description): batch FK, J and
  ∂X/∂p against the model's own, n = 5000 (what the generic path costs; the model stays
  the fast path, so nothing the planners or ``calibrate`` use got slower).
Medians of repeated runs are quoted (these machines are noisy).
``--tilt-deg DEG`` runs the same figures again on the nominal finger with every joint axis
tilted by DEG (a random direction each): what honouring the axes costs.
Run: ``python benchmarks/bench_kinematics.py [--tilt-deg 1]``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
import warnings

import numpy as np
from _machine import describe

from spfinger.kinematics import FingerModel, nominal_params
from spfinger.kinematics.compiled import CompiledFK, CompilerUnavailable, batch_fk
from spfinger.kinematics.params import TILT_INDEX


def median_time(fn, repeat: int = 7, number: int = 1) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - t) / number)
    return statistics.median(times)


def description_rows(model: FingerModel, M: np.ndarray) -> None:
    from spfinger.kinematics.mechanism import load_mechanism

    bound = load_mechanism().build(model.params)
    n = len(M)
    print(f"the finger as data (the shipped description) vs the model, n = {n}")
    for label, ours, theirs in (
            ("FK", lambda: bound.tip_from_motors(M), lambda: model.tip_from_motors(M)),
            ("J = dX/dM", lambda: bound.jacobian_tip_motors(M),
             lambda: model.jacobian_tip_motors(M)),
            ("dX/dp (51)", lambda: bound.jacobian_tip_params(M),
             lambda: model.jacobian_tip_params(M))):
        t_d, t_m = median_time(ours, repeat=5), median_time(theirs, repeat=5)
        print(f"  {label:12s} description {n / t_d / 1e3:8.1f} k poses/s, model "
              f"{n / t_m / 1e3:8.1f} k poses/s   ratio {t_d / t_m:5.1f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tilt-deg", type=float, default=None,
                    help="also run on a finger with every axis tilted by this much (default: "
                         "the drawn finger only)")
    args = ap.parse_args()
    print(describe("start"), flush=True)
    print("== the finger as drawn ==")
    run(FingerModel(nominal_params()))
    if args.tilt_deg:
        p = nominal_params()
        v = p.to_vector()
        phi = np.random.default_rng(1).uniform(0, 2 * math.pi, 5)
        v[TILT_INDEX:] = math.radians(args.tilt_deg) * np.column_stack(
            [np.cos(phi), np.sin(phi)]).ravel()
        print(f"\n== every joint axis tilted by {args.tilt_deg:g}° ==")
        run(FingerModel(p.with_vector(v)))
    print(describe("end"))


def run(model: FingerModel) -> None:
    lim = model.params.limits
    rng = np.random.default_rng(0)
    m = np.array([0.1, -9.0, -6.0])

    def fd_jacobian():
        h = 1e-6
        model.tip_from_motors(m)
        for e in np.eye(3):
            model.tip_from_motors(m + h * e)
            model.tip_from_motors(m - h * e)

    t_np = median_time(lambda: model.evaluate(m, motor_jacobian=True), number=200)
    t_fd = median_time(fd_jacobian, number=100)
    print("one-pose FK + J")
    try:
        fast = CompiledFK(model)
        t_c = median_time(lambda: fast.tip_and_jacobian(m), number=20000)
        print(f"  compiled (CasADi C, ctypes)     {t_c * 1e6:8.2f} µs   (target ≤ 10 µs)")
    except CompilerUnavailable as exc:
        t_c = float("nan")
        print(f"  compiled: unavailable ({exc})")
    print(f"  numpy model, one pose           {t_np * 1e6:8.2f} µs   "
          f"ratio {t_np / t_c:6.1f}x")
    print(f"  numpy FK + central-diff J       {t_fd * 1e6:8.2f} µs   "
          f"ratio {t_fd / t_c:6.1f}x")

    n = 200_000
    M = lim[:, 0] + rng.random((n, 3)) * (lim[:, 1] - lim[:, 0])
    t_b = median_time(lambda: model.tip_from_motors(M), repeat=5)
    print(f"batch FK, n = {n}")
    print(f"  numpy model                     {n / t_b / 1e6:8.2f} M poses/s (target ≥ 1 M/s)")
    n2 = 5_000
    M2 = M[:n2]
    t_full = median_time(lambda: model.evaluate(M2, motor_jacobian=True, param_jacobian=True),
                         repeat=5)
    p0 = model.p

    def fd_full():
        h = 1e-6
        for j in range(p0.size):
            for s in (h, -h):
                p = p0.copy()
                p[j] += s
                FingerModel(model.params.with_vector(p).replace(
                    branches=model.branches)).tip_from_motors(M2)
        for e in np.eye(3):
            model.tip_from_motors(M2 + h * e)
            model.tip_from_motors(M2 - h * e)

    t_fdf = median_time(fd_full, repeat=3)
    print(f"batch FK + J + dX/dp ({3 + p0.size} tangents), n = {n2}")
    print(f"  forward-mode tangents           {n2 / t_full / 1e3:8.1f} k poses/s")
    print(f"  central differences             {n2 / t_fdf / 1e3:8.1f} k poses/s   "
          f"ratio {t_fdf / t_full:6.1f}x")
    fit_batch(model, M[:60])
    description_rows(model, M2)
    t_ik = median_time(lambda: model.joints_from_tip(model.tip_from_motors(M[:50_000])),
                       repeat=3)
    print("batch IK (X2Q, incl. the FK making the points), n = 50000")
    print(f"  safeguarded Newton + polish     {50_000 / t_ik / 1e3:8.1f} k points/s")
    one_pose_ik(model, M[:200])


def fit_batch(model: FingerModel, M: np.ndarray) -> None:
    """What a calibration's residual Jacobian costs at each trial geometry."""
    M = M[model.evaluate(M, on_fail="mask").failed_loop == 0]
    seeded = np.arange(TILT_INDEX)         # a drawn finger's fit: no tilt tangents
    t_np = median_time(lambda: model.evaluate(M, motor_jacobian=True, param_jacobian=seeded,
                                              on_fail="clamp"), number=50)
    print(f"a fit's batch: FK + J + dX/dp at {len(M)} poses")
    try:
        fast = batch_fk(model.branches)
    except CompilerUnavailable as exc:
        print(f"  compiled: unavailable ({exc})")
        return
    t_c = median_time(lambda: fast.tips_and_jacobians(model.p, M), number=200)
    print(f"  compiled batch, all 51 columns  {t_c * 1e3:8.3f} ms")
    print(f"  numpy model, {seeded.size} columns         {t_np * 1e3:8.3f} ms   "
          f"ratio {t_np / t_c:6.1f}x")


def one_pose_ik(model: FingerModel, M: np.ndarray) -> None:
    """One-pose IK (tip → motors): the plain-float path against the batched model on one
    point and against scipy's fsolve on the same loops (the plain-float FK), started where
    a controller would start it (the motors of a nearby pose: the answer moved by 1 % of
    each motor's range) and from the straight finger. Medians over 200 points."""
    from scipy.optimize import fsolve

    one = model.one_pose
    ok = model.evaluate(M, on_fail="mask").failed_loop == 0
    M = M[ok]
    X = model.tip_from_motors(M)
    span = np.diff(model.params.limits, axis=1)[:, 0]
    rng = np.random.default_rng(2)
    near = M + 0.01 * span * rng.standard_normal(M.shape)
    home = np.asarray(model.params.offsets, dtype=float)

    def residual(m: np.ndarray, x: np.ndarray) -> np.ndarray:
        try:
            return one.tip_from_motors(m) - x
        except ValueError:          # a trial triple that opens a loop
            return np.full(3, 1e3)

    def per_point(fn) -> tuple[float, float]:
        times, errs = [], []
        for i, x in enumerate(X):
            t = time.perf_counter()
            m = fn(i, x)
            times.append(time.perf_counter() - t)
            errs.append(float(np.max(np.abs(one.tip_from_motors(m) - x))))
        return statistics.median(times), float(np.max(errs))

    rows = {
        "plain floats (SinglePose)": lambda i, x: one.motors_from_tip(x, check_limits=False),
        "batched model, one point": lambda i, x: model.motors_from_tip(x, check_limits=False),
        "fsolve, from a nearby pose": lambda i, x: fsolve(residual, near[i], args=(x,)),
        "fsolve, from the straight finger": lambda i, x: fsolve(residual, home, args=(x,)),
    }
    with warnings.catch_warnings():   # fsolve's "not making good progress" from far starts
        warnings.simplefilter("ignore", RuntimeWarning)
        res = {name: per_point(fn) for name, fn in rows.items()}
    base = res["plain floats (SinglePose)"][0]
    print(f"one-pose IK, {len(X)} points (median time; worst tip error of the answer)")
    for name, (t, err) in res.items():
        print(f"  {name:34s} {t * 1e6:8.1f} µs   ratio {t / base:6.1f}x   "
              f"worst {err:.1e} mm" + ("   (target ≤ 100 µs)" if t == base else ""))


if __name__ == "__main__":
    main()

"""The whole calibration against one converged fit: where a calibration's time goes.

For each size, a 3-D dataset from a simulated truth (σ 0.1 mm per axis, not stated: the
noise stage estimates it; every drive effect on): ``spfinger.calib.pipeline.calibrate``
(folds 0) against one ``identify`` from the nominal on the identifiable free set at the
true σ (the baseline, interleaved in the same run; medians of ``--repeat``), with each
one's residual/Jacobian evaluations counted. The target: the whole calibration within 3×
that fit.

Run: ``python benchmarks/bench_calib_pipeline.py [--poses 60 3000 30000]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from _machine import describe


def _dataset(truth, n, seed, sigma):
    from spfinger.calib.datasets import Dataset
    from spfinger.sim.collect import collect_static, random_poses
    from spfinger.sim.drive import DriveEffects
    from spfinger.sim.finger import SimulatedFinger
    from spfinger.sim.measure import PointDevice

    rng = np.random.default_rng(seed)
    f = SimulatedFinger(truth, effects=DriveEffects(), seed=seed)
    s = collect_static(f, random_poses(truth.limits, n, rng), approach="below")
    pts = PointDevice.of(truth, 0.1).measure(s.tips, rng)
    return Dataset("3d", s.readings, pts, sigma, {}, "bench", {}, "")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, nargs="+", default=[60, 3000])
    ap.add_argument("--repeat", type=int, default=3, help="runs of each (medians)")
    args = ap.parse_args()

    import spfinger.calib.problem as problem_module
    from spfinger.calib.datasets import Dataset
    from spfinger.calib.identifiability import analyse
    from spfinger.calib.pipeline import CalibrationOptions, calibrate
    from spfinger.calib.problem import CalibrationProblem
    from spfinger.calib.solve import identify
    from spfinger.kinematics import nominal_params
    from spfinger.sim.truth import draw_truth

    calls = [0]
    evaluate = problem_module.CalibrationProblem.evaluate

    def counted(self, *a, **k):
        calls[0] += 1
        return evaluate(self, *a, **k)

    problem_module.CalibrationProblem.evaluate = counted
    nom, truth = nominal_params(), draw_truth(seed=41)
    print(f"{'poses':>6} {'calibrate s':>12} {'evals':>6} {'one fit s':>10} {'evals':>6} "
          f"{'ratio':>6}", flush=True)
    for n in args.poses:
        ds = _dataset(truth, n, n, None)
        known = Dataset("3d", ds.motors, ds.points, np.full(n, 0.1), {}, "bench", {}, "")
        pb = CalibrationProblem(nom, [known])
        ident = analyse(pb)
        free = np.zeros(pb.p0.size, bool)
        free[ident.order[: ident.rank]] = True
        p2 = pb.with_free(free)
        runs = []
        for _ in range(args.repeat):      # interleaved: the same minutes for both
            calls[0] = 0
            t = time.perf_counter()
            calibrate([ds], nom, CalibrationOptions(folds=0))
            t_all, n_all = time.perf_counter() - t, calls[0]
            calls[0] = 0
            t = time.perf_counter()
            identify(p2)
            runs.append((t_all, n_all, time.perf_counter() - t, calls[0]))
        t_all = statistics.median(r[0] for r in runs)
        t_fit = statistics.median(r[2] for r in runs)
        n_all, n_fit = runs[-1][1], runs[-1][3]
        print(f"{n:6d} {t_all:12.2f} {n_all:6d} {t_fit:10.2f} {n_fit:6d} "
              f"{t_all / t_fit:6.1f}", flush=True)


if __name__ == "__main__":
    print(describe("start"), flush=True)
    main()
    print(describe("end"))

"""Calibration speed: wall time at 60, 300 and 1000 poses, exact Jacobian vs finite
differences.

For each size, a 3-D dataset (σ = 0.1 mm, all drive effects on) from a simulated truth;
timed: the "choose" stage (identifiability), the fit with the exact Jacobian, and the same
fit with scipy's 2-point finite differences (the baseline); medians of 3 runs. Also the
accuracy both reach against the truth, so the speed-up is not bought with a worse answer.
Run: ``python benchmarks/bench_calib.py``.
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from _machine import describe

from spfinger.calib.datasets import Dataset
from spfinger.calib.identifiability import analyse
from spfinger.calib.problem import CalibrationProblem
from spfinger.calib.solve import identify
from spfinger.kinematics import nominal_params
from spfinger.sim.collect import collect_static, random_poses
from spfinger.sim.drive import DriveEffects
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.measure import PointDevice
from spfinger.sim.truth import draw_truth


def dataset(truth, n, seed):
    rng = np.random.default_rng(seed)
    f = SimulatedFinger(truth, effects=DriveEffects(), seed=seed)
    s = collect_static(f, random_poses(truth.limits, n, rng), approach="below")
    pts = PointDevice.of(truth, 0.1).measure(s.tips, rng)
    return Dataset("3d", s.readings, pts, np.full(n, 0.1), {}, "bench", {}, ""), \
        truth.registration.apply(s.tips)


def timed(fn, repeat=3):
    out, times = None, []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return out, statistics.median(times)


def main() -> None:
    nom = nominal_params()
    truth = draw_truth(seed=41)
    val, val_true = dataset(truth, 300, 99)
    print(f"{'poses':>6} {'choose s':>9} {'fit exact s':>12} {'fit FD s':>9} {'ratio':>6} "
          f"{'evals exact/FD':>15} {'held-out err exact/FD (mm)':>27}")
    for n in (60, 300, 1000):
        ds, _ = dataset(truth, n, n)
        pb = CalibrationProblem(nom, [ds])
        ident, t_choose = timed(lambda pb=pb: analyse(pb))
        free = np.zeros(41, bool)
        free[ident.order[: ident.rank]] = True
        p2 = pb.with_free(free)
        fit_e, t_e = timed(lambda p2=p2: identify(p2))
        fit_f, t_f = timed(lambda p2=p2: identify(p2, jacobian="2-point", max_nfev=2000),
                           repeat=1 if n == 1000 else 3)
        errs = []
        for fit in (fit_e, fit_f):
            b = p2.blocks[0]
            pred = b.model.predict(p2.model_at(fit.z).tip_from_motors(val.motors),
                                   fit.z[b.cols])
            errs.append(np.sqrt(np.mean(np.sum((pred - val_true) ** 2, 1))))
        print(f"{n:6d} {t_choose:9.3f} {t_e:12.3f} {t_f:9.3f} {t_f / t_e:6.1f} "
              f"{fit_e.nfev:>7d}/{fit_f.nfev:<7d} {errs[0]:13.4f}/{errs[1]:.4f}")


if __name__ == "__main__":
    print(describe("start"), flush=True)
    main()
    print(describe("end"))

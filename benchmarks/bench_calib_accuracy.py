"""Calibration accuracy against the hidden truth: the figures the README quotes.

For each case a training set and a 300-pose held-out set come from a simulated truth the
calibration never reads; printed: the RMS error (norm, mm) of the predicted held-out
points against the *true* points (in the device's frame; in the camera plane for camera
sets), for the nominal model with a fitted registration and for the calibrated model,
next to the Cramér–Rao floor of that prediction, for three truths (medians quoted).
Run: ``python benchmarks/bench_calib_accuracy.py``.
"""

from __future__ import annotations

import statistics

import numpy as np
from _machine import describe

from spfinger.calib.datasets import Dataset
from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.calib.uncertainty import crb_floor
from spfinger.calib.validate import fit_variants
from spfinger.drivers.units import FINGER_UNITS
from spfinger.kinematics import nominal_params
from spfinger.sim.collect import simulate_3d, simulate_planar
from spfinger.sim.drive import DriveEffects
from spfinger.sim.truth import DEFAULT_TRUTH_SEED, draw_truth


def rms_against(problem, z, block, motors, true, scale=1.0):
    pred = block.model.predict(problem.model_at(z).tip_from_motors(motors), z[block.cols])
    return float(np.sqrt(np.mean(np.sum((pred - true) ** 2, 1)))) * scale


def case_3d(truth, effects, hall_period=None):
    M, P, _ = simulate_3d(truth, 60, 1, effects)
    Mv, _, Tv = simulate_3d(truth, 300, 2, effects)
    res = calibrate([Dataset("3d", M, P, np.full(60, 0.1), {}, "t", {}, "")], nominal_params(),
                    CalibrationOptions(folds=0, hall_period=hall_period))
    pb, z = res.problem, res.fit.z
    rp, rz = fit_variants(pb, z)["registration_only"]
    b = pb.blocks[0]
    # held-out readings go through the calibrated reading model (the Hall error) too
    Mj, _ = pb.joint_side(z, Dataset("3d", Mv, Tv, None, {}, "v", {}, ""))
    return [(rms_against(rp, rz, rp.blocks[0], Mv, Tv), rms_against(pb, z, b, Mj, Tv),
             crb_floor(pb, z, b, Mv)[0])]


def case_3d_hall(truth, effects):
    return case_3d(truth, effects, FINGER_UNITS[0].hall_period)


def case_planar(truth, effects):
    sets = []
    for i, plane in enumerate(("flexion", "abduction")):
        M, px, _, meta, _ = simulate_planar(truth, plane, 80, 5 + i, effects)
        sets.append(Dataset("planar", M, px, np.full(80, 2.0), meta, plane, {}, ""))
    res = calibrate(sets, nominal_params(), CalibrationOptions(folds=0))
    pb, z = res.problem, res.fit.z
    rp, rz = fit_variants(pb, z)["registration_only"]
    out = []
    for i, plane in enumerate(("flexion", "abduction")):
        Mv, _, true_px, _, k = simulate_planar(truth, plane, 300, 7 + i, effects)
        b = pb.blocks[i]
        out.append((rms_against(rp, rz, rp.blocks[i], Mv, true_px, 1 / k),
                    rms_against(pb, z, b, Mv, true_px, 1 / k), crb_floor(pb, z, b, Mv)[0]))
    return out


def main() -> None:
    truths = [draw_truth(seed=s) for s in (DEFAULT_TRUTH_SEED, 51, 52)]
    print("held-out RMS error against the true points, mm (median of 3 truths)")
    print(f"{'data':28s} {'drives':18s} {'reg-only':>9} {'calibrated':>11} {'CR floor':>9} "
          f"{'ratio':>6}")
    for label, fn, names in (("3-D 60 poses σ0.1", case_3d, ["3-D"]),
                             ("3-D, Hall error modelled", case_3d_hall, ["3-D"]),
                             ("camera 80+80 poses 2px", case_planar,
                              ["flexion", "abduction"])):
        for eff_name, eff in (("ideal drives", DriveEffects.ideal()),
                              ("all drive effects", DriveEffects())):
            rows = [fn(t, eff) for t in truths]
            for j, name in enumerate(names):
                reg = statistics.median(r[j][0] for r in rows)
                cal = statistics.median(r[j][1] for r in rows)
                flo = statistics.median(r[j][2] for r in rows)
                ratio = statistics.median(r[j][1] / r[j][2] for r in rows)
                print(f"{label + (': ' + name if len(names) > 1 else ''):28s} "
                      f"{eff_name:18s} {reg:9.3f} {cal:11.3f} {flo:9.3f} {ratio:6.2f}")


if __name__ == "__main__":
    print(describe("start"), flush=True)
    main()
    print(describe("end"))

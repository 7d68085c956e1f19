"""Calibration accuracy against the hidden truth: the figures the README quotes.

For each case a training set and a 300-pose held-out set come from a simulated truth the
calibration never reads; printed: the RMS error (norm, mm) of the predicted held-out
points against the *true* points (in the device's frame; in the camera plane for camera
sets), for the nominal model with a fitted registration and for the calibrated model,
next to the Cramér–Rao floor of that prediction, for three truths (medians quoted).
Then the cases real data bring (``--cases real``; hidden truths drawn afresh, data from the
true FK with ideal drives so that 30 truths take minutes, not an hour): no σ column,
gross outliers, a nominal far from the finger, a re-zero refitted from ten designed poses;
and a scaling row at 10 000 poses (``--cases scale``: wall time and peak memory of
``calibrate`` at default settings, in a fresh process).
Run: ``python benchmarks/bench_calib_accuracy.py [--cases paper,real,scale] [--seeds 30]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import subprocess
import sys
import time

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


def paper_rows() -> None:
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


# -- the cases real data bring ----------------------------------------------------------

def _heldout(res, truth, seed=2, tilts=None):
    """RMS (mm) of held-out predictions against the true points, device frame; held-out
    poses the calibrated finger cannot close are left out (and counted)."""
    from spfinger.sim.collect import ideal_3d

    Mv, _, Tv = ideal_3d(truth, 300, seed, 0.0, tilts=tilts)
    pb, z = res.problem, res.fit.z
    b = pb.blocks[0]
    ev = pb.model_at(z).evaluate(Mv, on_fail="mask")
    ok = ev.failed_loop == 0
    pred = b.model.predict(ev.tip[ok], z[b.cols])
    return float(np.sqrt(np.mean(np.sum((pred - Tv[ok]) ** 2, 1))))


def _set(truth, n, seed, sigma=0.1, given=None, tilts=None):
    from spfinger.sim.collect import ideal_3d

    M, P, _ = ideal_3d(truth, n, seed, sigma, tilts=tilts)
    return Dataset("3d", M, P, None if given is None else np.full(n, given), {}, f"s{seed}",
                   {}, "")


def _fit(ds, nominal=None, **kw):
    kw.setdefault("folds", 0)       # no cross-validation figures needed here
    return calibrate([ds], nominal or nominal_params(), CalibrationOptions(**kw))


def _stats(label, ratios, failures, limit):
    ok = sum(r <= limit for r in ratios)
    text = (f"median {statistics.median(ratios):.3f}, worst {max(ratios):.3f}, "
            f"{ok}/{len(ratios) + failures} within {limit}×") if ratios else "no fit"
    print(f"  {label:54s} {text}" + (f"; {failures} failed" if failures else ""), flush=True)


def real_rows(seeds: int) -> None:
    from spfinger.calib.design import design_poses
    from spfinger.calib.errors import CalibrationError
    from spfinger.calib.priors import (
        PARAMETER_GROUPS,
        Priors,
        refit_free,
        with_calibration_sigma,
    )
    from spfinger.kinematics import FingerModel
    from spfinger.kinematics.params import PARAM_NAMES
    from spfinger.sim.measure import PointDevice
    from spfinger.sim.truth import far_nominal

    truths = [draw_truth(seed=100 + i) for i in range(seeds)]
    print(f"\nreal-data cases: {seeds} hidden truths (seeds 100–{99 + seeds}), 60 poses, "
          "σ 0.1 mm, ideal drives; held-out RMS against the true points (300 poses)")
    no_sigma, floor, out5, out15, far, t0 = [], [], [], [], [], time.perf_counter()
    oracle: dict[float, list[float]] = {0.05: [], 0.15: []}
    lost: dict[float, list[float]] = {0.05: [], 0.15: []}
    found: dict[float, int] = {0.05: 0, 0.15: 0}
    fails = {"far": 0}
    for t in truths:
        given = _fit(_set(t, 60, 1, given=0.1))
        ref = _heldout(given, t)
        no_sigma.append(_heldout(_fit(_set(t, 60, 1)), t) / ref)
        floor.append(ref / crb_floor(given.problem, given.fit.z, given.problem.blocks[0],
                                     _set(t, 300, 2).motors)[0])
        plain_fit = _fit(_set(t, 60, 1))
        plain = _heldout(plain_fit, t)
        held_motors = _set(t, 300, 2).motors
        for frac, bucket in ((0.05, out5), (0.15, out15)):
            ds = _set(t, 60, 1)
            rng = np.random.default_rng(int(frac * 100))
            bad = rng.choice(60, round(frac * 60), replace=False)
            d = rng.normal(size=(bad.size, 3))
            P = ds.points.copy()
            P[bad] += d / np.linalg.norm(d, axis=1)[:, None] * rng.uniform(3, 10, bad.size)[
                :, None]
            res = _fit(dataclasses.replace(ds, points=P))
            err = _heldout(res, t)
            bucket.append(err / plain)
            # the best any estimator can do: the fit on the good points alone; and what
            # the corrupted rows' information was worth, in Cramér–Rao floors
            good = _fit(ds.subset(np.setdiff1d(np.arange(60), bad)))
            oracle[frac].append(err / _heldout(good, t))
            lost[frac].append(
                crb_floor(good.problem, good.fit.z, good.problem.blocks[0], held_motors)[0]
                / crb_floor(plain_fit.problem, plain_fit.fit.z, plain_fit.problem.blocks[0],
                            held_motors)[0])
            found[frac] += sorted(o["row"] - 1 for o in res.summary["noise"]["outliers"]) \
                == sorted(bad.tolist())
        try:
            far.append(_heldout(_fit(_set(t, 60, 1), far_nominal(len(far) + fails["far"])),
                                t) / plain)
        except CalibrationError:
            fails["far"] += 1
    _stats("no σ column vs the true σ given (limit 1.1×)", no_sigma, 0, 1.1)
    _stats("true σ given vs the Cramér–Rao floor (limit 1.0×)", floor, 0, 1.0)
    _stats("5 % outliers of 3–10 mm vs outlier-free, no σ (1.3×)", out5, 0, 1.3)
    _stats("15 % outliers of 3–10 mm vs outlier-free, no σ (1.3×)", out15, 0, 1.3)
    for frac in (0.05, 0.15):
        _stats(f"{frac:.0%} outliers vs the fit on the good points alone (1.05×)",
               oracle[frac], 0, 1.05)
        print(f"  {'':54s} outlier rows listed exactly: {found[frac]}/{len(truths)}")
        _stats(f"{frac:.0%}: CR floor of the good points vs of all 60 (1.3×)", lost[frac], 0,
               1.3)
    _stats("nominal rods ±2 mm, zeros ±5° vs close nominal (1.2×)", far, fails["far"], 1.2)
    # re-zero: a calibration, the zeros moved (o1 +2°, o2 +0.3 mm, o3 −0.4 mm), ten poses
    # designed for the refit, against a fresh 60-pose calibration of the moved finger
    rz = []
    for t in truths[: max(3, seeds // 3)]:
        cal = _fit(_set(t, 60, 1)).params
        v = t.to_vector().copy()
        for name, dv in (("o1", math.radians(2.0)), ("o2", 0.3), ("o3", -0.4)):
            v[PARAM_NAMES.index(name)] += dv
        moved = t.with_vector(v)
        only = list(PARAMETER_GROUPS["offsets"])
        priors = Priors.from_calibration(cal, only)
        M = design_poses(cal, 10, priors=priors).motors
        dev = PointDevice.of(moved, 0.0)
        P = FingerModel(moved).tip_from_motors(M) @ dev.R.T + dev.t + \
            np.random.default_rng(5).normal(size=(10, 3)) * 0.1
        # as `calibrate NEW.csv --from CAL.json` does: no σ column, the calibration's σ
        ten = with_calibration_sigma(cal, Dataset("3d", M, P, None, {}, "ten", {}, ""))
        free = refit_free(cal, only)
        refit = calibrate([ten], cal, CalibrationOptions(folds=0, priors=priors, free=free))
        rz.append(_heldout(refit, moved) / _heldout(_fit(_set(moved, 60, 3)), moved))
    _stats("--only offsets from 10 designed poses vs full 60 (1.2×)", rz, 0, 1.2)
    print(f"  ({time.perf_counter() - t0:.0f} s)")


_SCALE = """
import resource, sys, time
import numpy as np
from spfinger.calib.datasets import Dataset
from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.kinematics import nominal_params
from spfinger.sim.collect import ideal_3d
from spfinger.sim.truth import draw_truth
n = int(sys.argv[1])
M, P, _ = ideal_3d(draw_truth(seed=5), n, 1, 0.1)
t = time.perf_counter()
calibrate([Dataset("3d", M, P, None, {}, "scan", {}, "")], nominal_params(),
          CalibrationOptions())
print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""


def scale_rows(sizes: list[int]) -> None:
    print("\nscaling: calibrate at default settings (5-fold cross-validation), no σ column, "
          "fresh process; peak resident memory of the whole process")
    for n in sizes:
        out = subprocess.run([sys.executable, "-c", _SCALE, str(n)], check=True,
                             capture_output=True, text=True).stdout.split()
        print(f"  {n:6d} poses: {float(out[0]):6.1f} s, peak {float(out[1]):6.0f} MB "
              f"(limits 30 s, 1024 MB at 10 000)", flush=True)


def tilt_rows(seeds: int) -> None:
    """Hidden truths whose four flexion axes are tilted (random directions, the
    simulator's own FK, sim/axes.py), calibrated by the default command (the axes stage
    decides whether to fit tilts) and with the axes held as drawn; the untilted truths
    show what the extra candidates cost a finger without misalignment."""
    import math

    from spfinger.sim.axes import AxisTilts

    truths = [draw_truth(seed=100 + i) for i in range(seeds)]
    print(f"\njoint-axis tilts: {seeds} hidden truths (seeds 100–{99 + seeds}), 60 poses, "
          "σ 0.1 mm given, ideal drives; held-out RMS against the true points (300 poses)")
    modes = ("auto", "drawn")
    rows: dict[float, dict[str, list[tuple[float, bool]]]] = {
        d: {m: [] for m in modes} for d in (0.0, 0.3, 1.0)}
    t0 = time.perf_counter()
    for i, t in enumerate(truths):
        for deg, by_mode in rows.items():
            tilts = AxisTilts.draw(math.radians(deg), np.random.default_rng(1000 + i))
            ds = _set(t, 60, 1, given=0.1, tilts=tilts)
            for mode in modes:
                # the default command: 5-fold cross-validation (it settles inconclusive
                # evidence)
                res = _fit(ds, axes=mode, folds=5)
                by_mode[mode].append((_heldout(res, t, tilts=tilts),
                                      bool(res.summary["axes"]["tilted"])))
    base = [v[0] for v in rows[0.0]["drawn"]]       # the same fit on the untilted truth
    for deg, by_mode in rows.items():
        for mode in modes:
            held = [v[0] for v in by_mode[mode]]
            ratio = [h / b for h, b in zip(held, base, strict=True)]
            limit = 1.05 if deg == 0.0 else 1.15
            print(f"  tilt {deg:3.1f}° on q2, β, q3, q4, axes {mode:5s}: held-out median "
                  f"{statistics.median(held):.3f} mm, worst {max(held):.3f}; vs the untilted "
                  f"truth's drawn-axes fit median {statistics.median(ratio):.2f}×, worst "
                  f"{max(ratio):.2f}×, {sum(r <= limit for r in ratio)}/{len(ratio)} within "
                  f"{limit:.2f}×; tilts kept {sum(v[1] for v in by_mode[mode])}/{len(held)}",
                  flush=True)
    print(f"  ({time.perf_counter() - t0:.0f} s)")


def _take_heldout(res, truth, seed=2):
    """Held-out RMS (mm) of a fit of a take's dataset (the take's device frame is the
    truth's registration): 300 fresh poses, true points, no noise."""
    return _heldout(res, truth, seed=seed)


def take_rows(seeds: int) -> None:
    """A tracker's take as a lab gets it: a collect run of 60 poses on the simulated finger
    (its drive effects on), recorded at 120 Hz on the tracker's own clock (1.3–2.2 s off,
    2–9 ppm fast, 1 % of frames occluded) with 0.05 mm frame noise and a 0.1 mm per-pose
    error (the marker's view changes between poses: a smooth field over the tip's
    position), written as a Motive CSV and a C3D file, then `spfinger import` (σ from the
    window spread) and `calibrate`; against the exact pairing (the same samples in the true
    windows, no σ column)."""
    import contextlib
    import io
    import tempfile
    from pathlib import Path

    from spfinger.calib.datasets import load_dataset
    from spfinger.calib.errors import CalibrationError
    from spfinger.calib.recordings import Alignment, Recording, pair, read_motor_log
    from spfinger.cli import main as cli
    from spfinger.collect import collect
    from spfinger.sim.collect import random_poses
    from spfinger.sim.finger import SimulatedFinger
    from spfinger.sim.mocap import record_mocap, write_c3d, write_motive_csv

    print(f"\ntracker takes: {seeds} hidden truths (seeds 200–{199 + seeds}), 60 poses, "
          "frame noise 0.05 mm + per-pose error 0.1 mm; held-out RMS vs the exact pairing")
    ratios: dict[str, list[float]] = {"motive": [], "c3d": []}
    fails = {"motive": 0, "c3d": 0}
    pose_sigma: list[float] = []
    t0 = time.perf_counter()
    for i in range(seeds):
        truth = draw_truth(seed=200 + i)
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            finger = SimulatedFinger(truth, seed=i)
            poses = random_poses(truth.limits, 60, np.random.default_rng(300 + i))
            collect(finger, poses, d / "log.csv", limits=truth.limits)
            offset, drift = 1.3 + 0.1 * i, 2.0 + 0.7 * i
            rec = record_mocap(finger, rate=120.0, sigma_mm=0.05, pose_error_mm=0.1,
                               offset_s=offset, drift_ppm=drift, occlusion=0.01, seed=i)
            log = read_motor_log(d / "log.csv")
            true_clock = Alignment(offset, 1.0 + drift * 1e-6, 0.0, 0.0, len(log.pose))
            ex = pair(Recording(rec.t, rec.points, "take", rec.rate), log, true_clock)
            exact = _fit(Dataset("3d", ex.motors, ex.points, None, {}, "exact",
                                 {"approach": ex.approach, "pose": ex.pose}, ""))
            ref = _take_heldout(exact, truth)
            write_motive_csv(d / "take.csv", rec, units="Meters")
            write_c3d(d / "take.c3d", rec)
            for fmt, f in (("motive", d / "take.csv"), ("c3d", d / "take.c3d")):
                with contextlib.redirect_stdout(io.StringIO()), \
                        contextlib.redirect_stderr(io.StringIO()):
                    rc = cli(["import", str(f), "--from", fmt, "--motor-log",
                              str(d / "log.csv"), "--out", str(d / f"{fmt}.csv")])
                if rc:
                    fails[fmt] += 1
                    continue
                try:
                    res = _fit(load_dataset(d / f"{fmt}.csv"))
                except CalibrationError:
                    fails[fmt] += 1
                    continue
                ratios[fmt].append(_take_heldout(res, truth) / ref)
                pose = res.summary["noise"]["datasets"][0].get("sigma_pose")
                if pose:
                    pose_sigma.append(float(pose[0]))
    for fmt in ("motive", "c3d"):
        _stats(f"{fmt} take → import → calibrate vs exact pairing (1.2×)", ratios[fmt],
               fails[fmt], 1.2)
    if pose_sigma:
        print(f"  {'':54s} between-pose σ estimated: median {statistics.median(pose_sigma):.3f}"
              f" mm (true 0.1 + the window's own)")
    print(f"  ({time.perf_counter() - t0:.0f} s)")


def marker_rows(seeds: int) -> None:
    """A marker 3–5 mm off the tip on the distal link (the prism, a mocap marker), its CAD
    offset stated with a 0.1 mm tolerance and the true marker placed off it by that
    tolerance: the measured point against the effect-free fit (the tip measured itself),
    the written fingertip against the true tip, and the reported tip σ (3-D RMS) against
    the true tip error (RMS over the truths). 60 poses, 0.05 mm noise, no σ column."""
    from spfinger.kinematics import FingerModel
    from spfinger.kinematics.sections import Marker
    from spfinger.sim.collect import ideal_3d

    print(f"\nmarker off the tip: {seeds} hidden truths (seeds 400–{399 + seeds}), offset "
          "3–5 mm from CAD ± 0.1 mm")
    point, tip_ok, tip_err, tip_sig, unaware = [], 0, [], [], []
    t0 = time.perf_counter()
    for i in range(seeds):
        rng = np.random.default_rng(400 + i)
        truth = draw_truth(seed=400 + i)
        d = rng.normal(size=3)
        cad = d / np.linalg.norm(d) * rng.uniform(3.0, 5.0)
        placed = rng.normal(0.0, 0.1, 3)
        marked = truth.replace(vectors={**truth.vectors,
                                        "GI": truth.vectors["GI"] + cad + placed})
        M, P, _ = ideal_3d(marked, 60, 500 + i, 0.05)
        Mc, Pc, _ = ideal_3d(truth, 60, 500 + i, 0.05)
        nominal = nominal_params()
        nominal = nominal.replace(extra={**nominal.extra,
                                         "marker": Marker(cad, 0.1).to_dict()})
        res = _fit(Dataset("3d", M, P, None, {}, "marker", {}, ""), nominal)
        clean = _fit(Dataset("3d", Mc, Pc, None, {}, "clean", {}, ""))
        blind = _fit(Dataset("3d", M, P, None, {}, "marker", {}, ""))
        ref = _heldout(clean, truth)
        point.append(_heldout(res, marked) / ref)
        Mv, _, Tv = ideal_3d(truth, 300, 2, 0.0)
        b = res.problem.blocks[0]
        pred = b.model.predict(FingerModel(res.params).tip_from_motors(Mv), res.fit.z[b.cols])
        err = float(np.sqrt(np.mean(np.sum((pred - Tv) ** 2, 1))))
        tip_err.append(err)
        tip_ok += err <= float(np.linalg.norm(placed)) + 1.5 * ref
        tip_sig.append(res.summary["marker"]["tip_sigma_median_mm"])
        bb = blind.problem.blocks[0]
        bp = bb.model.predict(FingerModel(blind.params).tip_from_motors(Mv),
                              blind.fit.z[bb.cols])
        unaware.append(float(np.sqrt(np.mean(np.sum((bp - Tv) ** 2, 1)))))
    _stats("measured point held-out vs the effect-free fit (1.2×)", point, 0, 1.2)
    rms_err = float(np.sqrt(np.mean(np.square(tip_err))))
    rms_sig = float(np.sqrt(np.mean(np.square(tip_sig))))
    print(f"  {'fingertip within placement + effect-free error':54s} {tip_ok}/{seeds}; tip "
          f"RMS error {rms_err:.3f} mm over the truths, reported σ {rms_sig:.3f} mm "
          f"(ratio {rms_sig / rms_err:.2f}; 1.5× either way the target)")
    print(f"  {'the same data without the marker section':54s} tip error median "
          f"{statistics.median(unaware):.2f} mm")
    print(f"  ({time.perf_counter() - t0:.0f} s)")


def _drive_set(truth, seed, approach, n=60, motors=None, sigma=0.05):
    """A set from the simulated drives, backlash and Hall error on, no σ column; and the
    true points."""
    from spfinger.sim.collect import collect_static, random_poses
    from spfinger.sim.finger import SimulatedFinger
    from spfinger.sim.measure import PointDevice

    eff = dataclasses.replace(DriveEffects.ideal(), hall_error=True, backlash=True)
    rng = np.random.default_rng(seed)
    f = SimulatedFinger(truth, effects=eff, seed=seed)
    s = collect_static(f, random_poses(truth.limits, n, rng) if motors is None else motors,
                       approach=approach)
    dev = PointDevice.of(truth, sigma)
    return (Dataset("3d", s.readings, dev.measure(s.tips, rng), None, {}, approach,
                    {"approach": s.approach}, ""), s.tips @ dev.R.T + dev.t)


def _rms_on(result, ds, true):
    M, _ = result.problem.joint_side(result.fit.z, ds)
    e = result.problem.residuals_mm(result.fit.z, result.problem.blocks[0], M, true)
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def rezero_rows(seeds: int) -> None:
    """A re-zero on fingers with backlash and a Hall error (the simulated drives): a
    60-pose calibration (both approach sides, Hall fitted), the zeros moved (o1 +2°, o2
    +0.3 mm, o3 −0.4 mm), N designed poses approached from below or from both sides,
    ``--only offsets``
    (exactly the zeros; backlash and Hall held), the tracker frame refitted or held,
    against a fresh 60-pose calibration of the moved finger; held-out: 200 poses."""
    from spfinger.calib.design import design_poses
    from spfinger.calib.priors import Priors, held_readings, with_calibration_sigma
    from spfinger.kinematics.params import PARAM_NAMES

    t0 = time.perf_counter()
    period = FINGER_UNITS[0].hall_period
    print(f"\nre-zero with backlash and Hall on: {seeds} hidden truths (seeds 300–"
          f"{299 + seeds}); ratio to a fresh 60-pose calibration of the moved finger")
    rows: dict[str, list[float]] = {}
    exact = 0
    for seed in range(300, 300 + seeds):
        truth = draw_truth(seed=seed)
        cal = calibrate([_drive_set(truth, 1, "both")[0]], nominal_params(),
                        CalibrationOptions(folds=0, hall_period=period)).params
        v = truth.to_vector().copy()
        for name, dv in (("o1", math.radians(2.0)), ("o2", 0.3), ("o3", -0.4)):
            v[PARAM_NAMES.index(name)] += dv
        moved = truth.with_vector(v)
        held, true = _drive_set(moved, 99, "below", n=200)
        fresh = _rms_on(calibrate([_drive_set(moved, 3, "both")[0]], nominal_params(),
                                  CalibrationOptions(folds=0, hall_period=period)), held, true)
        only = ["o1", "o2", "o3"]
        priors = Priors.from_calibration(cal, only)
        backlash, hall = held_readings(cal)
        for n in (10, 20):
            M = design_poses(cal, n, priors=priors).motors
            for approach, hold in (("below", False), ("below", True), ("both", True)):
                ds = with_calibration_sigma(cal, _drive_set(moved, 7, approach, motors=M)[0])
                r = calibrate([ds], cal, CalibrationOptions(
                    folds=0, priors=priors, free=only, known_backlash=backlash,
                    known_hall=hall, known_frame=cal.registration if hold else None))
                key = (f"{n} poses from {approach}, frame "
                       f"{'held' if hold else 'refitted'}")
                rows.setdefault(key, []).append(_rms_on(r, held, true) / fresh)
                changed = set(np.flatnonzero(r.params.to_vector() != cal.to_vector()))
                exact += changed <= {PARAM_NAMES.index(o) for o in only}
    for key, vals in rows.items():
        _stats(f"--only offsets, {key} vs fresh 60 (1.2×)", vals, 0, 1.2)
    print(f"  nothing outside the zeros changed in {exact}/{6 * seeds} refits "
          f"({time.perf_counter() - t0:.0f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="paper,real,scale,tilt,take,marker,rezero",
                    help="comma-separated: paper, real, scale, tilt, take, marker, rezero "
                         "(default all)")
    ap.add_argument("--seeds", type=int, default=30, help="hidden truths of --cases real")
    args = ap.parse_args()
    cases = args.cases.split(",")
    if "paper" in cases:
        paper_rows()
    if "real" in cases:
        real_rows(args.seeds)
    if "scale" in cases:
        scale_rows([1000, 10_000])
    if "tilt" in cases:
        tilt_rows(args.seeds)
    if "take" in cases:
        take_rows(min(args.seeds, 10))
    if "marker" in cases:
        marker_rows(min(args.seeds, 10))
    if "rezero" in cases:
        rezero_rows(min(args.seeds, 10))


if __name__ == "__main__":
    print(describe("start"), flush=True)
    main()
    print(describe("end"))

"""The calibration's Must-show: accuracy against a hidden truth, and the Cramér–Rao floor."""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.calib.problem import CalibrationProblem
from spfinger.calib.uncertainty import crb_floor
from spfinger.calib.validate import fit_variants
from spfinger.kinematics import nominal_params
from spfinger.sim.drive import DriveEffects
from spfinger.sim.truth import draw_truth
from tests.calib.helpers import make_3d, make_planar

NOM = nominal_params()


def _prediction_rms(problem, z, block, motors, true_points, mm_per_unit=1.0):
    pred = block.model.predict(problem.model_at(z).tip_from_motors(motors), z[block.cols])
    return float(np.sqrt(np.mean(np.sum((pred - true_points) ** 2, 1)))) * mm_per_unit


@pytest.fixture(scope="module")
def truth():
    return draw_truth(seed=31)      # not the default truth: nothing was tuned on it


@pytest.fixture(scope="module")
def default():
    from spfinger.sim.truth import default_truth

    return default_truth()          # behind the shipped data; the calibration never reads it


@pytest.fixture(scope="module")
def result_3d(truth):
    train, _ = make_3d(truth, 60, 1)
    res = calibrate([train], NOM, CalibrationOptions(folds=0))
    return res


@pytest.mark.parametrize("which", ["truth", "default"])
def test_3d_held_out_accuracy_and_floor(which, request):
    truth = request.getfixturevalue(which)
    train, _ = make_3d(truth, 60, 1)
    res = calibrate([train], NOM, CalibrationOptions(folds=0))
    pb, z = res.problem, res.fit.z
    val, val_true = make_3d(truth, 300, 2)
    b = pb.blocks[0]
    err = _prediction_rms(pb, z, b, val.motors, val_true)
    floor, _ = crb_floor(pb, z, b, val.motors)
    variants = fit_variants(pb, z)
    rp, rz = variants["registration_only"]
    err_reg = _prediction_rms(rp, rz, rp.blocks[0], val.motors, val_true)
    assert err <= 0.1, err
    assert err <= 1.2 * floor, (err, floor)
    # "the nominal model with a fitted registration is above 1 mm" is a property of the
    # drawn finger: it holds for the default one; any finger gains at least eightfold
    assert err_reg > (1.0 if which == "default" else 8 * err), err_reg


def test_3d_realistic_drives(truth):
    """All drive imperfections on (backlash, Hall error, play...): still far better than
    nominal; the unmodelled play and Hall error cost a few hundredths of a mm."""
    train, _ = make_3d(truth, 60, 3, effects=DriveEffects())
    val, val_true = make_3d(truth, 300, 4, effects=DriveEffects())
    res = calibrate([train], NOM, CalibrationOptions(folds=0))
    err = _prediction_rms(res.problem, res.fit.z, res.problem.blocks[0], val.motors, val_true)
    assert err <= 0.125, err   # 0.1198 before the staged start, 0.1201 with it


def test_planar_flexion_and_abduction(truth):
    # 80 poses a plane: with 2 px of localisation noise (≈ 0.2 mm) the floor of the
    # flexion plane is 0.12-0.18 mm at 40 poses, 0.08-0.10 mm at 80
    fl, _, _ = make_planar(truth, "flexion", 80, 5)
    ab, _, _ = make_planar(truth, "abduction", 80, 6)
    res = calibrate([fl, ab], NOM, CalibrationOptions(folds=0))
    pb, z = res.problem, res.fit.z
    for i, plane in enumerate(("flexion", "abduction")):
        val, true_px, k_true = make_planar(truth, plane, 200, 7 + i)
        b = pb.blocks[i]
        err = _prediction_rms(pb, z, b, val.motors, true_px, 1.0 / k_true)
        floor, _ = crb_floor(pb, z, b, val.motors)
        assert err <= 0.1, (plane, err)
        assert err <= 1.2 * floor, (plane, err, floor)
    # the camera ratio is learnt better than the prism measured it
    k_est = res.params.extra["cameras"]["flexion"]["px_per_mm"]
    k_true = truth.extra["sim"]["camera"]["flexion"]["px_per_mm"]
    assert abs(k_est - k_true) < abs(fl.meta["px_per_mm"] - k_true)


def test_calibrated_file_contract(result_3d):
    p = result_3d.params
    d = p.to_dict()
    assert d["schema"] == "spfinger.params/1" and "registration" in d
    cov = d["covariance"]
    assert len(cov["names"]) == len(cov["matrix"]) == len(result_3d.summary["free"])
    assert d["provenance"]["datasets"][0]["points"] == 60
    assert "date" in d["provenance"] and "version" in d["provenance"]
    np.testing.assert_array_equal(p.limits, NOM.limits)


def test_cross_validation_and_summary(truth):
    train, _ = make_3d(truth, 40, 8)
    res = calibrate([train], NOM, CalibrationOptions(folds=4))
    cv = res.summary["crossval"]
    assert cv["k"] == 4 and cv["heldout"]["calibrated"]["n"] == 40
    assert cv["heldout"]["calibrated"]["rms"] < cv["heldout"]["nominal"]["rms"] / 2.5
    assert cv["floor_heldout_rms"] > 0


def test_problem_jacobian_matches_finite_differences(truth):
    fl, _, _ = make_planar(truth, "abduction", 12, 9)
    d3, _ = make_3d(truth, 12, 10)
    pb = CalibrationProblem(NOM, [d3, fl])
    z = pb.initial() + 1e-3
    _, J = pb.evaluate(z)
    h = 1e-6
    Jfd = np.stack([(pb.evaluate(z + h * e, jacobian=False)[0]
                     - pb.evaluate(z - h * e, jacobian=False)[0]) / (2 * h)
                    for e in np.eye(pb.n_z)], axis=1)
    assert np.max(np.abs(J - Jfd)) <= 1e-6 * np.max(np.abs(J))


def test_backlash_identified_from_both_approach_sides(truth):
    from spfinger.sim.collect import collect_static, random_poses
    from spfinger.sim.finger import SimulatedFinger
    from spfinger.sim.measure import PointDevice

    rng = np.random.default_rng(12)
    f = SimulatedFinger(truth, effects=DriveEffects().without("play", "hall_error"), seed=12)
    s = collect_static(f, random_poses(truth.limits, 50, rng), approach="both")
    pts = PointDevice.of(truth, 0.1).measure(s.tips, rng)
    from spfinger.calib.datasets import Dataset

    ds = Dataset("3d", s.readings, pts, np.full(len(pts), 0.1), {}, "both",
                 {"pose": s.pose, "approach": s.approach}, "")
    res = calibrate([ds], NOM, CalibrationOptions(folds=0))
    b = res.summary["backlash"]
    true_b = [ax.dyn.backlash for ax in f.axes]
    assert b["identified_from"] == "both approach sides"
    assert np.all(np.abs(np.array(b["values"]) - true_b) <= [3e-3, 0.015, 0.015]), b
    assert res.params.extra["backlash"]["values"] == b["values"]
    # one side only: backlash trades against the offsets, and the report says so
    s1 = collect_static(f, random_poses(truth.limits, 60, rng), approach="below")
    one = Dataset("3d", s1.readings, PointDevice.of(truth, 0.1).measure(s1.tips, rng),
                  np.full(60, 0.1), {}, "below", {"pose": s1.pose, "approach": s1.approach}, "")
    res1 = calibrate([one], NOM, CalibrationOptions(folds=0))
    assert "one approach side" in res1.summary["backlash"]["identified_from"]


def test_hall_error_identified_and_its_jacobian_exact(truth):
    from dataclasses import replace

    from spfinger.drivers.units import FINGER_UNITS
    from spfinger.sim.drive import default_dynamics

    period = FINGER_UNITS[0].hall_period
    eff = replace(DriveEffects.ideal(), hall_error=True)
    ds, _ = make_3d(truth, 80, 21, eff, sigma=0.05)
    val, val_true = make_3d(truth, 200, 22, eff, sigma=0.05)
    # the problem's Jacobian, Hall columns included, against central differences
    pb = CalibrationProblem(NOM, [ds], hall_period=period)
    assert pb.names[pb.h_cols] == ["hall_sin_m1", "hall_cos_m1"]
    z = pb.initial() + 1e-3
    _, J = pb.evaluate(z)
    h = 1e-6
    for c in range(pb.h_cols.start, pb.h_cols.stop):
        e = np.zeros(pb.n_z)
        e[c] = h
        fd = (pb.evaluate(z + e, jacobian=False)[0]
              - pb.evaluate(z - e, jacobian=False)[0]) / (2 * h)
        np.testing.assert_allclose(J[:, c], fd, atol=1e-6 * np.max(np.abs(J)))
    res = calibrate([ds], NOM, CalibrationOptions(folds=0, validation=[val], hall_period=period))
    hall = res.summary["hall"]
    amp = default_dynamics(truth.limits, truth.speed_limits)[0].hall_error
    # the simulated reading is x + A·sin(2πx/P): sin ≈ A, cos ≈ 0, within 3σ
    assert abs(hall["sin"] - amp) <= 3 * hall["std"][0] and abs(hall["cos"]) <= 3 * hall["std"][1]
    assert hall["std"][0] < 0.25 * amp
    assert res.params.extra["hall"]["sin"] == hall["sin"]
    without = calibrate([ds], NOM, CalibrationOptions(folds=0))

    def rms_vs_truth(r):
        # held-out poses predicted from their readings, against the true points
        M, _ = r.problem.joint_side(r.fit.z, val)
        e = r.problem.residuals_mm(r.fit.z, r.problem.blocks[0], M, val_true)
        return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))

    assert rms_vs_truth(res) < 0.75 * rms_vs_truth(without)      # measured: 0.62×


def test_a_step_that_cannot_close_keeps_the_residual_length():
    """A trial step where a loop cannot close even at the offsets gets penalty rows, and
    the prior rows stay: a robust loss compares residual vectors of one length."""
    from spfinger.calib.datasets import load_dataset
    from spfinger.calib.problem import CalibrationProblem
    from spfinger.datasets import shipped_dataset

    ds = load_dataset(shipped_dataset("static_3d.csv"))
    pb = CalibrationProblem(NOM, [ds])
    z = pb.initial()
    r, J = pb.evaluate(z)
    broken = z.copy()
    broken[list(pb.names).index("l3")] += 30.0       # rod l3 far too long: no assembly
    r2, J2 = pb.evaluate(broken)
    assert r2.shape == r.shape and J2.shape == J.shape
    assert np.all(r2[: pb.n_data] == r2[0]) and r2[0] > 100
    prior = broken[:3] / pb.priors.sigma[pb.free_idx][:3]
    np.testing.assert_allclose(r2[pb.n_data:][:3], prior)


def test_workspace_samples_that_do_not_close_are_skipped_not_fatal():
    """A motor box larger than the linkage can close (a user's generous limits): the
    uncertainty map leaves the unclosable samples out and says how many."""
    from spfinger.calib.datasets import load_dataset
    from spfinger.datasets import shipped_dataset

    lim = NOM.limits.copy()
    lim[1:, 1] += 8.0                     # sliders 8 mm past where loops 1 and 2 close
    wide = NOM.replace(limits=lim)
    ds = load_dataset(shipped_dataset("static_3d.csv"), limits=wide.limits)
    res = calibrate([ds], wide, CalibrationOptions(folds=0))
    ws = res.summary["workspace"]
    assert ws["unclosable_samples"] > 100 and ws["samples"] + ws["unclosable_samples"] == 2000
    assert np.isfinite(ws["tip_sigma_max_mm"])


@pytest.mark.parametrize("unit,factor", [("metres", 1e-3), ("centimetres", 0.1),
                                         ("inches", 1 / 25.4)])
def test_points_in_another_unit_are_named_whatever_the_origin(unit, factor):
    """Distances survive any registration, so a tracker's origin 1.5 m away does not hide
    metres; the message names the unit."""
    from spfinger.calib.datasets import Dataset, load_dataset
    from spfinger.datasets import shipped_dataset
    from spfinger.kinematics.errors import InputError

    ds = load_dataset(shipped_dataset("static_3d.csv"))
    moved = Dataset("3d", ds.motors, ds.points * factor + 1500.0 * factor, ds.sigma,
                    ds.meta, "tracker.csv", ds.extra)
    with pytest.raises(InputError, match=rf"tracker\.csv.*look like {unit}"):
        calibrate([moved], NOM, CalibrationOptions(folds=0))


def test_millimetres_far_from_the_tracker_origin_calibrate():
    from spfinger.calib.datasets import Dataset, load_dataset
    from spfinger.datasets import shipped_dataset

    ds = load_dataset(shipped_dataset("static_3d.csv"))
    far = Dataset("3d", ds.motors, ds.points + np.array([1500.0, -800.0, 300.0]), ds.sigma,
                  ds.meta, "far.csv", ds.extra)
    near = calibrate([ds], NOM, CalibrationOptions(folds=0))
    res = calibrate([far], NOM, CalibrationOptions(folds=0))
    assert res.summary["fit"]["data_rms_sigma"] == pytest.approx(
        near.summary["fit"]["data_rms_sigma"], rel=1e-3)


def test_a_rod_far_off_is_found_and_a_bound_hit_reported():
    """A nominal rod 2 mm off (20 of its 0.1 mm tolerances): the calibration widens the
    priors and finds the rod, saying so; a single fit with the given priors stops at the
    ±10 σ bound and says that."""
    from spfinger.calib.datasets import load_dataset
    from spfinger.calib.identifiability import analyse
    from spfinger.calib.report import summary_table
    from spfinger.calib.solve import identify
    from spfinger.datasets import shipped_dataset
    from spfinger.kinematics.params import PARAM_NAMES

    ds = load_dataset(shipped_dataset("static_3d.csv"))
    v = NOM.to_vector().copy()
    v[PARAM_NAMES.index("l3")] += 2.0
    off = NOM.with_vector(v)
    res = calibrate([ds], off, CalibrationOptions(folds=0))
    near = calibrate([ds], NOM, CalibrationOptions(folds=0))
    l3 = {c["name"]: c for c in res.summary["corrections"]}["l3"]
    l3_near = {c["name"]: c for c in near.summary["corrections"]}["l3"]
    assert l3["value"] == pytest.approx(l3_near["value"], abs=0.2)
    assert "widened" in summary_table(res.summary)
    assert not [w for w in near.fit.warnings if "bounds" in w]

    pb = CalibrationProblem(off, [ds])
    a = analyse(pb)
    free = np.zeros(41, bool)
    free[a.order[: a.rank]] = True
    plain = identify(pb.with_free(free), max_rms_sigma=None)
    warned = [w for w in plain.warnings if "ended on their bounds" in w]
    assert warned and "l3" in warned[0]


def test_outliers_name_the_line_of_the_file(tmp_path):
    from spfinger.calib.datasets import load_dataset
    from spfinger.datasets import shipped_dataset

    text = shipped_dataset("static_3d.csv").read_text().splitlines()
    header, rows = text[0], text[1:]
    cols = header.split(",")
    bad = rows[40].split(",")
    bad[cols.index("x")] = repr(float(bad[cols.index("x")]) + 3.0)   # a 3 mm gross error
    rows[40] = ",".join(bad)
    f = tmp_path / "d.csv"
    f.write_text("\n".join([header, "", *rows]) + "\n")     # a blank line after the header
    (tmp_path / "d.json").write_text(shipped_dataset("static_3d.json").read_text())
    res = calibrate([load_dataset(f)], NOM, CalibrationOptions(folds=0))
    (left_out,) = res.summary["noise"]["outliers"]
    assert left_out["row"] == 41 and left_out["line"] == 43
    assert left_out["residual_mm"] == pytest.approx(3.0, abs=0.3)
    # kept in the fit, it is flagged there by the same row and line
    kept = calibrate([load_dataset(f)], NOM, CalibrationOptions(folds=0,
                                                                reject_outliers=False))
    worst = max(kept.fit.outliers, key=lambda o: o["residual_sigma"])
    assert worst["row"] == 41 and worst["line"] == 43


@pytest.mark.parametrize("unit,factor", [("centimetres", 0.1), ("inches", 1 / 25.4)])
def test_slider_readings_in_another_unit_are_named(unit, factor):
    from spfinger.calib.datasets import Dataset, load_dataset
    from spfinger.datasets import shipped_dataset
    from spfinger.kinematics.errors import InputError

    ds = load_dataset(shipped_dataset("static_3d.csv"))
    M = ds.motors * np.array([1.0, factor, factor])
    odd = Dataset("3d", M, ds.points, ds.sigma, ds.meta, "sliders.csv", ds.extra)
    with pytest.raises(InputError, match=rf"sliders\.csv.*m2, m3 look like {unit}"):
        calibrate([odd], NOM, CalibrationOptions(folds=0))


def test_the_floor_of_a_one_sided_set_counts_the_backlash_with_the_offsets():
    """Approached from one side only, the offsets and the backlash are each known only to
    their priors but their combination to the data: the floor and the workspace σ must go
    through the joint side as the predictions do (they were 15-20x too wide before)."""
    from spfinger.calib.datasets import Dataset
    from spfinger.sim.collect import simulate_3d
    from spfinger.sim.truth import default_truth

    truth = default_truth()
    M, P, _ = simulate_3d(truth, 60, seed=17, sigma_mm=0.02)
    ds = Dataset("3d", M, P, np.full(60, 0.02), {}, "one-sided", {
        "pose": np.arange(60), "approach": np.ones(60)}, "")
    res = calibrate([ds], nominal_params(), CalibrationOptions(folds=5))
    s = res.summary
    reached = s["crossval"]["heldout"]["calibrated"]["rms"]
    floor = s["crossval"]["floor_heldout_rms"]
    assert 0.6 < reached / floor < 1.6, (reached, floor)
    assert s["workspace"]["tip_sigma_median_mm"] < 2 * reached


def test_workspace_maps_are_tip_sigma_and_the_floor_from_one_jacobian(result_3d):
    """The workspace map shares one held-out Jacobian between the fingertip σ (the fitted
    free set's columns) and the Cramér–Rao floor (all parameters free): the same figures
    as the two computed apart."""
    from spfinger.calib.uncertainty import tip_sigma, workspace_maps

    pb, z, cov = result_3d.problem, result_3d.fit.z, result_3d.uncertainty.cov
    lim = NOM.limits
    M = lim[:, 0] + np.random.default_rng(3).random((200, 3)) * (lim[:, 1] - lim[:, 0])
    M = M[pb.model_at(z).evaluate(M, on_fail="mask").failed_loop == 0]
    sigma, floors = workspace_maps(pb, z, cov, M)
    np.testing.assert_allclose(sigma, tip_sigma(pb, z, cov, pb.blocks[0], M), rtol=1e-10)
    assert floors[0] == pytest.approx(crb_floor(pb, z, pb.blocks[0], M), rel=1e-10)
    assert pb.free_idx.size < 41           # the column map is exercised, not the identity


def test_one_step_cross_validation_is_the_fold_fits(truth):
    """The fold fits as one Gauss–Newton step from the fit on all the data (one Jacobian
    for every fold) give the held-out figures and floors of the fold fits themselves."""
    from spfinger.calib.validate import cross_validate, heldout_norms

    train, _ = make_3d(truth, 60, 11)
    res = calibrate([train], NOM, CalibrationOptions(folds=0))
    pb, z = res.problem, res.fit.z
    exact = cross_validate(pb, k=5, start=z, one_step=False, with_norms=True)
    fast = cross_validate(pb, k=5, start=z, with_norms=True)        # the default here
    for v in ("registration_only", "calibrated"):
        assert fast["heldout"][v]["rms"] == pytest.approx(exact["heldout"][v]["rms"],
                                                          rel=2e-3)
    assert fast["floor_heldout_rms"] == pytest.approx(exact["floor_heldout_rms"], rel=2e-3)
    np.testing.assert_allclose(fast["norms"], exact["norms"], atol=2e-3)
    np.testing.assert_allclose(heldout_norms(pb, k=5, start=z), fast["norms"], atol=1e-12)
    # a robust loss reweights rows: the fold fits are then run in full
    robust = cross_validate(pb, k=5, start=z, loss="soft_l1", f_scale=3.0)
    assert robust["heldout"]["calibrated"]["rms"] == pytest.approx(
        exact["heldout"]["calibrated"]["rms"], rel=0.05)

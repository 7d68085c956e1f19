"""Refits and partial ranges: re-zeroing from a few designed poses with a calibration's
covariance as the prior, a finger that reaches part of its box, and compare."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from spfinger.calib.compare import compare_params, compare_table
from spfinger.calib.design import design_poses
from spfinger.calib.errors import IdentifiabilityError
from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.calib.priors import PARAMETER_GROUPS, Priors, parameter_names, refit_free
from spfinger.kinematics import FingerModel, nominal_params
from spfinger.kinematics.errors import InputError
from spfinger.kinematics.params import PARAM_NAMES
from spfinger.sim.measure import PointDevice
from spfinger.sim.truth import draw_truth
from tests.calib.helpers import heldout_rms, quick_3d

NOM = nominal_params()


@pytest.fixture(scope="module")
def calibrated():
    truth = draw_truth(seed=61)
    ds, _ = quick_3d(truth, 60, 1)
    return truth, calibrate([ds], NOM, CalibrationOptions(folds=0)).params


def _rezeroed(truth):
    v = truth.to_vector().copy()
    for n, d in (("o1", math.radians(2.0)), ("o2", 0.3), ("o3", -0.4)):
        v[PARAM_NAMES.index(n)] += d
    return truth.with_vector(v)


def test_rezero_from_ten_designed_poses_matches_a_full_calibration(calibrated):
    truth, cal = calibrated
    moved = _rezeroed(truth)
    only = list(PARAMETER_GROUPS["offsets"])
    priors = Priors.from_calibration(cal, only)
    M = design_poses(cal, 10, priors=priors).motors
    dev = PointDevice.of(moved, 0.0)
    P = FingerModel(moved).tip_from_motors(M) @ dev.R.T + dev.t \
        + np.random.default_rng(5).normal(size=(10, 3)) * 0.1
    ten = dataclasses.replace(quick_3d(moved, 10, 2)[0], motors=M, points=P)
    free = refit_free(cal, only)
    refit = calibrate([ten], cal, CalibrationOptions(folds=0, priors=priors, free=free))
    full = calibrate([quick_3d(moved, 60, 3)[0]], NOM, CalibrationOptions(folds=0))
    assert heldout_rms(refit, moved) <= 1.2 * heldout_rms(full, moved)
    # the zeros moved by what the re-zero did, the rest stayed
    cmp = {r["name"]: r for r in compare_params(cal, refit.params).params}
    assert cmp["o1"]["change"] == pytest.approx(math.radians(2.0), abs=math.radians(0.3))
    assert cmp["o2"]["change"] == pytest.approx(0.3, abs=0.1)
    assert abs(cmp["l3"]["change"]) < 0.05


def test_parameter_names_and_groups():
    assert parameter_names("offsets") == ["o1", "o2", "o3"]
    assert parameter_names("l2, offsets") == ["l2", "o1", "o2", "o3"]
    with pytest.raises(InputError, match=r"--only.*l9"):
        parameter_names("l9")
    with pytest.raises(InputError, match="covariance"):
        Priors.from_calibration(NOM, ["o1"])


def test_a_sub_box_is_refused_unless_partial_is_allowed():
    truth = draw_truth(seed=62)
    lim = NOM.limits.copy()
    # a finger that reaches 40 % of each motor's range
    lim[:, 0] = lim[:, 1] - 0.4 * (lim[:, 1] - lim[:, 0])
    sub, _ = quick_3d(truth.replace(limits=lim), 40, 4)
    with pytest.raises(IdentifiabilityError, match="--allow-partial"):
        calibrate([sub], NOM, CalibrationOptions(folds=0))
    res = calibrate([sub], NOM, CalibrationOptions(folds=0, allow_partial=True))
    cov = res.summary["coverage"]
    assert cov["partial"] and cov["box_fraction"] < 0.1 and cov["workspace_outside"] > 0.8
    # outside the data the prediction is less certain, and the user is told where
    assert cov["tip_sigma_median_outside_mm"] > cov["tip_sigma_median_inside_mm"]
    assert any("partial range" in w for w in res.summary["fit"]["warnings"])
    assert res.params.extra["calibration"]["data_box"] == cov["data_box"]


def test_compare_in_sigma_and_at_the_fingertip(calibrated):
    _, cal = calibrated
    same = compare_params(cal, cal)
    assert all(r["change"] == 0 for r in same.params) and same.tip["max_mm"] == 0
    v = cal.to_vector().copy()
    v[PARAM_NAMES.index("l3")] += 0.2
    cmp = compare_params(cal, cal.with_vector(v))
    row = next(r for r in cmp.params if r["name"] == "l3")
    assert row["change"] == pytest.approx(0.2) and row["z"] > 1
    assert 0.01 < cmp.tip["rms_mm"] < cmp.tip["max_mm"]
    text = compare_table(cmp)
    assert "l3 (mm)" in text and "fingertip difference" in text
    assert "P2x" not in text            # unchanged parameters are left out by default


def test_a_correlated_prior_whitens_its_rows(calibrated):
    from spfinger.calib.problem import CalibrationProblem

    _, cal = calibrated
    pri = Priors.from_calibration(cal, ["o1"])
    idx = np.array([PARAM_NAMES.index(n) for n in ("l2", "o2", "o1")])
    W = pri.sqrt_information(idx)
    np.testing.assert_allclose(W.T @ W, np.linalg.inv(pri.cov[np.ix_(idx, idx)]),
                               rtol=1e-8, atol=1e-8)
    # o1 freed: independent of the rest, ten times its tolerance
    assert pri.cov[idx[2], idx[0]] == 0 and pri.sigma[idx[2]] == pytest.approx(
        10 * Priors.default().sigma[idx[2]])
    # l2 and o2 keep the calibration's correlation (0.9+ on the shipped kind of data)
    rho = pri.cov[idx[0], idx[1]] / (pri.sigma[idx[0]] * pri.sigma[idx[1]])
    assert abs(rho) > 0.5
    ds, _ = quick_3d(draw_truth(seed=61), 20, 9)
    free = np.isin(np.arange(41), idx)
    pb = CalibrationProblem(cal, [dataclasses.replace(ds, sigma=np.full(20, 0.1))], free,
                            pri)
    z = np.zeros(pb.n_z)
    z[:3] = [0.05, -0.02, 0.001]
    r, _ = pb.evaluate(z, jacobian=False)
    prior = r[pb.n_data:pb.n_data + 3]
    order = np.argsort(idx)          # z follows PARAM_NAMES order
    np.testing.assert_allclose(prior @ prior, z[:3] @ np.linalg.inv(
        pri.cov[np.ix_(idx[order], idx[order])]) @ z[:3], rtol=1e-8)


def test_a_refit_without_a_sigma_takes_the_calibrations(calibrated):
    """Ten poses cannot estimate the device's σ well (about 13 degrees of freedom: 20 %
    off as a rule); the calibration refitted knows it from its hundreds of residuals."""
    from spfinger.calib.priors import with_calibration_sigma

    truth, cal = calibrated
    cal_sigma = cal.extra["calibration"]["noise"][0]["sigma"]
    ten = dataclasses.replace(quick_3d(truth, 10, 2)[0], sigma=None)
    given = with_calibration_sigma(cal, ten)
    assert given.sigma is not None and np.allclose(given.sigma, cal_sigma[0])
    assert given.meta["sigma_from"] == "the calibration refitted"
    # a stated σ, a camera set, a calibration of two devices: left alone
    stated = dataclasses.replace(ten, sigma=np.full(10, 0.2))
    assert with_calibration_sigma(cal, stated) is stated
    assert with_calibration_sigma(cal, dataclasses.replace(ten, kind="planar")).sigma is None
    two = cal.replace(extra={**cal.extra, "calibration": {
        **cal.extra["calibration"], "noise": [*cal.extra["calibration"]["noise"]] * 2}})
    assert with_calibration_sigma(two, ten).sigma is None
    only = list(PARAMETER_GROUPS["offsets"])
    refit = calibrate([given], cal, CalibrationOptions(
        folds=0, priors=Priors.from_calibration(cal, only), free=refit_free(cal, only)))
    assert refit.summary["noise"]["datasets"][0]["from"] == "the calibration refitted"


# -- a re-zero on a finger with backlash and a Hall error: --only fits exactly its subset --

def _drive_set(truth, seed, approach, n=60, motors=None, sigma=0.05):
    """A set from the simulated drives with the backlash and the Hall error on (no σ
    column, as a tracker gives it), and the true points of the same poses."""
    from spfinger.calib.datasets import Dataset
    from spfinger.sim.collect import collect_static, random_poses
    from spfinger.sim.drive import DriveEffects
    from spfinger.sim.finger import SimulatedFinger

    eff = dataclasses.replace(DriveEffects.ideal(), hall_error=True, backlash=True)
    rng = np.random.default_rng(seed)
    f = SimulatedFinger(truth, effects=eff, seed=seed)
    targets = random_poses(truth.limits, n, rng) if motors is None else motors
    s = collect_static(f, targets, approach=approach)
    dev = PointDevice.of(truth, sigma)
    return (Dataset("3d", s.readings, dev.measure(s.tips, rng), None, {}, f"{approach}-{seed}",
                    {"pose": s.pose, "approach": s.approach}, ""),
            s.tips @ dev.R.T + dev.t)


def _rms(result, ds, true):
    M, _ = result.problem.joint_side(result.fit.z, ds)
    e = result.problem.residuals_mm(result.fit.z, result.problem.blocks[0], M, true)
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


@pytest.fixture(scope="module")
def rezero_case():
    from spfinger.drivers.units import FINGER_UNITS

    period = FINGER_UNITS[0].hall_period
    truth = draw_truth(seed=61)
    cal = calibrate([_drive_set(truth, 1, "both")[0]], NOM,
                    CalibrationOptions(folds=0, hall_period=period)).params
    assert "backlash" in cal.extra and "hall" in cal.extra
    return truth, cal, period


def _ten(cal, moved, seed=7, only=("o1", "o2", "o3")):
    priors = Priors.from_calibration(cal, list(only))
    return _drive_set(moved, seed, "below", motors=design_poses(cal, 10, priors=priors).motors)[0]


def _refit(cal, moved, seed=7, only=("o1", "o2", "o3"), hold_frame=False):
    from spfinger.calib.priors import held_readings, with_calibration_sigma

    only = list(only)
    priors = Priors.from_calibration(cal, only)
    backlash, hall = held_readings(cal)
    return calibrate([with_calibration_sigma(cal, _ten(cal, moved, seed, only))], cal,
                     CalibrationOptions(folds=0, priors=priors, free=only,
                                        known_backlash=backlash, known_hall=hall,
                                        known_frame=cal.registration if hold_frame else None))


def test_only_refits_exactly_the_subset_and_holds_the_readings_model(rezero_case):
    truth, cal, period = rezero_case
    moved = _rezeroed(truth)
    refit = _refit(cal, moved)
    a, b = cal.to_vector(), refit.params.to_vector()
    changed = {PARAM_NAMES[i] for i in np.flatnonzero(a != b)}
    assert changed == {"o1", "o2", "o3"}
    assert refit.params.extra["backlash"] == cal.extra["backlash"]
    assert refit.params.extra["hall"] == cal.extra["hall"]
    assert refit.summary["backlash"] is None and refit.summary["hall"] is None
    # the zeros moved by what the re-zero did
    d = dict(zip(PARAM_NAMES, b - a, strict=True))
    assert d["o1"] == pytest.approx(math.radians(2.0), abs=math.radians(0.3))
    assert d["o2"] == pytest.approx(0.3, abs=0.1) and d["o3"] == pytest.approx(-0.4, abs=0.1)
    # the written covariance: the refit's for the zeros, the calibration's for the rest
    cov = refit.params.extra["covariance"]
    assert set(cal.extra["covariance"]["names"]) <= set(cov["names"])
    i = cov["names"].index("l2")
    j = cal.extra["covariance"]["names"].index("l2")
    assert cov["matrix"][i][i] == cal.extra["covariance"]["matrix"][j][j]
    assert not any("refit of offsets" in w for w in refit.summary["fit"]["warnings"])
    # against a fresh 60-pose calibration of the moved finger (backlash, Hall fitted): the
    # refit keeps the calibration's own error in what it holds, and ten poses add the
    # zeros' (measured on this truth: 1.75× refitting the tracker frame too, 1.49× with
    # the frame held; bench_calib_accuracy.py --cases rezero over ten truths)
    held, true = _drive_set(moved, 99, "below", n=200)
    fresh = _rms(calibrate([_drive_set(moved, 3, "both")[0]], NOM,
                           CalibrationOptions(folds=0, hall_period=period)), held, true)
    framed = _refit(cal, moved, hold_frame=True)
    assert framed.params.registration.to_dict() == cal.registration.to_dict()
    assert _rms(framed, held, true) <= 1.6 * fresh
    assert _rms(framed, held, true) < _rms(refit, held, true) <= 2.0 * fresh
    # and far better than not refitting the zeros at all
    assert _rms(refit, held, true) < 0.2 * _tip_rms_of(cal, held, true)


def test_a_refit_its_data_contradict_says_so(rezero_case):
    truth, cal, _ = rezero_case
    moved = _rezeroed(truth)
    v = moved.to_vector().copy()
    # the crank's pin moved too, not only the zeros (s/σ 2.28 here; a rod 0.4 mm longer
    # gave 1.75: a refit absorbs much of what it was not asked to fit, so the check
    # catches only gross contradictions)
    v[PARAM_NAMES.index("OAy")] += 0.5
    refit = _refit(cal, moved.with_vector(v))
    assert any("the refit of offsets leaves s/σ" in w for w in refit.summary["fit"]["warnings"])


def _tip_rms_of(params, ds, true):
    """RMS (mm) of a parameter file's predictions (its sections applied) at a set's
    readings against the true points."""
    from spfinger.calib.priors import held_readings
    from spfinger.calib.problem import CalibrationProblem

    backlash, hall = held_readings(params)
    pb = CalibrationProblem(params, [ds], known_backlash=backlash, known_hall=hall,
                            known_frame=params.registration)
    z = pb.initial()
    M, _ = pb.joint_side(z, ds)
    e = pb.residuals_mm(z, pb.blocks[0], M, true)
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def _refit_files(tmp_path, cal, truth, written=None):
    """``written`` (default ``cal``) saved as cal.json, and ten designed poses of the
    re-zeroed ``truth`` (approach sides included) as ten.csv: the CLI refit's inputs."""
    from spfinger.calib.datasets import write_dataset
    from spfinger.kinematics import save_params

    src = tmp_path / "cal.json"
    save_params(cal if written is None else written, src)
    ten = _ten(cal, _rezeroed(truth))
    write_dataset(tmp_path / "ten.csv", "3d", points=ten.points, motors=ten.motors,
                  extra={"approach": ten.extra["approach"]})
    return src, tmp_path / "ten.csv"


def test_cli_refit_only_offsets_with_the_frame_held(rezero_case, tmp_path):
    from spfinger.cli import main
    from spfinger.kinematics import load_params

    truth, cal, _ = rezero_case
    src, ten_csv = _refit_files(tmp_path, cal, truth)
    out = tmp_path / "cal2.json"
    assert main(["calibrate", str(ten_csv), "--from", str(src), "--only",
                 "offsets", "--hold-frame", "--out", str(out), "--quiet"]) == 0
    a, b = load_params(src), load_params(out)
    moved = {PARAM_NAMES[i] for i in np.flatnonzero(a.to_vector() != b.to_vector())}
    assert moved == {"o1", "o2", "o3"}
    assert b.registration.to_dict() == a.registration.to_dict()
    assert b.extra["backlash"] == a.extra["backlash"] and b.extra["hall"] == a.extra["hall"]
    assert main(["calibrate", str(ten_csv), "--hold-frame", "--out",
                 str(tmp_path / "x.json"), "--quiet"]) == 1
    assert not (tmp_path / "x.json").exists()


def test_design_for_a_refit_asks_for_both_sides_when_the_calibration_has_backlash(
        rezero_case, tmp_path, capsys):
    from spfinger.cli import main
    from spfinger.kinematics import save_params

    _, cal, _ = rezero_case
    src = tmp_path / "cal.json"
    save_params(cal, src)
    assert main(["design-poses", "--from", str(src), "--only", "offsets", "--poses", "6",
                 "--out", str(tmp_path / "poses.csv")]) == 0
    assert "collect --approach both" in capsys.readouterr().out
    plain = cal.replace(extra={k: v for k, v in cal.extra.items() if k != "backlash"})
    save_params(plain, src)
    assert main(["design-poses", "--from", str(src), "--only", "offsets", "--poses", "6",
                 "--out", str(tmp_path / "poses2.csv")]) == 0
    assert "approach both" not in capsys.readouterr().out


def test_cli_refit_of_a_file_without_readings_sections_adds_none(rezero_case, tmp_path):
    """A calibration without backlash or Hall sections, refitted --only offsets from poses
    that carry approach sides: neither is estimated (nothing outside the subset moves)."""
    from spfinger.cli import main
    from spfinger.kinematics import load_params

    truth, cal, _ = rezero_case
    plain = cal.replace(extra={k: v for k, v in cal.extra.items()
                               if k not in ("backlash", "hall")})
    src, ten_csv = _refit_files(tmp_path, cal, truth, written=plain)
    out = tmp_path / "cal2.json"
    assert main(["calibrate", str(ten_csv), "--from", str(src), "--only",
                 "offsets", "--out", str(out), "--quiet"]) == 0
    b = load_params(out)
    assert "backlash" not in b.extra and "hall" not in b.extra
    moved = {PARAM_NAMES[i] for i in np.flatnonzero(plain.to_vector() != b.to_vector())}
    assert moved == {"o1", "o2", "o3"}

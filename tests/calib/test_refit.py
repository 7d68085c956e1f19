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

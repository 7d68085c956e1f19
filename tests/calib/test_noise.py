"""Stage "noise": σ from the data, stated σ checked, per-axis σ, outliers left out.

Every set comes from a drawn truth the calibration never reads, scored on held-out poses
against the true points.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from spfinger.calib.noise import leverages
from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.calib.problem import CalibrationProblem
from spfinger.kinematics import nominal_params
from spfinger.sim.truth import draw_truth
from tests.calib.helpers import heldout_rms, quick_3d

NOM = nominal_params()


@pytest.fixture(scope="module")
def truth():
    return draw_truth(seed=73)


def _with_sigma(ds, s):
    return dataclasses.replace(ds, sigma=np.full(len(ds), s))


def test_unknown_sigma_is_estimated_and_fits_as_well_as_the_true_one(truth):
    ds, _ = quick_3d(truth, 60, 1, sigma=0.1)
    est = calibrate([ds], NOM, CalibrationOptions(folds=0))
    given = calibrate([_with_sigma(ds, 0.1)], NOM, CalibrationOptions(folds=0))
    info = est.summary["noise"]["datasets"][0]
    assert info["from"] == "estimated" and not info["per_axis"]
    assert info["sigma"][0] == pytest.approx(0.1, rel=0.2)
    # the old behaviour (σ = 1 mm assumed) gave 2.7–3.9× the given-σ error here
    assert heldout_rms(est, truth) <= 1.1 * heldout_rms(given, truth)
    assert est.uncertainty.noise_ratio == pytest.approx(1.0, abs=0.1)


def test_a_stated_sigma_too_small_is_a_floor_with_a_between_pose_sigma_on_top(truth):
    ds, _ = quick_3d(truth, 60, 2, sigma=0.1)
    res = calibrate([_with_sigma(ds, 0.02)], NOM, CalibrationOptions(folds=0))
    info = res.summary["noise"]["datasets"][0]
    assert info["from"] == "stated, with a between-pose σ estimated on top"
    assert info["ratio"] > 3 and info["sigma"][0] == pytest.approx(0.1, rel=0.2)
    assert info["sigma_pose"][0] == pytest.approx(math.sqrt(0.1**2 - 0.02**2), rel=0.2)
    assert any("between-pose error" in w for w in res.summary["fit"]["warnings"])
    # a stated σ the residuals agree with is kept as stated
    ok = calibrate([_with_sigma(ds, 0.1)], NOM, CalibrationOptions(folds=0))
    assert ok.summary["noise"]["datasets"][0]["from"] == "stated"
    assert ok.summary["noise"]["datasets"][0]["sigma"] == [0.1]
    assert ok.summary["noise"]["datasets"][0]["sigma_pose"] is None


def test_a_stated_sigma_too_large_is_scaled_down_with_a_warning(truth):
    ds, _ = quick_3d(truth, 60, 2, sigma=0.1)
    res = calibrate([_with_sigma(ds, 0.5)], NOM, CalibrationOptions(folds=0))
    info = res.summary["noise"]["datasets"][0]
    assert info["from"].startswith("estimated: the stated")
    assert info["ratio"] < 0.5 and info["sigma"][0] == pytest.approx(0.1, rel=0.2)
    assert any("contradicted" in w for w in res.summary["fit"]["warnings"])


def test_window_sigmas_of_a_tracker_weigh_the_poses_as_their_whole_error_does(truth):
    """A take's window σ (0.003–0.03 mm, pose by pose) under a between-pose error of 0.1 mm:
    as a floor every pose weighs about the same, as it should; scaled (the old model) the
    poses with a quiet window took ten times the weight of the others."""
    ds, true = quick_3d(truth, 60, 6, sigma=0.0)
    rng = np.random.default_rng(6)
    window = rng.uniform(0.003, 0.03, len(ds))
    pts = true + rng.normal(0, 0.1, true.shape) + rng.normal(0, 1, true.shape) * window[:, None]
    take = dataclasses.replace(ds, points=pts, sigma=window)
    res = calibrate([take], NOM, CalibrationOptions(folds=0))
    known = calibrate([dataclasses.replace(take, sigma=np.hypot(window, 0.1))], NOM,
                      CalibrationOptions(folds=0))
    assert res.summary["noise"]["datasets"][0]["sigma_pose"][0] == pytest.approx(0.1, rel=0.25)
    assert heldout_rms(res, truth) <= 1.1 * heldout_rms(known, truth)


def test_axes_get_their_own_sigma_only_when_they_differ(truth):
    ds, _ = quick_3d(truth, 80, 3, sigma=(0.05, 0.05, 0.3))
    res = calibrate([ds], NOM, CalibrationOptions(folds=0))
    info = res.summary["noise"]["datasets"][0]
    assert info["per_axis"]
    assert np.allclose(info["sigma"], (0.05, 0.05, 0.3), rtol=0.3)
    same, _ = quick_3d(truth, 80, 4, sigma=0.1)
    assert not calibrate([same], NOM, CalibrationOptions(folds=0)) \
        .summary["noise"]["datasets"][0]["per_axis"]


def test_two_devices_combine_each_with_its_own_sigma(truth):
    a, _ = quick_3d(truth, 50, 5, sigma=0.03)
    b, _ = quick_3d(truth, 50, 6, sigma=0.3)
    res = calibrate([a, b], NOM, CalibrationOptions(folds=0))
    got = [d["sigma"][0] for d in res.summary["noise"]["datasets"]]
    assert got == pytest.approx([0.03, 0.3], rel=0.25)


@pytest.mark.parametrize("fraction", [0.05, 0.15])
def test_gross_outliers_are_left_out_and_listed(truth, fraction):
    clean, _ = quick_3d(truth, 60, 7, sigma=0.1)
    rng = np.random.default_rng(1)
    bad = np.sort(rng.choice(60, round(fraction * 60), replace=False))
    d = rng.normal(size=(bad.size, 3))
    P = clean.points.copy()
    P[bad] += d / np.linalg.norm(d, axis=1)[:, None] * rng.uniform(3, 10, bad.size)[:, None]
    dirty = dataclasses.replace(clean, points=P)
    res = calibrate([dirty], NOM, CalibrationOptions(folds=3))   # default loss, no σ column
    rows = sorted(o["row"] for o in res.summary["noise"]["outliers"])
    assert rows == (bad + 1).tolist()
    ref = calibrate([clean], NOM, CalibrationOptions(folds=0))
    assert heldout_rms(res, truth) <= 1.3 * heldout_rms(ref, truth)
    # cross-validation scores the inliers: near the noise, not the outliers' size
    assert res.summary["crossval"]["heldout"]["calibrated"]["rms"] < 0.3
    assert res.summary["noise"]["datasets"][0]["sigma"][0] == pytest.approx(0.1, rel=0.25)
    # and the user can keep every row
    kept = calibrate([dirty], NOM, CalibrationOptions(folds=0, reject_outliers=False))
    assert not kept.summary["noise"]["outliers"]
    assert heldout_rms(kept, truth) > 2 * heldout_rms(res, truth)


def test_leverages_sum_to_the_unknowns_the_data_carry(truth):
    ds, _ = quick_3d(truth, 40, 8, sigma=0.1)
    pb = CalibrationProblem(NOM, [_with_sigma(ds, 0.1)], use_prior=False,
                            free=np.isin(np.arange(41), [37, 38, 39]))  # the three offsets
    z = pb.initial()
    h = leverages(pb, z)
    assert h.shape == (pb.n_data,)
    assert np.all((h >= -1e-12) & (h <= 1 + 1e-12))
    # no prior rows: the trace of the hat matrix is the number of unknowns
    assert h.sum() == pytest.approx(pb.n_z, abs=1e-8)


def test_chi2_helpers_match_scipy_stats():
    from scipy.stats import chi2

    from spfinger.calib.noise import _chi2_ppf, _chi2_sf

    for q, k in ((0.999, 3), (5e-4, 150.5), (1 - 1e-5, 2)):
        assert _chi2_ppf(q, k) == pytest.approx(chi2.ppf(q, k), rel=1e-10)
    for x, k in ((7.3, 2), (0.5, 1), (200.0, 150.5)):
        assert _chi2_sf(x, k) == pytest.approx(chi2.sf(x, k), rel=1e-10)

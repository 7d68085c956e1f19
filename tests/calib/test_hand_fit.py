"""One fit of a whole hand: every finger's geometry and mount and the registration, from
one take of a hidden hand the fit never sees."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from spfinger.calib.errors import CalibrationError
from spfinger.calib.hand_fit import FingerSet, fit_hand, mount_rpy
from spfinger.calib.measurement import so3_exp, so3_log
from spfinger.hand import _rotation_rpy, load_hand, sim_fingers
from spfinger.sim.hand import draw_hand_truth, simulate_take

HANDS = Path(__file__).parents[2] / "datasets" / "hand"


@pytest.fixture(scope="module")
def session():
    hand = load_hand(HANDS / "hand.yaml")
    fingers = sim_fingers(hand)
    truth = draw_hand_truth(fingers, seed=11)
    take = simulate_take(truth, 50, sigma_mm=0.1, seed=3)
    held = simulate_take(truth, 200, sigma_mm=0.0, seed=4)
    sets = [FingerSet(f.name, f.mechanism, f.nominal, f.R, f.t, *take[f.name])
            for f in fingers]
    return hand, truth, sets, held, fit_hand(sets)


def _rms(e):
    return float(np.sqrt(np.mean(np.sum(e * e, 1))))


def test_one_fit_of_the_hand_is_each_finger_calibrated_alone(session):
    _hand, _truth, sets, held, fit = session
    for s in sets:
        M, P = held[s.name]
        alone = fit_hand([s], mount_tolerance=None)      # its registration is its frame
        together, single = _rms(fit.predict(s.name, M) - P), _rms(alone.predict(s.name, M) - P)
        assert together <= 1.1 * single, s.name
        assert together < 0.12          # from 0.1 mm noise: far below the drawing's errors
        nominal = _rms(FingerSet(s.name, s.mechanism, s.nominal, s.R, s.t, M, P).points
                       - (s.mechanism.build(s.nominal).tip_from_motors(M) @ s.R.T + s.t)
                       @ fit.R_reg.T - fit.t_reg)
        assert together < nominal / 5, s.name
        f = fit.finger(s.name)
        assert f.sigma_estimated and 0.07 < f.sigma_mm < 0.13


def test_the_mounts_land_on_their_truth_within_the_fits_sigma(session):
    _hand, truth, sets, _held, fit = session
    z = []
    for s in sets:
        f = fit.finger(s.name)
        R, t = truth.mounts[s.name]
        # the palm frame is the fit's own (fixed by the drawn mounts' consensus): compare the
        # truth seen through the fitted registration with the fit
        z.extend((f.t - t) / f.mount_sigma[:3])
        z.extend(so3_log(R.T @ f.R) / f.mount_sigma[3:])
        assert np.linalg.norm(f.t - t) < 2.0
    z = np.abs(z)
    assert z.max() < 3.5 and np.median(z) < 1.5, z.round(2)


def test_the_generic_fit_of_one_finger_matches_the_calibrate_pipeline(session):
    """The description-driven MAP fit of one finger against spfinger calibrate's own
    pipeline (identifiability, noise stage, staged fit) on the same points."""
    from spfinger.calib.datasets import Dataset
    from spfinger.calib.pipeline import CalibrationOptions, calibrate

    _hand, _truth, sets, held, _fit = session
    s = sets[1]
    M, P = held[s.name]
    ours = _rms(fit_hand([s], mount_tolerance=None).predict(s.name, M) - P)
    res = calibrate([Dataset("3d", s.motors, s.points, None, {}, "take", {}, "")], s.nominal,
                    CalibrationOptions(folds=0))
    b = res.problem.blocks[0]
    tips = res.problem.model_at(res.fit.z).tip_from_motors(M)
    theirs = _rms(b.model.predict(tips, res.fit.z[b.cols]) - P)
    assert ours <= 1.15 * theirs and theirs <= 1.15 * ours, (ours, theirs)


def test_points_in_the_palm_frame_fit_the_mounts_alone(session):
    _hand, truth, sets, _held, fit = session
    palm = [FingerSet(s.name, s.mechanism, s.nominal, s.R, s.t, s.motors,
                      (s.points - truth.t_reg) @ truth.R_reg, s.sigma) for s in sets[:2]]
    got = fit_hand(palm, palm_frame=True)
    assert got.reg_sigma is None
    for s in palm:
        f, R_t = got.finger(s.name), truth.mounts[s.name]
        assert np.all(np.abs(f.t - R_t[1]) < 4 * f.mount_sigma[:3])
        # a palm rigid body pins the mount: tighter than the registration-shared fit
        assert f.mount_sigma[:3].max() < fit.finger(s.name).mount_sigma[:3].max()


def test_a_take_paired_with_the_wrong_finger_is_refused(session):
    _hand, _truth, sets, _held, _fit = session
    a, b = sets[0], sets[2]
    swapped = [FingerSet(a.name, a.mechanism, a.nominal, a.R, a.t, a.motors, b.points),
               FingerSet(b.name, b.mechanism, b.nominal, b.R, b.t, b.motors, a.points)]
    with pytest.raises(CalibrationError, match="paired"):
        fit_hand(swapped)


def test_rotation_helpers_invert_each_other():
    rng = np.random.default_rng(1)
    for _ in range(20):
        rpy = rng.uniform(-80, 80, 3)
        np.testing.assert_allclose(mount_rpy(_rotation_rpy(list(rpy))), rpy, atol=1e-9)
        w = rng.normal(size=3)
        w *= rng.uniform(0, math.pi * 0.95) / np.linalg.norm(w)
        np.testing.assert_allclose(so3_log(so3_exp(w)), w, atol=1e-9)


def test_markers_off_the_tips_are_fitted_as_markers_and_the_tips_recovered():
    """A marker 4 mm off each tip (placed within 0.05 mm of its CAD offset): stated in the
    parameter files, the fit follows the markers and gives back the tips; not stated, the
    tips are off by the offset."""
    from spfinger.kinematics.sections import Marker

    hand = load_hand(HANDS / "variants.yaml")
    rng = np.random.default_rng(8)
    cad = {"flexor": np.array([0.0, 3.0, 2.5]), "thumb": np.array([1.0, -3.5, 1.5])}
    placed = {n: v + rng.normal(0, 0.05, 3) for n, v in cad.items()}
    fingers = sim_fingers(hand)
    truth = draw_hand_truth(fingers, seed=12)
    take = simulate_take(truth, 60, sigma_mm=0.1, seed=5, markers=placed)
    held = simulate_take(truth, 200, sigma_mm=0.0, seed=6)          # the true tips
    held_markers = simulate_take(truth, 200, sigma_mm=0.0, seed=6, markers=placed)

    def fit(with_marker):
        sets = []
        for f in fingers:
            nominal = f.nominal
            if with_marker:
                nominal = nominal.replace(extra={**nominal.extra, "marker": Marker(
                    cad[f.name], 0.05).to_dict()})
            sets.append(FingerSet(f.name, f.mechanism, nominal, f.R, f.t, *take[f.name]))
        return fit_hand(sets)

    stated, ignored = fit(True), fit(False)
    for f in fingers:
        M, tips = held[f.name]
        _, marks = held_markers[f.name]
        # the measured points, as the device sees them, either way
        assert _rms(stated.predict(f.name, M) - marks) < 0.12
        # the tips: through the calibrated (tip) parameters and the fitted frames
        ff = stated.finger(f.name)
        X = f.mechanism.build(ff.calibrated_params()).tip_from_motors(M)
        got = (X @ ff.R.T + ff.t) @ stated.R_reg.T + stated.t_reg
        assert _rms(got - tips) < 0.3, f.name
        fi = ignored.finger(f.name)
        X = f.mechanism.build(fi.calibrated_params()).tip_from_motors(M)
        off = (X @ fi.R.T + fi.t) @ ignored.R_reg.T + ignored.t_reg
        assert _rms(off - tips) > 2.0, f.name


def test_a_stated_sigma_is_a_floor_not_the_truth(session):
    """A take stating a tracker's window σ (0.007 mm) for points 0.1 mm off: the fit uses
    what the residuals show, and fits as the take without a σ column; a stated σ above
    the residuals' is kept."""
    _hand, _truth, sets, _held, _fit = session
    s = sets[0]
    small = FingerSet(s.name, s.mechanism, s.nominal, s.R, s.t, s.motors, s.points, 0.007)
    big = FingerSet(s.name, s.mechanism, s.nominal, s.R, s.t, s.motors, s.points, 0.3)
    got_small, got_big = (fit_hand([x], mount_tolerance=None).finger(s.name)
                          for x in (small, big))
    alone = fit_hand([s], mount_tolerance=None).finger(s.name)
    assert got_small.sigma_estimated and got_small.sigma_mm == pytest.approx(
        alone.sigma_mm, rel=0.02)
    assert not got_big.sigma_estimated and got_big.sigma_mm == 0.3

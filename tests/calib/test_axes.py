"""Stage "axes": tilted joint axes identified when the data show them, not otherwise."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.calib.report import summary_table
from spfinger.calib.solve import log_evidence
from spfinger.kinematics import FingerModel, load_params, nominal_params, save_params
from spfinger.kinematics.params import PARAM_NAMES, SCHEMA_TILTED
from spfinger.sim.axes import AxisTilts
from spfinger.sim.truth import draw_truth
from tests.calib.helpers import heldout_rms, quick_3d

NOM = nominal_params()
TRUTH = draw_truth(seed=104)
TILTS = AxisTilts.draw(math.radians(1.0), np.random.default_rng(1004))


def _given(ds, sigma=0.1):
    return dataclasses.replace(ds, sigma=np.full(len(ds), sigma))


@pytest.fixture(scope="module")
def tilted_fits():
    ds = _given(quick_3d(TRUTH, 60, 1, tilts=TILTS)[0])
    return {mode: calibrate([ds], NOM, CalibrationOptions(folds=0, axes=mode))
            for mode in ("auto", "drawn")}


@pytest.fixture(scope="module")
def untilted_fits():
    ds = _given(quick_3d(TRUTH, 60, 1)[0])
    return {mode: calibrate([ds], NOM, CalibrationOptions(folds=0, axes=mode))
            for mode in ("auto", "drawn", "fit")}


def test_tilted_axes_are_found_and_bring_the_error_back(tilted_fits, untilted_fits):
    auto, drawn = tilted_fits["auto"], tilted_fits["drawn"]
    axes = auto.summary["axes"]
    assert axes["tilted"] and axes["log_bayes_factor"] > 1.0
    err = heldout_rms(auto, TRUTH, tilts=TILTS)
    base = heldout_rms(untilted_fits["drawn"], TRUTH)      # the same fit, untilted truth
    assert err <= 1.15 * base, (err, base)
    assert heldout_rms(drawn, TRUTH, tilts=TILTS) > 1.8 * base   # what the drawing costs
    # the tilts as identified: the four flexion axes near their 1°, the abduction near 0
    by = {t["joint"]: t for t in axes["tilts"]}
    for j in ("q2", "q3"):
        assert abs(by[j]["tilt_deg"] - 1.0) < 3 * by[j]["sigma_deg"] + 0.15, by[j]
    assert by["q1"]["tilt_deg"] < 3 * by["q1"]["sigma_deg"] + 0.1
    assert axes["tip_change_mm"]["rms"] > 0.05
    text = summary_table(auto.summary)
    assert "joint axes: TILTED" in text and "q2 " in text and "± " in text


def test_a_finger_as_drawn_keeps_its_axes_and_loses_nothing(untilted_fits):
    auto, drawn, fit = (untilted_fits[m] for m in ("auto", "drawn", "fit"))
    assert not auto.summary["axes"]["tilted"]
    assert auto.summary["axes"]["log_bayes_factor"] < 1.0
    np.testing.assert_allclose(auto.fit.z, drawn.fit.z)
    assert "axes" not in auto.params.extra
    # fitting the tilts anyway costs accuracy on such a finger: why they are only candidates
    assert heldout_rms(fit, TRUTH) > heldout_rms(drawn, TRUTH)
    assert "joint axes: as drawn" in summary_table(auto.summary)


def test_the_calibrated_file_carries_the_tilts(tilted_fits, tmp_path):
    res = tilted_fits["auto"]
    save_params(res.params, tmp_path / "cal.json")
    back = load_params(tmp_path / "cal.json")
    assert back.to_dict()["schema"] == SCHEMA_TILTED
    # the file's finger is the fit's: same tips at the measured poses
    M = res.problem.blocks[0].dataset.motors
    np.testing.assert_allclose(FingerModel(back).tip_from_motors(M),
                               res.problem.model_at(res.fit.z).tip_from_motors(M), atol=1e-9)
    names = back.extra["covariance"]["names"]
    assert "tilt_q2_a" in names and "tilt_q2_b" in names
    # compare shows the axes moving, in degrees, beside the tilt parameters in σ units
    from spfinger.calib.compare import compare_params, compare_table

    cmp = compare_params(tilted_fits["drawn"].params, back, samples=500)
    q2 = next(r for r in cmp.axes if r["joint"] == "q2")
    assert q2["a_deg"] == 0.0 and 0.5 < q2["b_deg"] < 1.5
    assert q2["between_deg"] == pytest.approx(q2["b_deg"], abs=1e-9)
    assert "joint axes (tilt from the drawing" in compare_table(cmp)
    assert any(r["name"] == "tilt_q2_a" and r["z"] is not None for r in cmp.params)


def test_inconclusive_evidence_is_settled_on_held_out_data():
    """A truth whose tilts the drawn fit absorbs on its training poses but predicts the
    rest worse: the Bayes factor is inconclusive (−2.8), the cross-validation of both
    models says yes, and the tilts bring the error back."""
    truth = draw_truth(seed=108)
    tilts = AxisTilts.draw(math.radians(0.5), np.random.default_rng(1008))
    ds = _given(quick_3d(truth, 60, 1, tilts=tilts)[0])
    res = calibrate([ds], NOM, CalibrationOptions(folds=5))
    axes = res.summary["axes"]
    assert -12 < axes["log_bayes_factor"] < 1 and axes["tilted"], axes
    assert "held out" in axes["note"] and "kept" in axes["note"]
    drawn = calibrate([ds], NOM, CalibrationOptions(folds=0, axes="drawn"))
    # 0.066 against 0.075 mm in this draw
    assert heldout_rms(res, truth, tilts=tilts) < 0.92 * heldout_rms(drawn, truth, tilts=tilts)


def test_tilts_that_only_absorb_drive_effects_are_not_kept():
    """The shipped data (an untilted truth, every drive effect on): fitted tilts edge
    ahead in cross-validation by under 2 %, by absorbing unmodelled play, yet predict the
    true finger worse; the stage keeps the drawn axes."""
    from spfinger.calib.datasets import load_dataset
    from spfinger.datasets import shipped_dataset

    ds = load_dataset(shipped_dataset("static_3d.csv"), limits=NOM.limits)
    res = calibrate([ds], NOM, CalibrationOptions(folds=5))
    axes = res.summary["axes"]
    assert not axes["tilted"] and "not enough" in axes["note"], axes
    assert "axes" not in res.params.extra


def test_the_screen_predicts_the_fitted_evidence(tilted_fits):
    """The Gauss–Newton prediction the stage screens with lands near the evidence at the
    tilted model's optimum (the tilts enter nearly linearly at a degree)."""
    from spfinger.calib.axes import tilt_mask

    res = tilted_fits["auto"]
    pb = res.problem
    drawn = pb.with_candidates(pb.candidates & ~tilt_mask(),
                               free=pb.free & ~tilt_mask())
    z0 = pb.z_in(drawn, res.fit.z)
    back = drawn.z_in(pb, z0)                     # the fit with its tilts zeroed
    predicted = log_evidence(pb, back, profile_noise=True, step=True)
    fitted = log_evidence(pb, res.fit.z, profile_noise=True)
    assert predicted == pytest.approx(fitted, abs=3.0)
    assert PARAM_NAMES.index("tilt_q2_a") in pb.free_idx


def test_a_tilted_calibration_refits_with_its_tilts(tilted_fits):
    """A nominal that tilts its axes already (refitting a calibration that found tilts):
    the tilts are candidates from the start, fitted with the rest and reported."""
    res = tilted_fits["auto"]
    ds = res.problem.blocks[0].dataset
    again = calibrate([ds], res.params, CalibrationOptions(folds=0))
    axes = again.summary["axes"]
    assert axes["tilted"] and "tilted already" in axes["note"]
    assert {t["joint"] for t in axes["tilts"]} >= {"q2", "q3"}
    assert again.params.axes_tilted
    with pytest.raises(Exception, match="--axes"):
        calibrate([ds], NOM, CalibrationOptions(folds=0, axes="tilted"))


def test_a_fitted_tilt_stays_where_the_file_can_state_it(tmp_path):
    """The parameter file states each tilt angle within ±0.2 rad: the fit's bounds on a
    tilt are clipped there, so whatever it returns can be written and read back (a truth
    tilted 0.25 rad, a prior wide enough to follow it)."""
    from spfinger.calib.priors import Priors
    from spfinger.calib.problem import CalibrationProblem
    from spfinger.calib.solve import identify
    from spfinger.kinematics.params import N_PARAMS, TILT_INDEX
    from spfinger.kinematics.sections import MAX_TILT

    angles = np.zeros((5, 2))
    angles[1] = 0.25, 0.0                                  # q2, beyond what a file states
    ds = _given(quick_3d(TRUTH, 60, 1, tilts=AxisTilts(angles))[0])
    start = NOM.to_vector()
    start[TILT_INDEX + 2] = 0.15
    free = np.ones(N_PARAMS, bool)
    pb = CalibrationProblem(NOM.with_vector(start), [ds], free,
                            Priors.default().with_axis_tolerance(0.5),
                            candidates=np.ones(N_PARAMS, bool))
    fit = identify(pb, max_rms_sigma=None, partial=True)
    p = pb.params_at(fit.z)
    assert p.to_vector()[TILT_INDEX + 2] == pytest.approx(MAX_TILT, abs=1e-6)   # held there
    save_params(p, tmp_path / "edge.json")
    assert load_params(tmp_path / "edge.json").axis_angles[1, 0] == pytest.approx(MAX_TILT)

"""The measured point is a marker on the distal link, not the fingertip.

The data come from a truth whose marker sits at the CAD offset plus a placement error the
calibration never sees; the calibration is told the CAD offset and its tolerance.
"""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.kinematics import FingerModel, load_params, nominal_params, save_params
from spfinger.kinematics.errors import ParameterError
from spfinger.kinematics.sections import Marker, marker_as_tip, parse_section, section_of
from spfinger.sim.truth import draw_truth
from tests.calib.helpers import heldout_rms, quick_3d

CAD = np.array([0.0, 3.0, 2.0])        # mm from the tip, the distal link's frame
TOL = 0.1


def _with_marker(params, offset, tol):
    return params.replace(extra={**params.extra, "marker": Marker(
        np.asarray(offset, float), tol).to_dict()})


def _marked(truth, offset):
    return truth.replace(vectors={**truth.vectors, "GI": truth.vectors["GI"] + offset})


def _tip_rms(res, truth, n=300, seed=99):
    """RMS (mm) of the calibrated fingertip (the written parameters) against the true
    fingertip at held-out poses, both in the device frame."""
    held, true = quick_3d(truth, n, seed, sigma=0.0)
    b = res.problem.blocks[0]
    tip = FingerModel(res.params).tip_from_motors(held.motors)
    pred = b.model.predict(tip, res.fit.z[b.cols])
    return float(np.sqrt(np.mean(np.sum((pred - true) ** 2, 1))))


@pytest.fixture(scope="module")
def fits():
    truth = draw_truth(seed=7)
    error = np.random.default_rng(5).normal(0.0, TOL, 3)     # where the marker really is
    marked = _marked(truth, CAD + error)
    data, _ = quick_3d(marked, 60, 1, sigma=0.05)
    clean, _ = quick_3d(truth, 60, 1, sigma=0.05)
    opts = CalibrationOptions(folds=0)
    return {"truth": truth, "marked": marked, "error": error,
            "marker": calibrate([data], _with_marker(nominal_params(), CAD, TOL), opts),
            "unaware": calibrate([data], nominal_params(), opts),
            "clean": calibrate([clean], nominal_params(), opts)}


def test_the_marker_is_fitted_as_well_as_an_effect_free_tip(fits):
    assert heldout_rms(fits["marker"], fits["marked"]) <= 1.2 * heldout_rms(
        fits["clean"], fits["truth"])


def test_the_tip_is_the_marker_less_the_offset_within_its_placement(fits):
    clean = _tip_rms(fits["clean"], fits["truth"])
    tip = _tip_rms(fits["marker"], fits["truth"])
    placed = float(np.linalg.norm(fits["error"]))        # the marker's placement error
    assert tip <= placed + 2 * clean, (tip, placed, clean)
    # unaware of the marker, the "tip" is the marker: off by the whole offset
    assert _tip_rms(fits["unaware"], fits["truth"]) > 0.9 * float(np.linalg.norm(CAD))


def test_the_tips_sigma_carries_the_placement_tolerance(fits):
    s = fits["marker"].summary
    mk, ws = s["marker"], s["workspace"]
    assert mk["tip_sigma_median_mm"] == pytest.approx(
        np.sqrt(ws["tip_sigma_median_mm"] ** 2 + 3 * TOL ** 2))
    assert mk["tip_sigma_median_mm"] > 2 * ws["tip_sigma_median_mm"]
    assert any("placement" in w for w in mk["warnings"])
    cov = fits["marker"].params.extra["covariance"]
    clean = fits["clean"].params.extra["covariance"]
    # every fitted component of the tip's GI carries the placement's variance on top of
    # what the data leave (about the effect-free fit's; those held at nominal are the
    # marker's CAD point less the offset, exactly as drawn)
    free = [n for n in ("GIx", "GIy", "GIz") if n in cov["names"] and n in clean["names"]]
    assert free
    for n in free:
        k, j = cov["names"].index(n), clean["names"].index(n)
        assert cov["matrix"][k][k] >= TOL ** 2 + 0.5 * clean["matrix"][j][j]


def test_the_written_file_drives_the_tip_and_keeps_the_marker(fits, tmp_path):
    res = fits["marker"]
    save_params(res.params, tmp_path / "cal.json")
    back = load_params(tmp_path / "cal.json")
    mk = section_of(back, Marker)
    assert mk is not None and np.allclose(mk.offset, CAD) and mk.tolerance == TOL
    # the marker's point of the written file is the fitted point
    fitted = res.problem.params_at(res.fit.z).vectors["GI"]
    assert np.allclose(marker_as_tip(back).vectors["GI"], fitted)
    assert np.allclose(back.vectors["GI"], fitted - CAD)


def test_a_malformed_marker_section_is_named():
    with pytest.raises(ParameterError, match=r"marker\.offset_mm"):
        parse_section(Marker, {"offset_mm": [1, 2]})
    with pytest.raises(ParameterError, match=r"marker\.tolerance_mm"):
        parse_section(Marker, {"offset_mm": [1, 2, 3], "tolerance_mm": -1})

"""DataFrames of a calibration: per-pose residuals, the parameter table, a comparison."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from spfinger.calib.compare import compare_params
from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.kinematics import FingerModel, nominal_params
from spfinger.kinematics.params import PARAM_NAMES
from spfinger.sim.truth import draw_truth
from tests.calib.helpers import quick_3d

TRUTH = draw_truth(seed=12)


@pytest.fixture(scope="module")
def result():
    data, _ = quick_3d(TRUTH, 60, seed=4, sigma=0.05)
    # two gross outliers the fit must leave out and the frame must flag
    data.points[7] += [3.0, 0.0, 0.0]
    data.points[31] += [0.0, -4.0, 2.0]
    return calibrate([data], nominal_params(), CalibrationOptions(folds=0))


def test_residual_frame_rows_columns_and_outliers(result):
    frame = result.to_frame()
    assert isinstance(frame, pd.DataFrame) and len(frame) == 60
    for col in ("dataset", "row", "line", "m1", "m2", "m3", "measured_x", "predicted_z",
                "residual_y", "residual_mm", "outlier"):
        assert col in frame.columns
    assert frame["row"].tolist() == list(range(1, 61))
    assert set(frame.loc[frame["outlier"], "row"]) == {8, 32}
    assert frame["outlier"].sum() == len(result.summary["noise"]["outliers"])
    # the inliers are fitted to about the noise; the outliers stick out by millimetres
    inl = frame[~frame["outlier"]]
    assert inl["residual_mm"].max() < 0.4
    assert frame.loc[frame["row"] == 8, "residual_mm"].item() > 2.5


def test_residual_frame_predictions_are_the_calibrated_files_fk(result):
    """Predicted points recomputed from the written parameter file alone (its FK and its
    registration), not from the fit's internals."""
    frame = result.to_frame()
    params = result.params
    tips = FingerModel(params).tip_from_motors(frame[["m1", "m2", "m3"]].to_numpy())
    pred = params.registration.apply(tips)
    np.testing.assert_allclose(frame[["predicted_x", "predicted_y", "predicted_z"]], pred,
                               atol=1e-6)
    r = frame[["predicted_x", "predicted_y", "predicted_z"]].to_numpy() - \
        frame[["measured_x", "measured_y", "measured_z"]].to_numpy()
    np.testing.assert_allclose(frame[["residual_x", "residual_y", "residual_z"]], r,
                               atol=1e-9)


def test_params_table(result):
    table = result.params_table()
    assert list(table.index) == list(PARAM_NAMES)
    np.testing.assert_allclose(table["value"], result.params.to_vector())
    free = table[table["status"] == "free"]
    fixed = table[table["status"] == "fixed"]
    assert len(free) == len(result.summary["corrections"]) > 10 and len(fixed) > 0
    assert (free["sigma"] > 0).all() and (fixed["sigma"] == 0).all()
    # the nominal column is the nominal file's; the correction what the fit moved
    np.testing.assert_allclose(table["nominal"], nominal_params().to_vector(), atol=1e-9)
    np.testing.assert_allclose(table["correction"], table["value"] - table["nominal"])
    assert (fixed["correction"] == 0).all()
    assert table.loc["l2", "unit"] == "mm" and table.loc["o1", "unit"] == "rad"


def test_compare_frame(result):
    cmp = compare_params(nominal_params(), result.params, samples=500)
    frame = cmp.to_frame()
    assert set(frame.columns) >= {"unit", "a", "b", "change", "sigma", "z"}
    assert frame.loc["l2", "change"] == pytest.approx(
        result.params.lengths["l2"] - nominal_params().lengths["l2"])
    # the nominal file has no covariance, the calibrated one has: σ is there for the
    # fitted parameters and NaN (not None) for the rest
    assert frame["sigma"].notna().any() and frame["sigma"].dtype.kind == "f"
    assert frame.attrs["tip"]["max_mm"] == pytest.approx(cmp.tip["max_mm"])

"""Convergence from a nominal far from the finger: the zeros first, priors widened when the
data contradict them, poses past loop locks on the way."""

from __future__ import annotations

import pytest

from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.kinematics import nominal_params
from spfinger.sim.truth import draw_truth, far_nominal
from tests.calib.helpers import heldout_rms, quick_3d

NOM = nominal_params()


@pytest.fixture(scope="module")
def truth():
    return draw_truth(seed=61)


def test_far_nominal_converges_near_the_close_one(truth):
    ds, _ = quick_3d(truth, 60, 1, sigma=0.1)
    close = calibrate([ds], NOM, CalibrationOptions(folds=0))
    far = calibrate([ds], far_nominal(5), CalibrationOptions(folds=0))
    # a plain fit from there ends 5–17× worse (bounds at 10 tolerances, the prior's pull)
    assert heldout_rms(far, truth) <= 1.3 * heldout_rms(close, truth)
    assert far.summary["fit"]["prior_scale"] > 1
    assert any("widened" in w for w in far.summary["fit"]["warnings"])
    # a nominal that matches its tolerances keeps them
    assert close.summary["fit"]["prior_scale"] == 1
    assert not any("widened" in w for w in close.summary["fit"]["warnings"])

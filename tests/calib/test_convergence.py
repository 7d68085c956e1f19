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
    # a plain fit from there ends 5–17× worse (bounds at 10 tolerances, the prior's pull);
    # widened all together it ended 1.2–1.25× on some truths, per group 1.005× here
    assert heldout_rms(far, truth) <= 1.1 * heldout_rms(close, truth)
    assert far.summary["fit"]["prior_scale"] > 1
    # every rod of that drawing is 2 mm off: the rods' group is widened the most
    widened = far.summary["fit"]["prior_widened"]
    assert max(widened, key=widened.get) == "rods" and "palm" not in widened, widened
    assert any("widened (" in w and "rods ×" in w for w in far.summary["fit"]["warnings"])
    # a nominal that matches its tolerances keeps them
    assert close.summary["fit"]["prior_scale"] == 1
    assert not any("widened" in w for w in close.summary["fit"]["warnings"])


def test_a_nominal_that_cannot_close_a_measured_pose_still_calibrates():
    """The registration-only baseline lives at the nominal: a far nominal whose loop 2
    cannot close an extreme measured pose used to fail the whole calibration there; the
    baseline now counts that pose apart and the calibration goes on."""
    from spfinger.kinematics import FingerModel

    truth = draw_truth(seed=101)
    ds, _ = quick_3d(truth, 60, 1, sigma=0.1)
    nominal = far_nominal(1)
    ev = FingerModel(nominal).evaluate(ds.motors, on_fail="mask")
    assert (ev.failed_loop > 0).any()                  # the case: a pose the nominal locks
    res = calibrate([ds], nominal, CalibrationOptions(folds=0))
    close = calibrate([ds], NOM, CalibrationOptions(folds=0))
    assert heldout_rms(res, truth) <= 1.2 * heldout_rms(close, truth)
    base = res.summary["train"]["registration_only"]
    assert base.get("unclosable", 0) >= 1


@pytest.mark.parametrize("far", [True, False])
def test_a_round_after_a_widening_also_fits_afresh_and_keeps_the_better(truth, far,
                                                                         monkeypatch):
    """The noise stage's later rounds start where the last one ended; after a round that
    widened the priors (the nominal far off) such a warm start once held a basin the
    first round had chosen on a σ it did not know yet (37× the close-nominal error): those
    rounds also fit afresh from the nominal and keep the better evidence. A round after
    one that kept the tolerances does not pay for that."""
    from spfinger.calib.pipeline import _RowFitter
    from spfinger.calib.problem import CalibrationProblem
    from spfinger.calib.solve import log_evidence

    ds, _ = quick_3d(truth, 60, 1, sigma=0.1)
    nominal = far_nominal(5) if far else NOM
    rows = _RowFitter(CalibrationProblem(nominal, [ds]), CalibrationOptions(folds=0), None)
    first = rows.fit([ds], None)
    assert (rows.scale > 1) == far
    fresh_fits = []
    fresh = rows._fresh
    monkeypatch.setattr(rows, "_fresh", lambda *a: fresh_fits.append(fresh(*a)) or
                        fresh_fits[-1])
    kept = rows.fit([ds], first)
    assert len(fresh_fits) == (1 if far else 0)
    if far:
        # the kept fit is the one with the better evidence of the two
        warm_e = log_evidence(*kept, profile_noise=True)
        fresh_e = log_evidence(*fresh_fits[0], profile_noise=True)
        assert warm_e >= fresh_e or kept is fresh_fits[0]

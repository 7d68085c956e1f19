"""The problem's forward passes: the compiled batch path and the numpy model agree, and a
pose a trial geometry cannot close is treated as the numpy model treats it."""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.calib.pipeline import CalibrationOptions, calibrate
from spfinger.calib.problem import CalibrationProblem
from spfinger.kinematics import LoopClosureError, nominal_params
from spfinger.kinematics import compiled as compiled_mod
from spfinger.sim.truth import draw_truth
from tests.calib.helpers import make_3d, quick_3d

NOM = nominal_params()


@pytest.fixture(scope="module")
def problem():
    train, _ = make_3d(draw_truth(seed=41), 40, 2)
    pb = CalibrationProblem(NOM, [train])
    if pb._batch() is None:  # pragma: no cover - machines without cc
        pytest.skip("no compiled batch path here")
    return pb


def _poses_some_locked(pb):
    lim = pb.nominal.limits
    rng = np.random.default_rng(3)
    mid, half = lim.mean(axis=1), 1.5 * (lim[:, 1] - lim[:, 0])
    M = mid + rng.uniform(-1, 1, (300, 3)) * half
    failed = pb.model_at(pb.initial()).evaluate(M, on_fail="mask").failed_loop > 0
    assert 10 < failed.sum() < 290
    return M, failed


def test_forward_is_the_numpy_model_where_every_pose_closes(problem):
    z = problem.initial() + 1e-3
    finger = problem.finger_at(z)
    M = problem.blocks[0].dataset.motors
    cols = problem.free_idx[:7]
    tip, dp, dm = finger.forward(M, param_cols=cols, motor_jacobian=True)
    ev = problem.model_at(z).evaluate(M, param_jacobian=cols, motor_jacobian=True)
    np.testing.assert_allclose(tip, ev.tip, atol=1e-10)
    np.testing.assert_allclose(dp, ev.d_tip_d_params, atol=1e-9)
    np.testing.assert_allclose(dm, ev.d_tip_d_motors, atol=1e-9)


@pytest.mark.parametrize("jacobians", [False, True])
def test_a_locked_pose_is_clamped_masked_or_raised_as_the_numpy_model_does(problem, jacobians):
    z = problem.initial()
    finger = problem.finger_at(z)
    model = problem.model_at(z)
    M, failed = _poses_some_locked(problem)
    cols = problem.free_idx if jacobians else None
    clamp = finger.forward(M, param_cols=cols, motor_jacobian=jacobians, on_fail="clamp")
    ev = model.evaluate(M, param_jacobian=False if cols is None else cols,
                        motor_jacobian=jacobians, on_fail="clamp")
    assert np.isfinite(clamp[0]).all()
    np.testing.assert_allclose(clamp[0], ev.tip, atol=1e-10)
    if jacobians:
        np.testing.assert_allclose(clamp[1], ev.d_tip_d_params, atol=1e-9)
    masked = finger.forward(M, param_cols=cols, motor_jacobian=jacobians, on_fail="mask")[0]
    np.testing.assert_array_equal(np.isnan(masked).any(axis=1), failed)
    with pytest.raises(LoopClosureError):
        finger.forward(M, param_cols=cols, motor_jacobian=jacobians)


def test_the_calibration_is_the_same_without_a_compiler(monkeypatch):
    truth = draw_truth(seed=42)
    train, _ = make_3d(truth, 40, 4)
    held, _ = quick_3d(truth, 100, 5, sigma=0.0)
    opts = CalibrationOptions(folds=0)
    fast = calibrate([train], NOM, opts)
    monkeypatch.setenv("SPFINGER_COMPILE", "0")
    monkeypatch.setattr(compiled_mod, "_BATCH", {})
    slow = calibrate([train], NOM, opts)
    assert slow.problem._batch() is None
    assert fast.problem._batch() is not None
    # the same fit to rounding: the predictions at poses neither saw, and the residuals
    pred = [r.problem.finger_at(r.fit.z).forward(held.motors)[0] for r in (fast, slow)]
    assert np.max(np.abs(pred[0] - pred[1])) < 1e-4
    assert fast.fit.data_rms_sigma == pytest.approx(slow.fit.data_rms_sigma, rel=1e-6)

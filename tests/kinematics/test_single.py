"""The one-pose maps in plain floats against the batched model (an independent code path)."""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.kinematics import FingerModel, LoopClosureError, UnreachableError
from spfinger.sim.truth import draw_truth
from tests.conftest import box_samples


@pytest.fixture(scope="module", params=["nominal", "perturbed", "drawn truth"])
def finger(request, nominal_model, perturbed_model) -> FingerModel:
    if request.param == "drawn truth":
        return FingerModel(draw_truth(seed=321))
    return nominal_model if request.param == "nominal" else perturbed_model


def _closing(model: FingerModel, n: int, seed: int) -> np.ndarray:
    M = box_samples(model, n, seed=seed)
    return M[model.evaluate(M, on_fail="mask").failed_loop == 0]


def test_forward_maps_match_the_batched_model(finger):
    one = finger.one_pose
    M = _closing(finger, 120, seed=3)
    ev = finger.evaluate(M)
    for m, q, x in zip(M, ev.joints, ev.tip, strict=True):
        np.testing.assert_allclose(one.joints_from_motors(m), q, atol=1e-12)
        np.testing.assert_allclose(one.tip_from_motors(m), x, atol=1e-10)
        np.testing.assert_allclose(one.motors_from_joints(q), m, atol=1e-10)


def test_inverse_matches_the_batched_model_and_round_trips(finger):
    one = finger.one_pose
    X = finger.tip_from_motors(_closing(finger, 120, seed=4))
    Q = finger.joints_from_tip(X)
    M = finger.motors_from_tip(X, check_limits=False)
    for x, q, m in zip(X, Q, M, strict=True):
        np.testing.assert_allclose(one.joints_from_tip(x), q, atol=1e-9)
        m_one = one.motors_from_tip(x, check_limits=False)
        np.testing.assert_allclose(m_one, m, atol=1e-9)
        np.testing.assert_allclose(one.tip_from_motors(m_one), x, atol=1e-9)


def test_failures_are_named_like_the_batched_model(nominal_model):
    one = nominal_model.one_pose
    with pytest.raises(LoopClosureError, match="loop 1") as exc:
        one.joints_from_motors([0.0, 40.0, 0.0])
    with pytest.raises(LoopClosureError) as ref:
        nominal_model.evaluate([0.0, 40.0, 0.0])
    assert exc.value.gap_mm == pytest.approx(ref.value.gap_mm, abs=1e-9)
    with pytest.raises(UnreachableError, match="outside the workspace"):
        one.joints_from_tip([0.0, 0.0, 500.0])
    far = nominal_model.tip_from_motors(nominal_model.params.limits[:, 1])
    lim = nominal_model.params.limits
    tight = FingerModel(nominal_model.params.replace(
        limits=np.column_stack([lim[:, 0], lim[:, 1] - 0.1])))
    with pytest.raises(UnreachableError, match="outside the motor limits"):
        tight.one_pose.motors_from_tip(far)


def _line(model: FingerModel, seed: int) -> tuple[np.ndarray, np.ndarray]:
    a, b = _closing(model, 40, seed)[-2:]
    return model.joints_from_motors(a), model.joints_from_motors(b)


def test_joint_line_matches_q2m_and_its_rates_finite_differences(finger):
    one = finger.one_pose
    for seed in range(5):
        qa, qb = _line(finger, 40 + seed)
        s = np.linspace(0.0, 1.0, 37)[:, None]
        np.testing.assert_allclose(one.motors_on_joint_line(qa, qb, 36),
                                   finger.motors_from_joints(qa + s * (qb - qa)), atol=1e-10)
        h = 1e-6
        rates = one.motor_rates_on_joint_line(qa, qb, 8)
        for k in range(1, 8):
            sk = k / 8
            fd = (finger.motors_from_joints(qa + (sk + h) * (qb - qa))
                  - finger.motors_from_joints(qa + (sk - h) * (qb - qa))) / (2 * h)
            np.testing.assert_allclose(rates[k], fd, rtol=1e-6, atol=1e-6)


def test_joint_line_that_leaves_the_rods_reach_raises(nominal_model):
    # the shipped rods reach every slider position the joints ask for, so shorten them in
    # a copy of the one-pose maps: 1 mm rods cannot reach their slider axes anywhere
    from spfinger.kinematics.single import SinglePose

    one = SinglePose(nominal_model)
    one._rods_L2 = np.ones_like(one._rods_L2)
    qa, qb = _line(nominal_model, 1)
    with pytest.raises(LoopClosureError, match="loop 1 cannot close at pose 0"):
        one.motors_on_joint_line(qa, qb, 20)
    with pytest.raises(LoopClosureError, match="joint line"):
        one.motor_rates_on_joint_line(qa, qb, 20)

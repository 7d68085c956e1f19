"""The CasADi model agrees with the numpy model, Jacobians by AD included."""

from __future__ import annotations

import numpy as np

from spfinger.kinematics import symbolic
from tests.conftest import box_samples


def test_casadi_matches_numpy(model):
    f = symbolic.fk_function(model.branches)
    M = box_samples(model, 30, seed=11)
    ev = model.evaluate(M, motor_jacobian=True, param_jacobian=True)
    for i, m in enumerate(M):
        X, Q, J, D = (np.array(v) for v in f(m, model.p))
        np.testing.assert_allclose(X.ravel(), ev.tip[i], atol=1e-10)
        np.testing.assert_allclose(Q.ravel(), ev.joints[i], atol=1e-12)
        assert np.max(np.abs(J - ev.d_tip_d_motors[i])) <= 1e-7 * np.max(np.abs(J))
        assert np.max(np.abs(D - ev.d_tip_d_params[i])) <= 1e-7 * np.max(np.abs(D))


def test_folded_parameter_function(model):
    g = symbolic.fk_jacobian_function(model.p, model.branches)
    m = box_samples(model, 1, seed=12)[-1]
    X, J = (np.array(v) for v in g(m))
    np.testing.assert_allclose(X.ravel(), model.tip_from_motors(m), atol=1e-10)
    np.testing.assert_allclose(J, model.jacobian_tip_motors(m), atol=1e-9)

"""Measurement models: closed-form starts recover known transforms; Jacobians are exact."""

from __future__ import annotations

import numpy as np

from spfinger.calib.measurement import Camera, Rigid, kabsch, so3_exp, umeyama_2d


def test_kabsch_and_umeyama_recover_transforms():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(20, 3)) * 30
    R = so3_exp(np.array([0.3, -0.2, 0.5]))
    t = np.array([10.0, -5.0, 3.0])
    R2, t2 = kabsch(A, A @ R.T + t)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(t2, t, atol=1e-10)
    a = A[:, :2]
    phi, k = 0.4, 7.5
    Rm = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    p2, k2, c2 = umeyama_2d(a, k * a @ Rm.T + [3.0, 4.0])
    assert abs(p2 - phi) < 1e-12 and abs(k2 - k) < 1e-12
    np.testing.assert_allclose(c2, [3.0, 4.0], atol=1e-10)


def _fd(model, X, x, h=1e-6):
    dX = np.stack([(model.predict(X + h * e, x) - model.predict(X - h * e, x)) / (2 * h)
                   for e in np.eye(3)], axis=2)
    dx = np.stack([(model.predict(X, x + h * e) - model.predict(X, x - h * e)) / (2 * h)
                   for e in np.eye(x.size)], axis=2)
    return dX, dx


def test_jacobians_exact_away_from_the_start():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(10, 3)) * 40
    for model in (Rigid(), Camera("flexion", 10.0, 0.2), Camera("abduction", 9.0, 0.2)):
        model.R0 = so3_exp(np.array([0.1, 0.2, -0.3]))
        x = rng.normal(size=model.n_params) * 0.1
        if isinstance(model, Camera):
            x[3] = 10.0
        dX, dx = model.jacobians(X, x)
        fX, fx = _fd(model, X, x)
        np.testing.assert_allclose(dX, fX, atol=1e-6)
        np.testing.assert_allclose(dx, fx, atol=1e-5)

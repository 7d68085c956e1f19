"""Joint-space planners: Algorithm 1 and the direct minimum duration."""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.kinematics import FingerModel, nominal_params
from spfinger.planners.joint import DELTA, plan_min_duration, plan_paper, steps_feasible
from tests.conftest import perturbed_params

CASES = 150


@pytest.fixture(scope="module", params=["nominal", "perturbed"])
def model(request):
    p = nominal_params() if request.param == "nominal" else perturbed_params()
    return FingerModel(p.replace(limits=nominal_params().limits,
                                 speed_limits=nominal_params().speed_limits))


def test_closed_form_is_feasible_minimal_and_never_longer(model):
    lim, vmax = model.params.limits, model.params.speed_limits
    rng = np.random.default_rng(0)
    for _ in range(CASES):
        a = lim[:, 0] + rng.random(3) * (lim[:, 1] - lim[:, 0])
        b = lim[:, 0] + rng.random(3) * (lim[:, 1] - lim[:, 0])
        qg = model.joints_from_motors(b)
        paper = plan_paper(model, a, qg)
        best = plan_min_duration(model, a, qg)
        assert steps_feasible(best.motors, vmax, best.dt)
        assert steps_feasible(paper.motors, vmax, paper.dt)
        np.testing.assert_allclose(best.motors[0], a, atol=1e-9)
        np.testing.assert_allclose(best.motors[-1], b, atol=1e-9)
        assert best.duration <= paper.duration + 1e-9
        # the search can only overshoot the minimum by less than its step δ
        assert paper.duration - best.duration < DELTA + best.dt
        # minimal: one control step less is infeasible
        n = round(best.duration / best.dt)
        if n > 1:
            s = np.linspace(0, 1, n)[:, None]
            q0 = model.joints_from_motors(a)
            fewer = model.motors_from_joints(q0 + s * (qg - q0))
            assert not steps_feasible(fewer, vmax, best.dt)


def test_speed_and_position_limits_dense(model):
    lim, vmax = model.params.limits, model.params.speed_limits
    rng = np.random.default_rng(1)
    for _ in range(20):
        a = lim[:, 0] + rng.random(3) * (lim[:, 1] - lim[:, 0])
        b = lim[:, 0] + rng.random(3) * (lim[:, 1] - lim[:, 0])
        plan = plan_min_duration(model, a, model.joints_from_motors(b))
        assert np.all(np.abs(np.diff(plan.motors, axis=0)) <= vmax * plan.dt * (1 + 1e-9))
        assert model.within_limits(plan.motors, tol=1e-6).all()

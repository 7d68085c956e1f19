"""The microcontroller runtime of the C export under gcc, against the Python it mirrors:
M2Q, Q2M, X2Q/IK, the Hall and backlash corrections, Algorithm 1's minimum duration and
Algorithm 2's step; then a flexion square run in a closed loop with the simulated finger
through the C planner, against the Python planner's run."""

from __future__ import annotations

import itertools
import shutil

import numpy as np
import pytest

from spfinger.kinematics import FingerModel
from spfinger.kinematics.sections import Backlash, HallError
from spfinger.planners.control import motor_velocities
from spfinger.planners.drive_model import BacklashState, hall_of
from spfinger.planners.joint import plan_min_duration, steps_feasible
from spfinger.planners.paths import paper_path
from spfinger.sim.truth import default_truth, draw_truth
from tests.calib.c_runtime import Runtime, arm_build, square_python_and_c
from tests.conftest import box_samples, tilted


def _calibrated_tilted():
    """A drawn truth with every axis tilted 1°, a backlash and a Hall section."""
    params = tilted(draw_truth(seed=21).replace(registration=None), 1.0, seed=5)
    extra = {**params.extra,
             "backlash": Backlash(np.array([0.004, 0.03, 0.02])).to_dict(),
             "hall": HallError(0.2, 0.002, -0.001).to_dict()}
    return params.replace(extra=extra)


PARAMS = _calibrated_tilted()
MODEL = FingerModel(PARAMS)


@pytest.fixture(scope="module")
def rt(tmp_path_factory):
    return Runtime(PARAMS, tmp_path_factory.mktemp("c_runtime"))


def test_m2q_fk_q2m_match_python_over_the_box(rt):
    M = box_samples(MODEL, 500, seed=3)
    one = MODEL.one_pose
    tip_err = joint_err = motor_err = jac_err = 0.0
    for m in M:
        rc, q = rt.joints_from_motors(m)
        assert rc == 0
        joint_err = max(joint_err, np.abs(q - one.joints_from_motors(m)).max())
        rc, X, J = rt.fk(m)
        assert rc == 0
        tip_err = max(tip_err, np.linalg.norm(X - MODEL.tip_from_motors(m)))
        Jp = MODEL.jacobian_tip_motors(m)
        jac_err = max(jac_err, np.abs(J - Jp).max() / np.abs(Jp).max())
        rc, back = rt.motors_from_joints(one.joints_from_motors(m))
        assert rc == 0
        motor_err = max(motor_err, np.abs(back - m).max())
    assert tip_err <= 1e-3          # mm
    assert joint_err <= 2e-5        # rad (single precision, ~0.001°)
    assert motor_err <= 1e-3        # rad, mm
    assert jac_err <= 1e-4          # relative to J's largest entry


def test_ik_matches_python_and_refuses_what_it_cannot_reach(rt):
    M = box_samples(MODEL, 300, seed=8)[8:]     # corners are limit cases for float IK
    tips = MODEL.tip_from_motors(M)
    worst_tip = worst_motor = worst_joint = 0.0
    for X in tips:
        rc, q = rt.joints_from_tip(X)
        assert rc == 0, X
        rc, got = rt.motors_from_tip(X)
        assert rc == 0
        # against Python's IK (a hyperextended pose, q3 < 0, has a flexed twin with the
        # same tip: both IKs give the flexed one)
        worst_motor = max(worst_motor, np.abs(got - MODEL.one_pose.motors_from_tip(X)).max())
        worst_joint = max(worst_joint, np.abs(q - MODEL.one_pose.joints_from_tip(X)).max())
        worst_tip = max(worst_tip, np.linalg.norm(MODEL.tip_from_motors(got) - X))
    assert worst_tip <= 1e-3 and worst_motor <= 1e-3 and worst_joint <= 1e-4
    rc, _ = rt.joints_from_tip([0.0, 0.0, 150.0])       # beyond the straight finger
    assert rc == 5
    far = MODEL.tip_from_motors(PARAMS.limits[:, 1] + [0.05, 0.0, 0.0])  # m1 past its limit
    assert rt.motors_from_tip(far)[0] == 6


def test_hall_and_backlash_corrections_match_python(rt):
    period, coef = hall_of(PARAMS)
    for r in np.linspace(-0.3, 0.3, 41):
        want = r - (coef[0] * np.sin(2 * np.pi * r / period)
                    + coef[1] * np.cos(2 * np.pi * r / period))
        assert rt.m1_from_reading(r) == pytest.approx(want, abs=1e-6)
    py = BacklashState(np.array([0.004, 0.03, 0.02]), hall_of(PARAMS))
    c = rt.backlash_state()
    rng = np.random.default_rng(2)
    m = np.array([0.0, -5.0, -3.0])
    for _ in range(300):       # a random walk with reversals
        m = m + rng.normal(0, [0.002, 0.02, 0.02])
        np.testing.assert_allclose(rt.backlash_joint(c, m), py.joint(m), atol=2e-6)


def test_motor_velocities_match_the_python_step(rt):
    M = box_samples(MODEL, 100, seed=4)[8:]
    rng = np.random.default_rng(0)
    lim, vmax = PARAMS.limits, PARAMS.speed_limits
    for m in M:
        _, _, J = rt.fk(m)
        xdot = rng.normal(0, 20, 3)
        want = motor_velocities(J, xdot, m, lim, vmax)
        rc, got, scale = rt.motor_velocities(J, xdot, m)
        assert rc == 0
        np.testing.assert_allclose(got, want.velocities, rtol=1e-4, atol=1e-6)
        assert scale == pytest.approx(want.scale, rel=1e-5)
    # at a limit a motor may only move back inside
    m = PARAMS.limits[:, 1].copy()
    _, _, J = rt.fk(m)
    rc, got, _ = rt.motor_velocities(J, J @ np.array([1.0, 1.0, 1.0]), m)
    assert rc == 0 and np.all(got == 0.0)


def test_algorithm1_min_duration_matches_python(rt):
    one = MODEL.one_pose
    M = box_samples(MODEL, 40, seed=9)[8:]
    same = 0
    for a, b in itertools.pairwise(M):
        q_goal = one.joints_from_motors(b)
        plan = plan_min_duration(MODEL, a, q_goal, dt=0.01)
        n, pts = rt.plan_min(a, q_goal, 0.01)
        assert n > 0
        py_n = len(plan.motors) - 1
        assert abs(n - py_n) <= 1
        same += n == py_n
        # feasible in double precision (float rounding of a step at the limit allowed)
        assert steps_feasible(pts, PARAMS.speed_limits, 0.01, tol=1e-4)
        np.testing.assert_allclose(pts[-1], b, atol=1e-3)
        if n == py_n:
            np.testing.assert_allclose(pts, plan.motors, atol=1e-3)
    assert same >= 0.9 * (len(M) - 1)


def test_flexion_square_through_the_c_planner_tracks_the_python_planners_run(rt):
    """The default truth's finger, calibrated exactly (its own model in the controller):
    the same square, the same simulated finger, the Python and the C Algorithm 2; the true
    fingertip paths agree within 0.01 mm."""
    truth = default_truth()
    runs = square_python_and_c(truth, Runtime(truth, rt_folder(rt)))
    (tp, lp), (tc, lc) = runs["python"], runs["c"]
    waypoints = len(paper_path("square", "flexion").waypoints)
    assert lp.waypoints_reached == lc.waypoints_reached == waypoints - 1
    n = min(len(tp), len(tc))
    assert abs(len(tp) - len(tc)) <= 1
    diff = np.linalg.norm(tp[:n] - tc[:n], axis=1)
    assert diff.max() <= 0.01, diff.max()


def rt_folder(rt):
    from pathlib import Path

    folder = Path(rt.lib._name).parent / "truth"
    folder.mkdir(exist_ok=True)
    return folder


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                    reason="needs Debian's gcc-arm-none-eabi (.ci/run installs it)")
def test_cortex_m4_build_fits_the_uno_r4_and_does_no_double_math(tmp_path):
    report = arm_build(PARAMS, tmp_path)
    assert report["doubles"] == []          # no software double routine linked
    assert 0 < report["flash"] <= 256 * 1024
    # what the runtime needs beside a sketch: static RAM + main's worst call chain
    assert 0 < report["stack"] and report["ram_static"] + report["stack"] <= 32 * 1024
    print(report)

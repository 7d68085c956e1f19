"""The simulator's own forward kinematics with tilted joint axes (sim/axes.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spfinger.kinematics import FingerModel
from spfinger.sim.axes import JOINTS, AxisTilts, TiltedFinger
from spfinger.sim.collect import ideal_3d, random_poses, simulate_3d
from spfinger.sim.truth import draw_truth

TRUTH = draw_truth(seed=7)


@pytest.fixture(scope="module")
def poses():
    M = random_poses(TRUTH.limits, 400, np.random.default_rng(0))
    return M[FingerModel(TRUTH).evaluate(M, on_fail="mask").failed_loop == 0]


def test_untilted_it_is_the_kinematic_model(poses):
    """Written apart from spfinger.kinematics: with the nominal axes both agree."""
    f = TiltedFinger(TRUTH, AxisTilts.none())
    m = FingerModel(TRUTH)
    np.testing.assert_allclose(f.tip_from_motors(poses), m.tip_from_motors(poses), atol=1e-9)
    np.testing.assert_allclose(f.joints_from_motors(poses), m.joints_from_motors(poses),
                               atol=1e-12)


@pytest.mark.parametrize("deg", [0.3, 1.0, 3.0])
def test_the_kinematic_model_with_axes_is_this_finger(poses, deg):
    """Two implementations of the tilted finger (this module's and spfinger.kinematics',
    which solves each loop in its axis' frame) give one finger: joints, tip, and the
    inverse maps of the kinematic model land back on the simulator's poses."""
    tilts = AxisTilts.draw(math.radians(deg), np.random.default_rng(5), joints=JOINTS)
    f = TiltedFinger(TRUTH, tilts)
    m = FingerModel(tilts.on(TRUTH))
    assert m.tilted
    np.testing.assert_allclose(m.tip_from_motors(poses), f.tip_from_motors(poses), atol=1e-9)
    np.testing.assert_allclose(m.joints_from_motors(poses), f.joints_from_motors(poses),
                               atol=1e-11)
    X = f.tip_from_motors(poses)
    back = m.motors_from_tip(X, check_limits=False)
    np.testing.assert_allclose(f.tip_from_motors(back), X, atol=1e-8)
    one = m.one_pose
    for k in range(0, len(poses), 25):
        np.testing.assert_allclose(one.tip_from_motors(poses[k]), X[k], atol=1e-9)
        np.testing.assert_allclose(f.tip_from_motors(one.motors_from_tip(X[k], check_limits=False)),
                                   X[k], atol=1e-8)


@pytest.mark.parametrize("deg", [0.3, 1.0, 3.0])
def test_tilted_loops_close_exactly_and_the_tilts_are_what_was_drawn(poses, deg):
    tilts = AxisTilts.draw(math.radians(deg), np.random.default_rng(4))
    f = TiltedFinger(TRUTH, tilts)
    rods = [TRUTH.lengths[k] for k in ("l2", "l3", "l4", "l5")]
    np.testing.assert_allclose(f.loop_lengths(poses), np.broadcast_to(rods, (len(poses), 4)),
                               atol=1e-9)
    for j in JOINTS:
        want = 0.0 if j == "q1" else math.radians(deg)
        assert tilts.magnitude(j) == pytest.approx(want, abs=1e-12)
    # the tip leaves the model's: by about the lever arm times the tilt
    shift = np.linalg.norm(f.tip_from_motors(poses) - FingerModel(TRUTH).tip_from_motors(poses),
                           axis=1)
    assert 0.1 * math.radians(deg) * 30 < np.median(shift) < 3 * math.radians(deg) * 100


def test_a_tilted_distal_axis_moves_the_tip_out_of_the_flexion_plane_only_so_far():
    """Tilting only the DIP axis about z leaves every loop before it alone; the tip's
    sideways (x) motion is the distal lever's swing times the tilt, to first order."""
    a = np.zeros((5, 2))
    t = math.radians(1.0)
    a[JOINTS.index("q4"), 1] = t
    f = TiltedFinger(TRUTH, AxisTilts(a))
    m = FingerModel(TRUTH)
    M = np.array(TRUTH.offsets)[None, :] + np.array([[0.0, -4.0, -3.0]])
    Q0, Q = m.joints_from_motors(M), f.joints_from_motors(M)
    np.testing.assert_allclose(Q[:, :3], Q0[:, :3], atol=1e-12)            # q1, q2, q3
    np.testing.assert_allclose(Q[:, 4], Q0[:, 4], atol=1e-12)              # β
    assert abs(Q[0, 3] - Q0[0, 3]) < 0.05 * abs(Q0[0, 3]) + 1e-3           # q4 nearly so
    dx = abs(f.tip_from_motors(M)[0, 0] - m.tip_from_motors(M)[0, 0])
    assert 0 < dx < 2 * t * np.linalg.norm(TRUTH.vectors["GI"])


def test_datasets_and_the_simulated_finger_carry_the_tilts():
    tilts = AxisTilts.draw(math.radians(1.0), np.random.default_rng(2))
    M, _, true = ideal_3d(TRUTH, 50, 1, 0.0, tilts=tilts)
    M0, _, true0 = ideal_3d(TRUTH, 50, 1, 0.0)
    np.testing.assert_array_equal(M, M0)
    assert np.median(np.linalg.norm(true - true0, axis=1)) > 0.1
    Ms, _, trues = simulate_3d(TRUTH, 5, 3, tilts=tilts)
    dev_true = TiltedFinger(TRUTH, tilts)
    assert trues.shape == (5, 3) and Ms.shape == (5, 3)
    assert dev_true.tip_from_motors(Ms[0]).shape == (3,)


def test_a_truth_file_carries_its_tilts_to_the_simulator(tmp_path, capsys):
    from spfinger.cli import main
    from spfinger.kinematics import load_params
    from spfinger.kinematics.fileio import read_table

    truth, a, b = tmp_path / "t.json", tmp_path / "a.csv", tmp_path / "b.csv"
    base = ["simulate", "--kind", "3d", "--poses", "15", "--ideal", "--seed", "2"]
    assert main([*base, "--axis-tilt-deg", "1", "--truth-out", str(truth), "--out",
                 str(a)]) == 0
    saved = load_params(truth)
    assert saved.axes_tilted and AxisTilts.of(saved) is not None
    # the saved truth, given back, makes the same measurements
    assert main([*base, "--truth", str(truth), "--out", str(b)]) == 0
    np.testing.assert_allclose(read_table(str(a), ("x", "y", "z"))["x"],
                               read_table(str(b), ("x", "y", "z"))["x"], atol=1e-12)
    capsys.readouterr()
    assert main([*base, "--truth", str(truth), "--axis-tilt-deg", "1", "--out",
                 str(tmp_path / "c.csv")]) == 1
    assert "tilts its joint axes already" in capsys.readouterr().err


def test_a_truth_drawn_with_an_axis_tolerance_carries_tilts_and_nothing_else_moves():
    from spfinger.sim.truth import Tolerances

    drawn = draw_truth(seed=7)
    tilted = draw_truth(seed=7, tolerances=Tolerances(axis_deg=1.0))
    v0, v1 = drawn.to_vector(), tilted.to_vector()
    from spfinger.kinematics.params import PARAM_NAMES

    zeros = [PARAM_NAMES.index(n) for n in ("o1", "o2", "o3")]
    same = np.setdiff1d(np.arange(v0.size - 10), zeros)
    np.testing.assert_array_equal(v0[same], v1[same])     # the tilts' own random stream
    # the jig zeroes the readings about the axes as they are: the zeros move a little
    assert 0 < np.max(np.abs(v1[zeros] - v0[zeros])) < 0.01
    assert tilted.axes_tilted and not drawn.axes_tilted
    assert 0.2 < np.degrees(np.std(v1[-10:])) < 3.0
    # the simulator's data come from the tilts the truth states, through its own FK
    M, _, true = ideal_3d(tilted, 30, 3, 0.0)
    f = TiltedFinger(tilted, AxisTilts.of(tilted))
    np.testing.assert_allclose(true, tilted.registration.apply(f.tip_from_motors(M)),
                               atol=1e-9)

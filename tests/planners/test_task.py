"""Task-space planners on the simulated finger: limits, waypoints, singularity behaviour."""

from __future__ import annotations

import numpy as np
import pytest

from spfinger.kinematics import FingerModel, InputError
from spfinger.planners.control import Kinematics, motor_velocities
from spfinger.planners.paths import Polyline, paper_path, paper_speed
from spfinger.planners.task import (
    BacklashState,
    DriveInverse,
    DriveModel,
    PlannerError,
    drives_of,
    hall_of,
    run_path,
)
from spfinger.sim.drive import DriveEffects
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.truth import default_truth

TRUTH = default_truth()
KIN = Kinematics(FingerModel(TRUTH))       # perfect calibration
PATHS = [(n, p) for p in ("flexion", "abduction") for n in ("square", "circle", "step")]


@pytest.fixture(scope="module")
def runs():
    out = {}
    for name, plane in PATHS:
        for mode in ("paper", "follow"):
            f = SimulatedFinger(TRUTH)
            speed = paper_speed(plane, name)
            log = run_path(f, KIN, paper_path(name, plane), speed, mode=mode)
            out[(name, plane, mode)] = (f, log)
    return out


@pytest.mark.parametrize("name,plane", PATHS)
@pytest.mark.parametrize("mode", ["paper", "follow"])
def test_every_waypoint_reached_within_limits(runs, name, plane, mode):
    f, log = runs[(name, plane, mode)]
    path = paper_path(name, plane)
    assert log.waypoints_reached == len(path.waypoints) - 1
    a = log.arrays()
    joint = a["phase"] == 0
    lim, vmax = TRUTH.limits, TRUTH.speed_limits
    # every velocity command of every control period within the speed limits
    assert np.all(np.abs(a["commands"][~joint]) <= vmax * (1 + 1e-12))
    # every position command of the joint move within the limits, and its steps feasible
    P = a["commands"][joint]
    assert np.all((P >= lim[:, 0] - 1e-9) & (P <= lim[:, 1] + 1e-9))
    assert np.all(np.abs(np.diff(P, axis=0)) <= vmax * f.period * (1 + 1e-9))
    _, y = f.history()
    assert np.all((y >= lim[:, 0] - 0.01) & (y <= lim[:, 1] + 0.01))  # joint side too
    # the tip really went round the path: the end is near the last waypoint
    assert np.linalg.norm(f.tip() - path.waypoints[-1]) < 1.5


def test_follow_mode_tracks_the_clock_better(runs):
    for name, plane in PATHS:
        errs = {}
        for mode in ("paper", "follow"):
            f, log = runs[(name, plane, mode)]
            path = paper_path(name, plane)
            speed = paper_speed(plane, name)
            ts = np.arange(log.task_start, log.path_done, 1 / 30)   # while the path runs
            exp = path.point_at((ts - log.task_start) * speed)
            errs[mode] = np.max(np.linalg.norm(f.tips_at(ts) - exp, axis=1))
        assert errs["follow"] < errs["paper"], (name, plane, errs)


@pytest.mark.parametrize("mode", ["paper", "follow"])
def test_dwell_holds_still_at_both_ends(mode):
    # without the joints' play (a jitter of σ ≈ 0.03 mm at the tip) the rest is exact
    f = SimulatedFinger(TRUTH, effects=DriveEffects().without("play"))
    log = run_path(f, KIN, paper_path("square", "flexion"), 10.0, mode=mode)
    a = log.arrays()
    rest = a["phase"] == 3
    before = rest & (a["t"] <= log.task_start + 1e-9)
    after = rest & (a["t"] > log.task_end)
    assert before.sum() == after.sum() == 50                      # 0.5 s at 100 Hz each
    assert np.all(a["commands"][rest] == 0)
    assert log.rest_start < log.task_start < log.task_end < log.rest_end
    # still over the last 0.3 s of each dwell (what the rest frames average)
    for t1 in (log.task_start, log.rest_end):
        tips = f.tips_at(np.linspace(t1 - 0.3, t1, 30))
        assert np.ptp(tips, axis=0).max() < 0.005, (mode, np.ptp(tips, axis=0))
    g = SimulatedFinger(TRUTH)
    log0 = run_path(g, KIN, paper_path("square", "flexion"), 10.0, mode=mode, dwell_s=0)
    assert 3 not in log0.phase and log0.rest_end == log0.task_end
    with pytest.raises(ValueError):
        run_path(g, KIN, paper_path("square", "flexion"), 10.0, dwell_s=-1)


def test_near_full_extension_follow_bounded_paper_guarded():
    # out to a point near the straight finger whose motors lie past a limit, and back
    path = Polyline(np.array([[0, -45, 72], [0, -4, 92.9], [0, -45, 72]]), "edge", "flexion")
    f = SimulatedFinger(TRUTH)
    log = run_path(f, KIN, path, 10.0, mode="follow", timeout=15)
    assert log.path_done - log.task_start < 1.1 * path.length / 10.0
    a = log.arrays()
    q3 = FingerModel(TRUTH).joints_from_motors(a["encoders"][a["phase"] == 1])[:, 2]
    assert q3.min() > np.radians(5)                       # kept off the singularity
    s = np.linspace(0, path.length, 3000)
    tips = f.tips_at(np.arange(log.task_start, log.task_end, 1 / 30))
    dev = np.min(np.linalg.norm(tips[:, None] - path.point_at(s)[None], axis=2), axis=1)
    assert dev.max() < 5.0
    g = SimulatedFinger(TRUTH)
    with pytest.raises(PlannerError, match="did not finish"):
        run_path(g, KIN, path, 10.0, mode="paper", timeout=15)
    assert all(ax.mode == "stop" for ax in g.axes)        # motors stopped on failure


def test_control_step_scaling_and_guard():
    J = np.diag([50.0, 5.0, 5.0])
    lim = np.array([[-1, 1], [-10, 0], [-10, 0]], float)
    vmax = np.array([1.0, 10.0, 10.0])
    s = motor_velocities(J, np.array([100.0, 0, 0]), np.zeros(3) - 0.5, lim, vmax)
    assert s.scale == pytest.approx(0.5) and np.allclose(s.velocities, [1.0, 0, 0])
    g = motor_velocities(J, np.array([0, 10.0, 0]), np.array([0, 0.0, -5]), lim, vmax)
    assert g.guarded[1] and g.velocities[1] == 0.0        # at its upper limit, pushing out
    d = motor_velocities(np.diag([50.0, 1e-6, 5.0]), np.array([0, 1.0, 0]), np.array(
        [0, -5.0, -5]), lim, vmax, damping=2.0, sigma_threshold=5.0)
    assert d.damped and np.all(np.isfinite(d.velocities))
    assert np.all(np.abs(d.velocities) <= vmax)


def test_backlash_state_is_the_play_operator():
    from spfinger.planners.task import BacklashState

    bs = BacklashState(np.array([0.2, 0.0, 0.0]))
    assert bs.joint(np.zeros(3))[0] == 0.0
    assert bs.joint(np.array([0.05, 0, 0]))[0] == 0.0          # inside the dead band
    assert bs.joint(np.array([0.5, 0, 0]))[0] == pytest.approx(0.4)   # dragged b/2 behind
    assert bs.joint(np.array([0.45, 0, 0]))[0] == pytest.approx(0.4)  # reversal: stays
    assert bs.joint(np.array([0.1, 0, 0]))[0] == pytest.approx(0.2)   # dragged the other way


def test_drive_inverse_reaches_the_target_in_one_period():
    model = DriveModel(np.array([0.06, 0.015, 0.0]), np.array([0.9, 0.99, 1.0]))
    inv = DriveInverse(model, 0.01)
    v0 = np.array([0.2, -1.0, 0.3])
    inv.v = v0.copy()
    target = np.array([0.5, 2.0, -0.4])
    u = inv.command(target, np.full(3, 100.0))
    a = np.exp(-0.01 / np.array([0.06, 0.015, 1e-300]))
    v1 = model.velocity_gain * u + (v0 - model.velocity_gain * u) * a
    np.testing.assert_allclose(v1, target, rtol=1e-12)
    # clipped to the speed limits, and the model follows what was sent
    u2 = inv.command(np.array([50.0, 0, 0]), np.array([1.0, 1, 1]))
    assert u2[0] == 1.0
    with pytest.raises(ValueError):
        DriveModel(np.array([0.1, 0.1]), np.ones(3))


def test_identified_drives_make_abduction_follow_the_clock():
    dyn = DriveModel(np.array([0.06, 0.015, 0.015]), np.array([0.9, 0.99, 0.99]))
    path = paper_path("square", "abduction")
    errs = {}
    for label, drives in (("without", None), ("with", dyn)):
        f = SimulatedFinger(TRUTH, effects=DriveEffects().without("backlash", "play"))
        log = run_path(f, KIN, path, 10.0, drives=drives)
        ts = np.arange(log.task_start, log.path_done, 1 / 30)
        exp = path.point_at((ts - log.task_start) * 10.0)
        errs[label] = np.max(np.linalg.norm(f.tips_at(ts) - exp, axis=1))
    assert errs["with"] < 0.6 * errs["without"], errs
    assert drives_of(TRUTH) is None
    bad = TRUTH.replace(extra={**TRUTH.extra, "drives": {"tau_s": [0.06, 0.01]}})
    with pytest.raises(InputError, match=r"drives.velocity_gain.*missing"):
        drives_of(bad)


def test_drive_inverse_with_a_delay_predicts_the_commands_in_flight():
    model = DriveModel(np.array([0.05, 0.02, 0.03]), np.array([0.9, 1.0, 0.95]),
                       np.array([2, 0, 1]))
    T = 0.01
    inv = DriveInverse(model, T)
    a = np.exp(-T / model.tau_s)
    sent: list[np.ndarray] = []
    v = np.zeros(3)                      # the true drives, commands applied d periods late
    targets = [np.array([0.3, -0.2, 0.1]), np.array([0.5, 0.4, -0.3]), np.array([0.1, 0, 0])]
    reached = []
    for k in range(12):
        target = targets[min(k // 4, 2)]
        u = inv.command(target, np.full(3, 100.0))
        inv.sent(u)
        sent.append(u)
        acting = np.array([sent[k - d][i] if k - d >= 0 else 0.0
                           for i, d in enumerate(model.delay_periods)])
        v = model.velocity_gain * acting * (1 - a) + a * v
        np.testing.assert_allclose(inv.v, v, atol=1e-12)     # the model tracks the drives
        reached.append(v.copy())
    # each motor reaches the target of the command that acts in the period it acts
    for k in range(4, 12):
        for i, d in enumerate(model.delay_periods):
            want = targets[min((k - d) // 4, 2)][i]
            assert reached[k][i] == pytest.approx(want, abs=1e-12), (k, i)


def test_hall_correction_of_the_readings():
    P, a, c = 0.2, 0.0016, -0.0005
    params = TRUTH.replace(extra={**TRUTH.extra,
                                  "hall": {"period": P, "sin": a, "cos": c, "axis": "m1"}})
    hall = hall_of(params)
    assert hall is not None and hall[0] == P
    bl = BacklashState(np.zeros(3), hall)
    x = np.array([0.123, -4.0, -3.0])
    r = x.copy()
    r[0] += a * np.sin(2 * np.pi * x[0] / P) + c * np.cos(2 * np.pi * x[0] / P)
    # first order in an error of a few mrad: back within (2π/P)·|h|² of the motor
    assert abs(bl.motor(r)[0] - x[0]) < 2 * np.pi / P * (a**2 + c**2) * 2
    np.testing.assert_array_equal(bl.motor(r)[1:], r[1:])
    np.testing.assert_array_equal(BacklashState(np.zeros(3)).motor(r), r)
    with pytest.raises(InputError, match=r"hall"):
        hall_of(TRUTH.replace(extra={"hall": {"period": -1, "sin": 0, "cos": 0}}))


def test_malformed_backlash_is_an_error_not_zeros():
    from spfinger.planners.task import backlash_of

    assert backlash_of(TRUTH.replace(extra={})).tolist() == [0.0, 0.0, 0.0]
    good = TRUTH.replace(extra={"backlash": {"values": [0.01, 0.02, 0.03]}})
    assert backlash_of(good).tolist() == [0.01, 0.02, 0.03]
    for bad in ({"values": [0.1, 0.2]}, {"values": ["x", 0, 0]}, {"values": [-1, 0, 0]},
                [0.1, 0.2, 0.3], {"vals": [0, 0, 0]}):
        with pytest.raises(InputError, match="backlash"):
            backlash_of(TRUTH.replace(extra={"backlash": bad}))


def test_a_new_planner_is_a_small_subclass():
    """The extension point: a planner that heads straight for the end point."""
    from spfinger.planners.task import TaskPlanner, TrialLog, run_planner

    class StraightToEnd(TaskPlanner):
        name = "straight"

        def step(self, m, X, J, t):
            E = self.path.waypoints[-1] - X
            if np.linalg.norm(E) < 0.05:
                return None
            return motor_velocities(J, E / np.linalg.norm(E) * self.speed, m, self.lim,
                                    self.vmax), self.path.waypoints[-1]

    finger = SimulatedFinger(TRUTH, effects=DriveEffects.ideal())
    kin = Kinematics(FingerModel(TRUTH))
    path = paper_path("step", "flexion")
    log = TrialLog()
    run_planner(StraightToEnd(finger, kin, path, 5.0, log), dwell_s=0.0)
    assert np.linalg.norm(finger.tip() - path.waypoints[-1]) < 0.1
    assert set(np.asarray(log.phase).tolist()) >= {0, 1}

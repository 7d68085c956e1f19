"""The simulated finger, its truth, its measurement models and static collection."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from spfinger.kinematics import FingerModel, load_params
from spfinger.planners.interface import Finger
from spfinger.sim.collect import collect_static, random_poses
from spfinger.sim.drive import DriveEffects
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.measure import Camera, PointDevice
from spfinger.sim.truth import default_truth, draw_truth

ROOT = Path(__file__).resolve().parents[2]


def test_satisfies_the_finger_interface():
    assert isinstance(SimulatedFinger(), Finger)


def test_truth_is_reproducible_and_differs_from_nominal():
    a, b, c = draw_truth(seed=5), draw_truth(seed=5), draw_truth(seed=6)
    np.testing.assert_array_equal(a.to_vector(), b.to_vector())
    assert np.abs(a.to_vector() - c.to_vector()).max() > 0.01
    from spfinger.kinematics import nominal_params

    d = a.to_vector() - nominal_params().to_vector()
    assert 0.05 < np.abs(d[:33]).max() < 1.5          # a few tenths of a mm
    assert np.abs(d[:33:3]).max() > 0.01              # out-of-plane errors too


def test_jig_zeroes_the_readings_at_the_jig_pose():
    t = default_truth()
    q = FingerModel(t).joints_from_motors([0.0, 0.0, 0.0])
    np.testing.assert_allclose(q[:3], t.extra["sim"]["jig_pose_rad"], atol=1e-9)
    assert np.max(np.abs(np.degrees(q[:3]))) < 1.5


def test_shipped_truth_is_the_default_truth():
    shipped = load_params(ROOT / "datasets" / "truth" / "default_truth.json")
    np.testing.assert_array_equal(shipped.to_vector(), default_truth().to_vector())
    np.testing.assert_array_equal(shipped.registration.R, default_truth().registration.R)


def test_zero_noise_ideal_collection_matches_truth_fk_exactly():
    t = default_truth()
    finger = SimulatedFinger(t, effects=DriveEffects.ideal())
    targets = random_poses(t.limits, 15, np.random.default_rng(3))
    s = collect_static(finger, targets)
    pts = PointDevice.of(t, 0.0).measure(s.tips, np.random.default_rng(0))
    expect = t.registration.apply(FingerModel(t).tip_from_motors(s.readings))
    np.testing.assert_array_equal(pts, expect)


def test_point_device_noise_statistics():
    t = default_truth()
    rng = np.random.default_rng(4)
    tips = np.tile([0.0, -30.0, 60.0], (20000, 1))
    dev = PointDevice.of(t, 0.25)
    r = t.registration.inverse_apply(dev.measure(tips, rng)) - tips
    n = len(r)
    np.testing.assert_allclose(r.std(0), 0.25, rtol=4 * np.sqrt(1 / (2 * n)) + 0.005)
    assert np.all(np.abs(r.mean(0)) < 4 * 0.25 / np.sqrt(n))


def test_camera_noise_and_ratio_statistics():
    cam = Camera.of(default_truth(), "flexion", pixel_sigma=2.5)
    rng = np.random.default_rng(5)
    tips = np.tile([0.0, -30.0, 60.0], (20000, 1))
    r = cam.measure(tips, rng) - cam.project(tips)
    np.testing.assert_allclose(r.std(0), 2.5, rtol=0.03)
    ks = np.array([cam.measure_ratio(rng) for _ in range(4000)])
    # the claimed σ of the prism ratio is the spread the measurement really has
    np.testing.assert_allclose(ks[:, 0].std(), ks[:, 1].mean(), rtol=0.06)
    assert abs(ks[:, 0].mean() - cam.px_per_mm) < 4 * ks[:, 1].mean() / np.sqrt(len(ks))


def test_backlash_shows_as_hysteresis_in_static_data():
    t = default_truth()
    model = FingerModel(t)
    targets = random_poses(t.limits, 6, np.random.default_rng(6))
    effects = DriveEffects().without("play", "hall_error", "quantisation")

    def hysteresis(eff):
        s = collect_static(SimulatedFinger(t, effects=eff), targets, approach="both")
        # where the tip is, against where the readings say it is
        r = s.tips - model.tip_from_motors(s.readings)
        return np.linalg.norm(r[s.approach == 1] - r[s.approach == -1], axis=1)

    on, off = hysteresis(effects), hysteresis(effects.without("backlash"))
    assert on.min() > 0.05          # mm: same readings, a different tip by approach side
    assert off.max() < 1e-9         # gone when backlash is switched off


def test_history_and_tips_at():
    f = SimulatedFinger(effects=DriveEffects.ideal())
    f.command_velocities([0.1, -2.0, -1.0])
    for _ in range(50):
        f.sync()
    t, y = f.history()
    assert t.shape == (51,) and y.shape == (51, 3)
    np.testing.assert_allclose(f.tips_at(np.array([t[-1]]))[0], f.tip(), atol=1e-12)
    np.testing.assert_allclose(y[-1], np.array([0.1 * 0.5, -1.0, -0.5]) + default_truth().offsets,
                               atol=1e-9)


def test_shipped_dataset_readme_mentions_every_file():
    text = (ROOT / "datasets" / "README.md").read_text()
    for f in (ROOT / "datasets").glob("*.csv"):
        assert f.name in text
        assert json.loads(f.with_suffix(".json").read_text())["kind"]


def test_shipped_trajectory_set_is_a_square_run():
    from spfinger.calib.datasets import load_dataset

    d = load_dataset(ROOT / "datasets" / "flexion_square_trajectory.csv")
    assert d.kind == "trajectory" and d.meta["path"]["name"] == "square"
    # 80 mm at 10 mm/s, 30 fps: about 240 frames (the paper planner runs a little slow)
    assert 230 <= len(d) <= 300
    assert d.motors is not None and np.all(np.diff(d.extra["t"]) > 0)

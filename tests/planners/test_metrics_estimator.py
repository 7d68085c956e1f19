"""The paper's metrics on tracks with known errors, and the Kalman estimator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spfinger.planners.estimator import AbductionEstimator
from spfinger.planners.metrics import (
    combine,
    point_sigma,
    rest_points,
    score_track,
    start_end_sigma,
)
from spfinger.planners.paths import Polyline, circle, square


def test_metrics_on_a_known_track():
    path = Polyline(np.array([[0, 0, 0], [0, 30.0, 0]]), "line")
    fps, v = 30.0, 10.0
    frames = np.arange(91)
    # the finger runs 10 % slow and 0.2 mm off the line: the trajectory error grows to
    # the lag at the end, the path error stays at the offset
    track = np.stack([np.zeros(91), 0.9 * v * frames / fps, np.full(91, 0.2)], 1)
    m = score_track(path, track, v, fps, sigma=0.05)
    lag = 0.1 * v * 90 / fps
    assert m.traj_max == pytest.approx(math.hypot(lag, 0.2), rel=1e-9)
    # path step = length / frame intervals: expected y at frame F is F·30/90, measured 0.3·F
    assert m.path_max == pytest.approx(math.hypot(90 * (30 / 90 - 0.3), 0.2), rel=1e-9)
    # a track on the path at any constant speed has no path-following error
    even = np.stack([np.zeros(61), np.linspace(0, 30.0, 61), np.zeros(61)], 1)
    assert score_track(path, even, v, fps).path_max == pytest.approx(0.0, abs=1e-12)
    assert m.start_end is None and m.traj_max_sigma == 0.05
    sq = square("flexion")
    t2 = sq.point_at(np.linspace(0, sq.length, 241))
    t2[-1] += [0, 0.3, 0.4]
    m2 = score_track(sq, t2, sq.length / 8.0, 30.0)
    assert m2.start_end == pytest.approx(0.5)


def test_rest_frames_index_the_motion_and_average_the_ends():
    sq = square("flexion")
    rng = np.random.default_rng(3)
    motion = sq.point_at(np.linspace(0, sq.length, 241))
    noise = 0.03
    before = sq.waypoints[0] + rng.normal(0, noise, (15, 3))
    after = sq.waypoints[-1] + [0, 0.02, 0] + rng.normal(0, noise, (15, 3))
    track = np.vstack([before, motion, after])
    m = score_track(sq, track, sq.length / 8.0, 30.0, sigma=noise, rest=(15, 15))
    # the trajectory clock starts at the first frame of motion, not at the first frame
    assert m.traj_max == pytest.approx(0.0, abs=1e-9) and m.frames == 241
    # the start-end is the distance between the rest means: ~0.02, within their noise
    assert abs(m.start_end - 0.02) < 4 * noise * math.sqrt(2 / 15)
    assert m.start_end_sigma == pytest.approx(math.hypot(noise, noise) / math.sqrt(15))
    # the single frames (the paper's definition) see one frame's noise each
    single = score_track(sq, np.vstack([before[-1:], motion[1:-1], after[:1]]),
                         sq.length / 8.0, 30.0)
    a, b = rest_points(track, (15, 15))
    np.testing.assert_allclose(a, before.mean(axis=0))
    np.testing.assert_allclose(b, after.mean(axis=0))
    assert single.start_end != pytest.approx(m.start_end)
    with pytest.raises(ValueError):
        score_track(sq, track, 1.0, 30.0, rest=(200, 100))


def test_start_end_sigma_shrinks_with_the_frames_averaged():
    one = start_end_sigma(0.1, 100.0, 1.0, 2.0)
    many = start_end_sigma(0.1, 100.0, 1.0, 2.0, rest=(16, 16))
    assert one == pytest.approx(math.sqrt(2 * 0.02**2 + (0.1 * 0.01) ** 2))
    assert many == pytest.approx(math.sqrt(2 * 0.02**2 / 16 + (0.1 * 0.01) ** 2))


def test_inverse_variance_weighting():
    x, s = combine(np.array([1.0, 2.0]), np.array([0.1, 0.2]))
    assert x == pytest.approx((1 / 0.01 + 2 / 0.04) / (1 / 0.01 + 1 / 0.04))
    assert s == pytest.approx(1 / math.sqrt(1 / 0.01 + 1 / 0.04))


def test_point_sigma_grows_with_offset():
    s = point_sigma(np.array([[0, 0, 0], [0, 20.0, 0]]), 10.0, 0.2, 2.0)
    assert s[0] == pytest.approx(math.sqrt(2) * 0.2)
    assert s[1] == pytest.approx(math.sqrt(2 * 0.04 + (20 * 0.02) ** 2))


def test_kalman_beats_raw_coarse_readings():
    dt, res, noise = 0.01, 2 * math.pi / 3000, 3.0     # coarse, noisy Hall readings
    rng = np.random.default_rng(0)
    kf = AbductionEstimator(dt, tau=0.06, resolution=res, noise_counts=noise)
    theta = omega = 0.0
    a = math.exp(-dt / 0.06)
    raw_err, kf_err = [], []
    for k in range(1000):
        u = 0.3 * math.sin(2 * math.pi * 0.4 * k * dt)
        theta += 0.06 * (1 - a) * omega + u * (dt - 0.06 * (1 - a))
        omega = a * omega + (1 - a) * u
        z = round((theta + rng.normal(0, noise * res)) / res) * res
        est, _ = kf.step(z, u)
        if k > 50:
            raw_err.append(z - theta)
            kf_err.append(est - theta)
    assert np.sqrt(np.mean(np.square(kf_err))) < 0.5 * np.sqrt(np.mean(np.square(raw_err)))


def test_paths_are_inside_the_arduino_limit():
    assert len(circle("abduction").waypoints) <= 50
    assert circle("flexion").closed and not Polyline(np.eye(3)).closed

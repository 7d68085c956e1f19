"""Simulated calibration data for the tests: the truth is known, the calibration never sees it."""

from __future__ import annotations

import numpy as np

from calib.datasets import Dataset
from sim.collect import collect_static, plane_poses, random_poses
from sim.drive import DriveEffects
from sim.finger import SimulatedFinger
from sim.measure import Camera, PointDevice


def make_3d(truth, n, seed, effects=None, sigma=0.1):
    """A 3-D set and the true points (measurement frame) of the same poses."""
    rng = np.random.default_rng(seed)
    f = SimulatedFinger(truth, effects=effects or DriveEffects.ideal(), seed=seed)
    s = collect_static(f, random_poses(truth.limits, n, rng), approach="below")
    pts = PointDevice.of(truth, sigma).measure(s.tips, rng)
    ds = Dataset("3d", s.readings, pts, np.full(n, sigma), {}, f"sim3d-{seed}",
                 {"pose": np.arange(n)}, "")
    return ds, truth.registration.apply(s.tips)


def make_planar(truth, plane, n, seed, effects=None, pixel_sigma=2.0):
    """A camera set and the noise-free pixels of the same poses."""
    rng = np.random.default_rng(seed)
    f = SimulatedFinger(truth, effects=effects or DriveEffects.ideal(), seed=seed)
    s = collect_static(f, plane_poses(truth.limits, n, plane, rng), approach="below")
    cam = Camera.of(truth, plane, pixel_sigma=pixel_sigma)
    meta = cam.metadata(rng)
    ds = Dataset("planar", s.readings, cam.measure(s.tips, rng), np.full(n, pixel_sigma),
                 meta, f"sim-{plane}-{seed}", {"pose": np.arange(n)}, "")
    return ds, cam.project(s.tips), cam.px_per_mm

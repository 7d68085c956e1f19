"""Simulated calibration data for the tests: the truth is known, the calibration never sees it."""

from __future__ import annotations

import numpy as np

from spfinger.calib.datasets import Dataset
from spfinger.sim.collect import simulate_3d, simulate_planar


def make_3d(truth, n, seed, effects=None, sigma=0.1):
    """A 3-D set and the true points (measurement frame) of the same poses."""
    M, P, true = simulate_3d(truth, n, seed, effects, sigma)
    return Dataset("3d", M, P, np.full(n, sigma), {}, f"sim3d-{seed}",
                   {"pose": np.arange(n)}, ""), true


def make_planar(truth, plane, n, seed, effects=None, pixel_sigma=2.0):
    """A camera set, the noise-free pixels of the same poses and the true ratio."""
    M, px, true_px, meta, k = simulate_planar(truth, plane, n, seed, effects, pixel_sigma)
    return Dataset("planar", M, px, np.full(n, pixel_sigma), meta, f"sim-{plane}-{seed}",
                   {"pose": np.arange(n)}, ""), true_px, k


def quick_3d(truth, n, seed, sigma=0.1, tilts=None):
    """A 3-D set straight from the true FK (ideal drives, no settling simulated): for tests
    that need many sets fast. σ may be a number or one per axis; ``tilts``: the truth's
    joint axes (the simulator's own tilted FK). Returns the dataset without σ (as a plain
    tracker CSV gives it) and the true points."""
    from spfinger.sim.collect import ideal_3d

    M, P, true = ideal_3d(truth, n, seed, sigma, tilts=tilts)
    return Dataset("3d", M, P, None, {}, f"quick3d-{seed}", {}, ""), true


def heldout_rms(res, truth, n=300, seed=99, tilts=None):
    """RMS (mm) of a calibration's predictions at n held-out poses against the true points
    (device frame); nearly every held-out pose must close in the calibrated finger."""
    held, true = quick_3d(truth, n, seed, sigma=0.0, tilts=tilts)
    pb, z = res.problem, res.fit.z
    b = pb.blocks[0]
    ev = pb.model_at(z).evaluate(held.motors, on_fail="mask")
    ok = ev.failed_loop == 0
    assert ok.mean() > 0.95
    pred = b.model.predict(ev.tip[ok], z[b.cols])
    return float(np.sqrt(np.mean(np.sum((pred - true[ok]) ** 2, 1))))

"""Static pose collection on the simulated finger: the "collect" stage of a calibration.

Poses are motor targets; each is reached in position mode (optionally approached from a
given side, so backlash shows), the finger settles, the encoders are read and the true tip
is taken for a measurement model to observe.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spfinger.kinematics import FingerParams
from spfinger.sim.axes import AxisTilts, TiltedFinger, split_axes
from spfinger.sim.drive import DriveEffects
from spfinger.sim.finger import SimulatedFinger
from spfinger.sim.measure import Camera, PointDevice

__all__ = ["StaticSamples", "collect_static", "grid_poses", "ideal_3d", "plane_poses",
           "random_poses", "simulate_3d", "simulate_planar"]


@dataclass(frozen=True)
class StaticSamples:
    """What a static collection recorded, one row per measurement.

    Attributes
    ----------
    targets : (n, 3) commanded motor targets.
    readings : (n, 3) encoder readings after settling (what a dataset stores as m1..m3).
    tips : (n, 3) true fingertip, base frame, mm (hidden from the calibration).
    pose : (n,) index of the target pose (repeats share it).
    approach : (n,) +1 approached from below, -1 from above, 0 directly.
    """

    targets: np.ndarray
    readings: np.ndarray
    tips: np.ndarray
    pose: np.ndarray
    approach: np.ndarray


def random_poses(limits: np.ndarray, n: int, rng: np.random.Generator,
                 margin: float = 0.02) -> np.ndarray:
    """n motor targets uniform in the box shrunk by ``margin`` of each range."""
    lim = np.asarray(limits, dtype=float)
    span = lim[:, 1] - lim[:, 0]
    lo, hi = lim[:, 0] + margin * span, lim[:, 1] - margin * span
    return lo + rng.random((n, 3)) * (hi - lo)


def grid_poses(limits: np.ndarray, n: int, margin: float = 0.02) -> np.ndarray:
    """About n targets on a regular grid over the (shrunk) box (⌈n^(1/3)⌉ per axis,
    the first n of it in a deterministic shuffled order)."""
    k = max(2, int(np.ceil(n ** (1 / 3))))
    lim = np.asarray(limits, dtype=float)
    span = lim[:, 1] - lim[:, 0]
    axes = [np.linspace(lo + margin * s, hi - margin * s, k)
            for (lo, hi), s in zip(lim, span, strict=True)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    order = np.random.default_rng(0).permutation(len(g))
    return g[order[:n]]


def plane_poses(limits: np.ndarray, n: int, plane: str, rng: np.random.Generator,
                abduction_reading: float = 0.0, margin: float = 0.02) -> np.ndarray:
    """Targets for a planar camera set.

    ``flexion``: m1 held at ``abduction_reading`` (the zeroed abduction), m2, m3 random.
    ``abduction``: m1 spread over its range, the MCP nearly straight (m2 in the 40 % of its
    range nearest q2 = 0) and the PIP mid-flexed (m3 in 30–80 % of its range): the tip then
    stays far from the abduction axis and sweeps wide arcs across the abduction view, away
    from the straight-finger singularity.
    """
    M = random_poses(limits, n, rng, margin)
    if plane == "flexion":
        M[:, 0] = abduction_reading
    elif plane == "abduction":
        lim = np.asarray(limits, dtype=float)
        (lo2, hi2), (lo3, hi3) = lim[1], lim[2]
        M[:, 1] = hi2 - (0.02 + 0.38 * rng.random(n)) * (hi2 - lo2)
        M[:, 2] = lo3 + (0.3 + 0.5 * rng.random(n)) * (hi3 - lo3)
    else:
        raise ValueError(f"unknown plane {plane!r} (flexion or abduction)")
    return M


def collect_static(finger: SimulatedFinger, targets: np.ndarray, *, repeats: int = 1,
                   approach: str = "direct", approach_delta: tuple[float, float, float] = (
                       0.02, 0.5, 0.5)) -> StaticSamples:
    """Visit every target (``repeats`` times), settle, read encoders and the true tip.

    Parameters
    ----------
    approach : {"direct", "below", "above", "both"}
        ``below``/``above``: first move to ``target ∓ approach_delta``, then to the target,
        so every axis arrives from the same side; ``both`` records each pose from both.
    """
    sides = {"direct": (0,), "below": (1,), "above": (-1,), "both": (1, -1)}
    if approach not in sides:
        raise ValueError(f"unknown approach {approach!r} ({', '.join(sides)})")
    delta = np.asarray(approach_delta, dtype=float)
    out_t, out_r, out_x, out_p, out_a = [], [], [], [], []
    for i, target in enumerate(np.asarray(targets, dtype=float)):
        for _ in range(repeats):
            for side in sides[approach]:
                if side:
                    lim = finger.truth.limits  # never pre-approach past a motor limit
                    finger.move_to(np.clip(target - side * delta, lim[:, 0], lim[:, 1]))
                finger.move_to(target)
                out_t.append(target)
                out_r.append(finger.read_encoders())
                out_x.append(finger.tip())
                out_p.append(i)
                out_a.append(side)
    return StaticSamples(np.array(out_t), np.array(out_r), np.array(out_x), np.array(out_p),
                         np.array(out_a))


def simulate_3d(truth: FingerParams, n: int, seed: int, effects: DriveEffects | None = None,
                sigma_mm: float = 0.1, tilts: AxisTilts | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A static 3-D set in one call: random poses approached from below (``tilts``: the
    truth's joint axes, :class:`spfinger.sim.axes.AxisTilts`; default as drawn).

    Returns
    -------
    readings (n, 3), measured points (n, 3) mm in the device frame, and the true points
    (n, 3) of the same poses in that frame (for scoring; a real rig has no such thing).
    """
    rng = np.random.default_rng(seed)
    f = SimulatedFinger(truth, effects=effects or DriveEffects.ideal(), seed=seed, tilts=tilts)
    s = collect_static(f, random_poses(truth.limits, n, rng), approach="below")
    dev = PointDevice.of(truth, sigma_mm)
    return s.readings, dev.measure(s.tips, rng), s.tips @ dev.R.T + dev.t


def ideal_3d(truth: FingerParams, n: int, seed: int, sigma_mm: float | np.ndarray = 0.1,
             limits: np.ndarray | None = None, tilts: AxisTilts | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A static 3-D set straight from the true FK: ideal drives, no settling simulated —
    for sweeps over many truths, where :func:`simulate_3d`'s drive simulation costs
    seconds a set. Poses uniform in ``limits`` (default the truth's); ``sigma_mm`` a
    number or one per axis of the device frame; ``tilts`` the truth's joint axes
    (:class:`spfinger.sim.axes.AxisTilts`; default as drawn).

    Returns
    -------
    readings (n, 3), measured points (n, 3) mm in the device frame, true points (n, 3).
    """
    from spfinger.kinematics import FingerModel

    rng = np.random.default_rng(seed)
    M = random_poses(truth.limits if limits is None else limits, n, rng)
    dev = PointDevice.of(truth, 0.0)
    drawn, stated = split_axes(truth)
    tilts = tilts if tilts is not None else stated
    if tilts is None:
        tips = FingerModel(drawn).tip_from_motors(M)
    else:
        tips = TiltedFinger(truth, tilts).tip_from_motors(M)
    true = tips @ dev.R.T + dev.t
    return M, true + rng.normal(size=true.shape) * np.asarray(sigma_mm, float), true


def simulate_planar(truth: FingerParams, plane: str, n: int, seed: int,
                    effects: DriveEffects | None = None, pixel_sigma: float = 2.0
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict, float]:
    """A static camera set in one call (see :func:`plane_poses`).

    Returns
    -------
    readings (n, 3), measured pixels (n, 2), true pixels (n, 2), the sidecar metadata
    (with the prism-measured ratio), and the true ratio (px/mm).
    """
    rng = np.random.default_rng(seed)
    f = SimulatedFinger(truth, effects=effects or DriveEffects.ideal(), seed=seed)
    s = collect_static(f, plane_poses(truth.limits, n, plane, rng), approach="below")
    cam = Camera.of(truth, plane, pixel_sigma=pixel_sigma)
    meta = cam.metadata(rng)
    return s.readings, cam.measure(s.tips, rng), cam.project(s.tips), meta, cam.px_per_mm

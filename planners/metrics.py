"""Tracking metrics with the paper's definitions (DESIGN.md, "Metrics").

Inputs are measured tracks: one point per video frame (mm, in the path's frame), from the
simulated camera now and from any real tracker later, with a per-point σ.

- trajectory norm error: at frame F the expected point lies at arc length ``F·v/fps`` along
  the path; the error is the distance to the measured point; the trial's figure is its max;
- path following error: the same with the step ``path length / frames in the trial``;
- start–end norm: distance between the first and last measured points (closed paths);
- per-point uncertainty from the prism size, the pixel ratio and the localisation
  (Bevington propagation), and the max's σ taken at the frame where the max occurs;
- trials combined by inverse-variance weighting ``x̄ = Σ(xᵢ/σᵢ²)/Σ(1/σᵢ²)``,
  ``σ = 1/√Σ(1/σᵢ²)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners.paths import Path

__all__ = ["TrialMetrics", "combine", "point_sigma", "score_track"]


@dataclass(frozen=True)
class TrialMetrics:
    """The paper's figures for one trial (mm)."""

    traj_max: float
    traj_max_sigma: float
    path_max: float
    path_max_sigma: float
    start_end: float | None
    start_end_sigma: float | None
    frames: int

    def to_dict(self) -> dict[str, float | int | None]:
        return {"traj_max_mm": self.traj_max, "traj_max_sigma_mm": self.traj_max_sigma,
                "path_max_mm": self.path_max, "path_max_sigma_mm": self.path_max_sigma,
                "start_end_mm": self.start_end, "start_end_sigma_mm": self.start_end_sigma,
                "frames": self.frames}


def point_sigma(offset_mm: np.ndarray, px_per_mm: float, px_per_mm_sigma: float,
                pixel_sigma: float) -> np.ndarray:
    """σ (n,) mm of measured points.

    A point is ``p = (u − u_ref)/k`` from the pixel offset to the alignment point; by
    first-order propagation ``σ_p² = 2(σ_px/k)² + (|p|·σ_k/k)²``: localisation of the
    point and of the reference, and the ratio's error scaling the offset ``|p|`` mm.
    (The ratio's own σ already carries the prism-size and edge-reading errors.)
    """
    d = np.linalg.norm(np.atleast_2d(offset_mm), axis=1)
    return np.sqrt(2 * (pixel_sigma / px_per_mm) ** 2 + (d * px_per_mm_sigma / px_per_mm) ** 2)


def score_track(path: Path, track: np.ndarray, speed: float, fps: float,
                sigma: np.ndarray | float = 0.0, moving_frames: int | None = None
                ) -> TrialMetrics:
    """The paper's metrics of one measured track.

    Parameters
    ----------
    path : the input path (base/path frame, mm).
    track : (F, 3) measured points, one per frame from the start of the path (mm, same
        frame; an in-plane track may put 0 in the normal coordinate).
    speed : commanded speed, mm/s. fps : frame rate.
    sigma : per-point σ (F,) or one σ for all, mm.
    moving_frames : frames until the path was complete (the rest is the finger settling
        at the end): the trajectory and path errors use these, the start–end norm the last
        frame of all (where the finger came to rest). Default: every frame.
    """
    track = np.atleast_2d(np.asarray(track, dtype=float))
    n = track.shape[0]
    if n < 2:
        raise ValueError("a track needs at least two frames")
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), (n,))
    k = n if moving_frames is None else max(2, min(int(moving_frames), n))
    frames = np.arange(k)
    e_traj = np.linalg.norm(track[:k] - path.point_at(frames * speed / fps), axis=1)
    e_path = np.linalg.norm(track[:k] - path.point_at(frames * path.length / k), axis=1)
    i, j = int(np.argmax(e_traj)), int(np.argmax(e_path))
    se = se_sig = None
    if path.closed:
        se = float(np.linalg.norm(track[-1] - track[0]))
        se_sig = float(math.hypot(sig[0], sig[-1]))
    return TrialMetrics(float(e_traj[i]), float(sig[i]), float(e_path[j]), float(sig[j]),
                        se, se_sig, k)


def combine(values: np.ndarray, sigmas: np.ndarray) -> tuple[float, float]:
    """Inverse-variance weighted mean of trial figures and its σ.

    Trials with σ = 0 (an exact measurement) would take all the weight; they are combined
    by a plain mean with σ 0 instead.
    """
    x = np.asarray(values, dtype=float)
    s = np.asarray(sigmas, dtype=float)
    if x.size == 0:
        raise ValueError("no trials to combine")
    if np.any(s <= 0):
        return float(np.mean(x)), 0.0
    w = 1.0 / s**2
    return float(np.sum(w * x) / np.sum(w)), float(1.0 / math.sqrt(np.sum(w)))

"""Tracking metrics with the paper's definitions (docs/planners.md, "Metrics").

Inputs are measured tracks: one point per video frame (mm, in the path's frame), from the
simulated camera now and from any real tracker later, with a per-point σ.

- trajectory norm error: at frame F the expected point lies at arc length ``F·v/fps`` along
  the path; the error is the distance to the measured point; the trial's figure is its max;
- path following error: the same with the step ``path length / frame intervals in the
  trial`` (the first frame on the start, the last on the end);
- start–end norm: distance between the start and end points (closed paths): the first and
  last frames as in the paper, or — when the finger dwells at the start and the end — the
  means of the frames at rest, which measures where the finger stopped rather than one
  frame's pixel noise and joint play;
- per-point uncertainty from the prism size, the pixel ratio and the localisation
  (Bevington propagation), and the max's σ taken at the frame where the max occurs;
- trials combined by inverse-variance weighting ``x̄ = Σ(xᵢ/σᵢ²)/Σ(1/σᵢ²)``,
  ``σ = 1/√Σ(1/σᵢ²)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spfinger.planners.paths import Path

__all__ = ["TrialMetrics", "combine", "point_sigma", "rest_points", "score_track",
           "start_end_sigma"]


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
                pixel_sigma: float, ref_frames: int = 1) -> np.ndarray:
    """σ (n,) mm of measured points.

    A point is ``p = (u − u_ref)/k`` from the pixel offset to the alignment point; by
    first-order propagation ``σ_p² = (1 + 1/R)(σ_px/k)² + (|p|·σ_k/k)²``: localisation of
    the point and of the reference (the mean of ``R = ref_frames`` frames at rest), and the
    ratio's error scaling the offset ``|p|`` mm. (The ratio's own σ already carries the
    prism-size and edge-reading errors.)
    """
    d = np.linalg.norm(np.atleast_2d(offset_mm), axis=1)
    r = max(1, int(ref_frames))
    return np.sqrt((1 + 1 / r) * (pixel_sigma / px_per_mm) ** 2
                   + (d * px_per_mm_sigma / px_per_mm) ** 2)


def start_end_sigma(distance_mm: float, px_per_mm: float, px_per_mm_sigma: float,
                    pixel_sigma: float, rest: tuple[int, int] = (0, 0)) -> float:
    """σ of the start–end norm when the start and end points are the means of
    ``rest = (R₀, R₁)`` frames (one frame each when 0): ``σ² = (1/R₀ + 1/R₁)(σ_px/k)² +
    (d·σ_k/k)²``."""
    r0, r1 = (max(1, int(r)) for r in rest)
    return float(math.sqrt((1 / r0 + 1 / r1) * (pixel_sigma / px_per_mm) ** 2
                           + (distance_mm * px_per_mm_sigma / px_per_mm) ** 2))


def rest_points(track: np.ndarray, rest: tuple[int, int] = (0, 0)
                ) -> tuple[np.ndarray, np.ndarray]:
    """The start and end points of a track: the means of its ``rest = (R₀, R₁)`` frames at
    rest before and after the motion (the first / last frame when 0)."""
    track = np.atleast_2d(np.asarray(track, dtype=float))
    r0, r1 = (int(r) for r in rest)
    start = track[:r0].mean(axis=0) if r0 > 0 else track[0]
    end = track[-r1:].mean(axis=0) if r1 > 0 else track[-1]
    return start, end


def score_track(path: Path, track: np.ndarray, speed: float, fps: float,
                sigma: np.ndarray | float = 0.0, moving_frames: int | None = None, *,
                rest: tuple[int, int] = (0, 0), start_end_sigma_mm: float | None = None
                ) -> TrialMetrics:
    """The paper's metrics of one measured track.

    Parameters
    ----------
    path : the input path (base/path frame, mm).
    track : (F, 3) measured points, one per frame (mm, same frame; an in-plane track may
        put 0 in the normal coordinate): ``R₀`` frames at rest before the motion, then the
        motion from its first frame, then ``R₁`` frames at rest after it.
    speed : commanded speed, mm/s. fps : frame rate.
    sigma : per-point σ (F,) or one σ for all, mm.
    moving_frames : frames from the start of the motion until the path was complete (the
        rest is the finger settling at the end): the trajectory and path errors use these.
        Default: every frame of the motion.
    rest : ``(R₀, R₁)``: the start and end points for the start–end norm are the means of
        these frames (the paper's first and last frames when 0).
    start_end_sigma_mm : σ of the start–end norm (default: from ``sigma`` at the first and
        last frames, shrunk by the number of frames averaged).
    """
    track = np.atleast_2d(np.asarray(track, dtype=float))
    r0, r1 = (int(r) for r in rest)
    if r0 < 0 or r1 < 0:
        raise ValueError(f"rest frames must be ≥ 0 (got {rest})")
    motion = track[r0 : track.shape[0] - r1]
    n = motion.shape[0]
    if n < 2:
        raise ValueError("a track needs at least two frames of motion")
    sig_all = np.broadcast_to(np.asarray(sigma, dtype=float), (track.shape[0],))
    sig = sig_all[r0 : track.shape[0] - r1]
    k = n if moving_frames is None else max(2, min(int(moving_frames), n))
    frames = np.arange(k)
    e_traj = np.linalg.norm(motion[:k] - path.point_at(frames * speed / fps), axis=1)
    # k frames span k − 1 frame intervals: the first frame on the start, the last on the end
    # (with length/k a finger that follows the path perfectly would score length/k)
    e_path = np.linalg.norm(motion[:k] - path.point_at(frames * path.length / (k - 1)),
                            axis=1)
    i, j = int(np.argmax(e_traj)), int(np.argmax(e_path))
    se = se_sig = None
    if path.closed:
        a, b = rest_points(track, rest)
        se = float(np.linalg.norm(b - a))
        if start_end_sigma_mm is None:
            se_sig = float(math.hypot(sig_all[0] / math.sqrt(max(r0, 1)),
                                      sig_all[-1] / math.sqrt(max(r1, 1))))
        else:
            se_sig = float(start_end_sigma_mm)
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

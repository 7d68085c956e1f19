"""Stage "collect", the camera side: the fingertip prism tracked through a video.

The paper's measurement: a 3 × 3 × 1 mm black prism on the fingertip, filmed against a
light background; the fingertip is the prism's centroid (abduction view) or the middle of
its left edge (flexion view), and the pixel/mm ratio comes from the prism's side. Here, per
frame (OpenCV reads the container):

- a window around where the prism was (from a ``seed`` pixel on the first frame, else the
  darkest compact blob) is split into prism and background at the midpoint of their grey
  levels; the prism's blob, widened by the grey edge, is the region measured;
- the centroid is the grey-level-weighted centre of that region (weights ``(bg − I) /
  (bg − fg)``, not clipped: noise averages out and the blurred edge counts by its area, so
  the centre is sub-pixel); its area gives the side (a square face), its turn comes from
  the fourth-order moment ``Σ w (z − z̄)⁴`` (a square's is four-fold); the left edge's
  middle is half a side from the centre, normal to the edge facing −u;
- the localisation σ of that frame follows from the image noise (the background's MAD)
  propagated through the weighted mean;
- a frame where the blob's area departs by more than 30 % from the track's median, or its
  contrast collapses, in the window around the prediction (the last position moved on by
  the last velocity) and in two wider ones, is marked lost (the prism hidden).

The pixel/mm ratio is the median side over the prism's size, its σ from the sides'
scatter and the caliper's.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from spfinger.kinematics.errors import InputError

__all__ = ["Track", "rest_frames", "track_video"]

POINTS = ("centroid", "left_edge")


@dataclass(frozen=True)
class Track:
    """A tracked video.

    Attributes
    ----------
    frame : (F,) frame index. u, v : (F,) px, the tracked point (NaN where lost).
    side_px, sigma_px : (F,) the prism's side and the point's localisation σ, px.
    lost : (F,) bool. fps : the container's rate. size : (width, height) px.
    """

    frame: np.ndarray
    u: np.ndarray
    v: np.ndarray
    side_px: np.ndarray
    sigma_px: np.ndarray
    lost: np.ndarray
    fps: float
    size: tuple[int, int]

    def px_per_mm(self, prism_mm: float = 3.0, prism_sigma_mm: float = 0.01
                  ) -> tuple[float, float]:
        """The ratio from the median side, and its σ (sides' scatter and the caliper)."""
        s = self.side_px[~self.lost]
        side = float(np.median(s))
        rel = math.hypot(float(np.std(s)) / math.sqrt(len(s)) / side,
                         prism_sigma_mm / prism_mm)
        k = side / prism_mm
        return k, k * rel


def _measure(img: np.ndarray, x0: int, y0: int, point: str
             ) -> tuple[float, float, float, float, float] | None:
    """(u, v, side, σ, contrast) of the prism in ``img`` (a window whose top-left pixel is
    (x0, y0) of the frame), or None when no prism is there."""
    import cv2

    bg0, fg0 = np.percentile(img, 90), np.percentile(img, 1)
    if bg0 - fg0 < 20:
        return None
    dark = (img < 0.5 * (bg0 + fg0)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(dark, connectivity=8)
    if n < 2:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    blob = (labels == k).astype(np.uint8)
    side0 = math.sqrt(stats[k, cv2.CC_STAT_AREA])
    grow = max(int(round(0.15 * side0)), 3)          # the grey edge around the blob
    region = cv2.dilate(blob, np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)) > 0
    if region[0].any() or region[-1].any() or region[:, 0].any() or region[:, -1].any():
        return None                                   # cut by the window: no clean measure
    # the grey levels as medians of the background around and of the blob's core: the
    # percentiles that found the blob sit noise-σ away from them and would bias the area
    core = cv2.erode(blob, np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)) > 0
    bg = float(np.median(img[~region]))
    fg = float(np.median(img[core])) if core.any() else float(fg0)
    c = bg - fg
    if c < 20:
        return None
    ys, xs = np.nonzero(region)
    w = (bg - img[ys, xs]) / c
    area = float(w.sum())
    if area <= 0:
        return None
    u = float((w * xs).sum() / area)
    v = float((w * ys).sum() / area)
    side = math.sqrt(area)
    z = (xs - u) + 1j * (ys - v)
    # a square's turn modulo 90°: Σ w z⁴ of an unturned square points along −1 (its
    # corners dominate), and turning it by θ turns the sum by 4θ
    angle = float(np.angle(-(w * z**4).sum())) / 4.0
    # noise of the weights (the background's MAD) through the weighted mean
    rest = img[~region]
    noise = 1.4826 * float(np.median(np.abs(rest - np.median(rest)))) / c
    sig = noise * math.sqrt(float(((xs - u) ** 2 + (ys - v) ** 2).sum()) / 2) / area
    if point == "left_edge":
        ca, sa = math.cos(angle), math.sin(angle)
        mids = [(ca, sa), (-sa, ca), (-ca, -sa), (sa, -ca)]
        dx, dy = min(mids, key=lambda m: m[0])
        u, v = u + dx * side / 2, v + dy * side / 2
    return u + x0, v + y0, side, sig, c


def _first_window(img: np.ndarray, pos: np.ndarray) -> int:
    """The search window's side: three prism sides, the prism measured in windows of
    growing size around the seed (a whole frame's grey levels hide a small prism)."""
    for size in (40, 80, 160, 320, 640):
        x0, y0 = int(max(pos[0] - size / 2, 0)), int(max(pos[1] - size / 2, 0))
        m = _measure(img[y0:y0 + size, x0:x0 + size], x0, y0, "centroid")
        if m is not None:
            return max(int(3 * m[2]), 40)
    return 200


def _seed(img: np.ndarray) -> tuple[float, float]:
    """The darkest compact blob of the first frame (no click given)."""
    import cv2

    thr = 0.5 * (np.percentile(img, 0.5) + np.median(img))
    n, _, stats, cents = cv2.connectedComponentsWithStats((img < thr).astype(np.uint8))
    if n < 2:
        raise InputError("no dark prism found on the first frame: give --seed-px X,Y")
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return float(cents[k][0]), float(cents[k][1])


def track_video(path: str | os.PathLike[str], *, point: str = "centroid",
                seed_px: tuple[float, float] | None = None, window_px: int | None = None,
                progress: Callable[[str], None] | None = None) -> Track:
    """Track the prism through a video file (see the module docstring).

    Parameters
    ----------
    point : ``centroid`` (the abduction view) or ``left_edge`` (the flexion view).
    seed_px : (u, v) of the prism on the first frame (default: found).
    window_px : side of the search window (default: 3× the prism's side, at least 40).

    Raises
    ------
    InputError
        A file OpenCV cannot read, no prism on the first frame, or the prism lost on more
        than half the frames.
    """
    import cv2

    src = os.fspath(path)
    if point not in POINTS:
        raise InputError(f"point is one of {', '.join(POINTS)}", value=point)
    if not os.path.isfile(src):
        raise InputError("no such file", source=src)
    cap = cv2.VideoCapture(src)
    if not cap.isOpened():
        raise InputError("not a video OpenCV can read", source=src)
    fps = float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
    rows: list[tuple[float, float, float, float, bool]] = []
    pos = vel = None
    win = window_px
    sides: list[float] = []
    size = (0, 0)
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            img = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            img = img.astype(float)
            size = (img.shape[1], img.shape[0])
            if pos is None:
                if seed_px is not None and not (0 <= seed_px[0] < img.shape[1]
                                                and 0 <= seed_px[1] < img.shape[0]):
                    raise InputError(
                        f"lies outside the {img.shape[1]}×{img.shape[0]} px frame (X from 0 "
                        f"to {img.shape[1] - 1}, Y from 0 to {img.shape[0] - 1})",
                        source=src, column="--seed-px",
                        value=f"{seed_px[0]:g},{seed_px[1]:g}")
                pos = np.array(seed_px if seed_px is not None else _seed(img), dtype=float)
                vel = np.zeros(2)
                if win is None:
                    win = _first_window(img, pos)
            guess = pos + vel
            m = None
            # the window around the prediction; where the prism is not in it (a fast move,
            # a hidden frame) wider ones around it, up to the whole frame
            for size in (win, 2 * win, 4 * win):
                size = min(size, max(img.shape))
                half = size // 2
                x0 = int(min(max(guess[0] - half, 0), max(img.shape[1] - size, 0)))
                y0 = int(min(max(guess[1] - half, 0), max(img.shape[0] - size, 0)))
                m = _measure(img[y0:y0 + size, x0:x0 + size], x0, y0, point)
                if m is not None and len(sides) > 5:
                    med = float(np.median(sides[-50:]))
                    if abs(m[2] - med) > 0.3 * med:
                        m = None
                if m is not None:
                    break
            lost = m is None
            if lost:
                rows.append((math.nan, math.nan, math.nan, math.nan, True))
                pos, vel = guess, np.zeros(2)
            else:
                u, v, side, sig, _ = m  # type: ignore[misc]
                new = np.array([u, v])
                vel = new - pos if rows and not rows[-1][4] else np.zeros(2)
                pos = new
                sides.append(side)
                rows.append((u, v, side, sig, False))
            if progress and len(rows) % 300 == 0:
                progress(f"  {len(rows)} frames tracked")
    finally:
        cap.release()
    if not rows:
        raise InputError("the video has no frames", source=src)
    arr = np.array([r[:4] for r in rows])
    lost_mask = np.array([r[4] for r in rows])
    if lost_mask.mean() > 0.5:
        raise InputError(f"the prism was lost on {int(lost_mask.sum())} of {len(rows)} "
                         "frames: give --seed-px on the prism", source=src)
    return Track(np.arange(len(rows)), arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3],
                 lost_mask, fps, size)


def rest_frames(track: Track, tol_px: float | None = None) -> tuple[int, int]:
    """Frames at rest before the motion and after it: those within ``tol_px`` of the
    first (last) seen point (default five times the median localisation σ, at least
    0.5 px), counted up to the first frame that is not, and one less (the frame before
    the first visible step already moved a little)."""
    ok = ~track.lost
    u, v = track.u[ok], track.v[ok]
    tol = tol_px if tol_px is not None else max(5 * float(np.median(track.sigma_px[ok])),
                                                0.5)

    def count(a: np.ndarray, b: np.ndarray) -> int:
        d = np.hypot(a - a[0], b - b[0])
        away = np.flatnonzero(d > tol)
        return max(int(away[0]) - 1, 0) if away.size else 0

    frames = track.frame[ok]
    r0 = count(u, v)
    r1 = count(u[::-1], v[::-1])
    # seen-frame counts back to frame numbers
    return int(frames[r0]), int(track.frame[-1] - frames[::-1][r1])

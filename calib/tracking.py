"""Stage "collect", the camera side: the fingertip prism tracked through a video.

The paper's measurement: a 3 × 3 × 1 mm black prism on the fingertip, filmed against a
light background; the fingertip is the prism's centroid (abduction view) or the middle of
its left edge (flexion view), and the pixel/mm ratio comes from the prism's side. Here, per
frame (OpenCV reads the container):

- a window around where the prism was (from a ``seed`` pixel on the first frame, else the
  largest dark square the frame's border does not cut) is split into prism and background
  at the midpoint of their grey levels; the dark blob nearest the prediction, widened by
  the grey edge, is the region measured, against the background as a quadratic surface
  fitted to a band around it (a vignetted or unevenly lit background);
- the centroid is the grey-level-weighted centre of that region (weights ``(bg − I) /
  (bg − fg)``, not clipped: noise averages out and the blurred edge counts by its area, so
  the centre is sub-pixel); its area gives the side (a square face), its turn comes from
  the fourth-order moment ``Σ w (z − z̄)⁴`` (a square's is four-fold), unwrapped frame to
  frame; the left edge's middle is half a side from the centre, normal to the edge that
  faced −u on the first frame (a point fixed on the prism however it turns); a blob whose
  second moments are not a square's (a dark link touching the prism) is not measured;
- the evidence that the face is the prism's: the side of its outline (the area inside the
  midpoint grey, the blur's rounded corners allowed for) beside the weighted side (a
  shadow or glare beside the prism weighs into the one only), and the background's
  structure beyond the pixel noise in the band (a texture biases the weighted centre);
- the localisation σ of that frame follows from the image noise (the background's MAD)
  propagated through the weighted mean;
- a frame where the blob's area departs by more than 30 % from the track's median, or its
  contrast collapses, in the window around the prediction (the last position moved on by
  the last velocity) and in two wider ones, is marked lost (the prism hidden); after lost
  frames only a blob where the prism could have got to is taken (not a decoy nearby).

The pixel/mm ratio is the median side over the prism's size, its σ from the sides'
scatter and the caliper's. On the track: its noise (:func:`noise_px`), the trials of a run
(:func:`motions`), the rest before and after a trial's path (:func:`rest_frames`), the
frames until the path was complete (:func:`moving_frames`), one-frame jumps
(:func:`despiked`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from spfinger.kinematics.errors import InputError

__all__ = ["Track", "cropped", "despiked", "motions", "moving_frames", "noise_px", "rest_frames",
           "track_video"]

POINTS = ("centroid", "left_edge")


@dataclass(frozen=True)
class Track:
    """A tracked video.

    Attributes
    ----------
    frame : (F,) frame index. u, v : (F,) px, the tracked point (NaN where lost).
    side_px, sigma_px : (F,) the prism's side and the point's localisation σ, px.
    lost : (F,) bool. fps : the container's rate. size : (width, height) px.
    jumps : frames marked lost because the prism seemed to jump (something else measured).
    dropped : frames missing from the container's time base (inserted as lost).
    outline_px : (F,) the side of the prism's outline (the pixels darker than the midpoint
        grey), px: beside the grey-weighted ``side_px``, the evidence that the face is a
        clean dark square (a shadow or glare beside it weighs into the one, not the other).
    texture : (F,) the background's structure around the prism beyond the pixel noise,
        over the contrast (a textured or printed background biases the point).
    """

    frame: np.ndarray
    u: np.ndarray
    v: np.ndarray
    side_px: np.ndarray
    sigma_px: np.ndarray
    lost: np.ndarray
    fps: float
    size: tuple[int, int]
    jumps: int = 0
    dropped: int = 0
    outline_px: np.ndarray | None = None
    texture: np.ndarray | None = None

    def outline_ratio(self) -> float:
        """The median grey-weighted side over the median outline side (1 for a clean
        square face; NaN when the outline was not measured)."""
        if self.outline_px is None:
            return math.nan
        ok = ~self.lost
        return float(np.median(self.side_px[ok]) / np.median(self.outline_px[ok]))

    def px_per_mm(self, prism_mm: float = 3.0, prism_sigma_mm: float = 0.01
                  ) -> tuple[float, float]:
        """The ratio from the median side, and its σ (sides' scatter and the caliper)."""
        s = self.side_px[~self.lost]
        side = float(np.median(s))
        rel = math.hypot(float(np.std(s)) / math.sqrt(len(s)) / side,
                         prism_sigma_mm / prism_mm)
        k = side / prism_mm
        return k, k * rel


class _Face(NamedTuple):
    """The prism's face measured on one frame: centre ``u, v``, ``side`` and localisation
    ``sigma`` (px), ``contrast`` (grey levels), ``turn`` modulo 90° (rad, in (−45°, 45°]),
    the side of its ``outline`` (px) and the background's ``texture`` (structure beyond
    the pixel noise around it, over the contrast)."""

    u: float
    v: float
    side: float
    sigma: float
    contrast: float
    turn: float
    outline: float
    texture: float


def _measure(img: np.ndarray, x0: int, y0: int, near: tuple[float, float] | None = None
             ) -> _Face | None:
    """The prism's face in ``img`` (a window whose top-left pixel is (x0, y0) of the
    frame, see :class:`_Face`); None
    when no prism is there, or when what is there is not a square (a dark link touching
    the prism makes an elongated blob). ``near`` (frame px): the dark blob nearest
    it is measured (another dark thing in the window is not the prism), else the largest."""
    import cv2

    bg0, fg0 = np.percentile(img, 90), np.percentile(img, 1)
    if bg0 - fg0 < 20:
        return None
    dark = (img < 0.5 * (bg0 + fg0)).astype(np.uint8)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(dark, connectivity=8)
    if n < 2:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if near is not None:
        big = [j for j in range(1, n) if stats[j, cv2.CC_STAT_AREA] >= 16] or [k]
        k = min(big, key=lambda j: math.hypot(cents[j][0] + x0 - near[0],
                                              cents[j][1] + y0 - near[1]))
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
    # the background under the prism: a quadratic surface through a band around it (a
    # vignetted or unevenly lit background is not one grey level; a level taken from the
    # whole window would weigh its slope into the centre and the side)
    band = (cv2.dilate(region.astype(np.uint8), np.ones((2 * grow + 1, 2 * grow + 1),
                                                        np.uint8)) > 0) & ~region
    by, bx = np.nonzero(band)
    if len(bx) > 30:
        cx, cy = float(xs.mean()), float(ys.mean())

        def terms(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            x, y = (x - cx) / side0, (y - cy) / side0
            return np.column_stack([np.ones_like(x), x, y, x * x, x * y, y * y])

        coef, *_ = np.linalg.lstsq(terms(bx, by), img[by, bx], rcond=None)
        bgxy = terms(xs, ys) @ coef
        c = float(coef[0]) - fg            # the contrast where the prism is
        if c < 20:
            return None
    else:
        bgxy = np.full(len(xs), bg)
    w = (bgxy - img[ys, xs]) / np.maximum(bgxy - fg, 1.0)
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
    # a square's second moments are isotropic (μ20 = μ02, μ11 = 0) at any turn: a blob
    # that is not (the prism and a dark link touching it) is not the prism
    m20 = float((w * (xs - u) ** 2).sum())
    m02 = float((w * (ys - v) ** 2).sum())
    m11 = float((w * (xs - u) * (ys - v)).sum())
    if math.hypot(m20 - m02, 2 * m11) > _ANISOTROPY * (m20 + m02):
        return None
    # structure of the background at the prism's scale (texture: what the quadratic
    # leaves in the band beyond the pixel noise, which adjacent pixels' differences give)
    texture = 0.0
    if len(bx) > 30:
        res = np.zeros(img.shape)
        res[by, bx] = img[by, bx] - terms(bx, by) @ coef
        pair = band[:, 1:] & band[:, :-1]
        mad = 1.4826 * float(np.median(np.abs(res[band] - np.median(res[band]))))
        diff = (res[:, 1:] - res[:, :-1])[pair]
        white = 1.4826 * float(np.median(np.abs(diff))) / math.sqrt(2)
        texture = math.sqrt(max(mad**2 - white**2, 0.0)) / c
    # noise of the weights (the background's MAD) through the weighted mean
    rest = img[~region]
    noise = 1.4826 * float(np.median(np.abs(rest - np.median(rest)))) / c
    sig = noise * math.sqrt(float(((xs - u) ** 2 + (ys - v) ** 2).sum()) / 2) / area
    # the outline: the area darker than the midpoint grey, each pixel by where the weight
    # crosses it (a ramp ±0.15 around 0.5: sub-pixel on a blurred edge); the face's grey
    # edge counts the same into both, a shadow's or glare's partial weights only into
    # the weighted area
    # — less the corners the blur rounds off: a Gaussian blur σ takes 0.88 σ² from each
    # corner inside the midpoint line, σ measured on the edges themselves (each edge's
    # Σ w(1 − w) is its length × σ/√π)
    wc = np.clip(w, 0.0, 1.0)
    blur = math.sqrt(math.pi) * float((wc * (1 - wc)).sum()) / (4 * side)
    inside = float(np.clip((w - 0.5) / 0.3 + 0.5, 0.0, 1.0).sum())
    outline = math.sqrt(inside + 4 * _CORNER_LOSS * blur**2)
    return _Face(u + x0, v + y0, side, sig, c, angle, outline, texture)


#: area inside a Gaussian-blurred corner's midpoint line lost against the sharp corner,
#: per σ² (∫∫ [Φ(x)Φ(y) < ½] over x, y > 0)
_CORNER_LOSS = 0.882


#: the largest anisotropy of a square's second moments accepted: |μ20 − μ02, 2μ11| over
#: μ20 + μ02 is 0 for a square, 0.2 for a 3:2 rectangle (a blur or a pixel grid adds
#: a few hundredths)
_ANISOTROPY = 0.12


#: a point further than this many sides (plus four σ) from the midpoint of its neighbours
#: has jumped
_JUMP_SIDES = 0.25


def _jump_px(side: float, sigma: float) -> float:
    """How far from the midpoint of its neighbours a point may lie, px: a quarter side (no
    fingertip path turns that sharply between two frames) and four σ."""
    return _JUMP_SIDES * side + 4.0 * sigma


def _edge_offset(angle: float, edge: int, side: float) -> tuple[float, float]:
    """From the face's centre to the middle of its edge number ``edge`` (0: the edge along
    +u at no turn, then counter-clockwise in the image's u, v), turned by ``angle``."""
    a = angle + edge * math.pi / 2
    return math.cos(a) * side / 2, math.sin(a) * side / 2


def _left_edge(angle: float) -> int:
    """The edge whose middle has the smallest u at this turn (the paper's left edge)."""
    return min(range(4), key=lambda k: math.cos(angle + k * math.pi / 2))


def _first_window(img: np.ndarray, pos: np.ndarray) -> int:
    """The search window's side: three prism sides, the prism measured in windows of
    growing size around the seed (a whole frame's grey levels hide a small prism)."""
    for size in (40, 80, 160, 320, 640):
        x0, y0 = int(max(pos[0] - size / 2, 0)), int(max(pos[1] - size / 2, 0))
        m = _measure(img[y0:y0 + size, x0:x0 + size], x0, y0)
        if m is not None:
            return max(int(3 * m.side), 40)
    return 200


#: a square's four-fold moment |Σ z⁴| / Σ |z|⁴ is 0.40 (0.2 with the corners blurred
#: round on a small prism), a disc's 0, a clutter of dark blobs' below 0.07
_SQUARE_FOUR = 0.15


def _seed(img: np.ndarray) -> tuple[float, float]:
    """The largest dark square of the first frame (no click given): of the blobs darker
    than midway between the darkest grey and the median, those with a square's four-fold
    moment and their enclosing rectangle's sides within 25 % of each other (a disc has
    none, a link's bar is long; a blob the frame's border cuts is not judged) — other dark
    things in the view are not the prism."""
    import cv2

    thr = 0.5 * (np.percentile(img, 0.5) + np.median(img))
    n, labels, stats, cents = cv2.connectedComponentsWithStats((img < thr).astype(np.uint8))
    best, best_area = None, 0
    for k in range(1, n):
        area = int(stats[k, cv2.CC_STAT_AREA])
        if area < 16 or area <= best_area:
            continue
        x, y, w, h = (int(stats[k, i]) for i in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP,
                                                  cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
        if x == 0 or y == 0 or x + w == img.shape[1] or y + h == img.shape[0]:
            continue                    # cut by the frame: its shape is the frame's
        ys, xs = np.nonzero(labels[y:y + h, x:x + w] == k)
        (_, _), (rw, rh), _ = cv2.minAreaRect(np.column_stack([xs, ys]).astype(np.float32))
        z = (xs - xs.mean()) + 1j * (ys - ys.mean())
        four = float(abs((z**4).sum()) / max(float((np.abs(z) ** 4).sum()), 1e-9))
        if four >= _SQUARE_FOUR and min(rw + 1, rh + 1) / max(rw + 1, rh + 1) >= 0.75:
            best, best_area = k, area
    if best is None:
        raise InputError("no dark square (the prism) found on the first frame (hidden, "
                         "touching a dark link, or on a dark background): give --seed-px "
                         "X,Y on it")
    return float(cents[best][0]), float(cents[best][1])


def track_video(path: str | os.PathLike[str], *, point: str = "centroid",
                seed_px: tuple[float, float] | None = None, window_px: int | None = None,
                progress: Callable[[str], None] | None = None) -> Track:
    """Track the prism through a video file (see the module docstring).

    The tracked point is defined on the prism, not anew on each frame: the face's turn is
    followed through the video (unwrapped frame to frame), and ``left_edge`` is the middle
    of the edge that is leftmost on the first frame, wherever the prism turns after that
    (the leftmost edge of each frame jumps by a side's half-diagonal as the face passes
    45°). Jumps are found afterwards, on a path's frames (:func:`despiked`): a video of a
    collect run moves between poses too fast for a check while tracking.
    The frames' times come from the container: frames it skipped (a dropped frame) are
    inserted as lost, so frame numbers stay on the video's time base.

    Parameters
    ----------
    point : ``centroid`` (the abduction view) or ``left_edge`` (the flexion view).
    seed_px : (u, v) of the prism on the first frame (default: found).
    window_px : side of the search window (default: 3× the prism's side, at least 40).

    Raises
    ------
    InputError
        A file OpenCV cannot read, a video shorter than its container states (truncated),
        a seed off the frame, no prism on the first frame, or the prism lost on more than
        half the frames.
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
    stated = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    rows: list[tuple[float, float, float, float, float, float, bool]] = []
    stamps: list[float] = []
    pos = vel = None
    turn: float | None = None
    edge = 0
    win = window_px
    sides: list[float] = []
    size = (0, 0)
    seen: tuple[np.ndarray, np.ndarray] | None = None   # last seen centre and velocity
    gap = 0                                             # frames since
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            stamps.append(float(cap.get(cv2.CAP_PROP_POS_MSEC)) / 1e3)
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
            # after frames without the prism, only a blob where it could have got to since
            # (another dark thing in the view is not taken over)
            reach = None
            if gap and seen is not None:
                ahead = seen[0] + seen[1] * (gap + 1)
                reach = (ahead, 2.0 * float(np.median(sides[-50:]))
                         + 2.0 * float(np.hypot(*seen[1])) * (gap + 1))
            # the window around the prediction; where the prism is not in it (a fast move,
            # a hidden frame) wider ones around it, up to the whole frame
            for wsize in (win, 2 * win, 4 * win):
                wsize = min(wsize, max(img.shape))
                half = wsize // 2
                x0 = int(min(max(guess[0] - half, 0), max(img.shape[1] - wsize, 0)))
                y0 = int(min(max(guess[1] - half, 0), max(img.shape[0] - wsize, 0)))
                m = _measure(img[y0:y0 + wsize, x0:x0 + wsize], x0, y0,
                             near=(float(guess[0]), float(guess[1])))
                if m is not None and len(sides) > 5:
                    med = float(np.median(sides[-50:]))
                    if abs(m.side - med) > 0.3 * med:
                        m = None
                if m is not None and reach is not None and math.hypot(
                        m.u - reach[0][0], m.v - reach[0][1]) > reach[1]:
                    m = None
                if m is not None:
                    break
            if m is None:
                rows.append((math.nan,) * 6 + (True,))
                pos, vel = guess, np.zeros(2)
                gap += 1
                continue
            u, v, side, sig, _, ang, outline, texture = m
            # the face's turn, unwrapped: of the estimates 90° apart, the one nearest the
            # last (the prism turns far less than 45° between two frames)
            if turn is None:
                turn = ang
                edge = _left_edge(ang) if point == "left_edge" else 0
            else:
                turn = ang + round((turn - ang) / (math.pi / 2)) * (math.pi / 2)
            new = np.array([u, v])
            vel = new - pos if rows and not rows[-1][6] else np.zeros(2)
            pos = new
            seen, gap = (new, vel), 0
            sides.append(side)
            if point == "left_edge":
                du, dv = _edge_offset(turn, edge, side)
                u, v = u + du, v + dv
            rows.append((u, v, side, sig, outline, texture, False))
            if progress and len(rows) % 300 == 0:
                progress(f"  {len(rows)} frames tracked")
    finally:
        cap.release()
    if not rows:
        raise InputError("the video has no frames", source=src)
    if stated > 0 and len(rows) < stated:
        raise InputError(f"ends after {len(rows)} of the {stated} frames its container "
                         "states: a truncated or damaged file (copy it again from the "
                         "camera)", source=src)
    frame = _frame_numbers(np.array(stamps), fps)
    n = int(frame[-1]) + 1
    arr = np.full((n, 6), math.nan)
    lost_mask = np.ones(n, dtype=bool)
    arr[frame] = np.array([r[:6] for r in rows])
    lost_mask[frame] = np.array([r[6] for r in rows])
    if lost_mask.mean() > 0.5:
        raise InputError(f"the prism was lost on {int(lost_mask.sum())} of {n} "
                         "frames: give --seed-px on the prism", source=src)
    return Track(np.arange(n), arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], lost_mask, fps,
                 size, dropped=n - len(rows), outline_px=arr[:, 4], texture=arr[:, 5])


def _frame_numbers(stamps: np.ndarray, fps: float) -> np.ndarray:
    """Each decoded frame's number on the video's time base: its container time × fps
    (a dropped frame leaves a gap), or simply the decoding order where the container
    gives no usable times (all zero, or not increasing)."""
    order = np.arange(len(stamps))
    if len(stamps) < 2 or not np.all(np.isfinite(stamps)):
        return order
    idx = np.round((stamps - stamps[0]) * fps).astype(int)
    if np.any(np.diff(idx) < 1) or np.any(np.abs((stamps - stamps[0]) * fps - idx) > 0.25):
        return order
    return idx


def noise_px(track: Track) -> float:
    """The track's localisation noise per axis, px, measured on the track itself: the
    robust spread (MAD) of the second differences of consecutive seen frames, which is the
    noise × √6 both at rest and at a steady speed (codecs, shake and texture included, as
    the image-noise σ of each frame is not)."""
    ok = ~track.lost
    f = track.frame[ok]
    p = np.column_stack([track.u[ok], track.v[ok]])
    run = (f[2:] - f[1:-1] == 1) & (f[1:-1] - f[:-2] == 1)
    d2 = (p[2:] - 2 * p[1:-1] + p[:-2])[run]
    if len(d2) < 5:
        return float(np.median(track.sigma_px[ok]))
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    return float(1.4826 * np.sqrt(np.mean(mad**2)) / math.sqrt(6))


#: a departure from rest counts once this many frames in a row lie beyond the threshold
_PERSIST = 3
#: frames in a row within the threshold that make a rest
_REST_WINDOW = 5


def rest_frames(track: Track, *, step_px: float | None = None) -> tuple[int, int]:
    """Frames at rest before the motion and after it, found on the track.

    A frame is still where the point stays within a threshold of where it rests. The
    threshold is four times the noise the track shows (:func:`noise_px`: the image's noise
    and the finger's own dither at rest), at least 0.05 px, and at most 40 % of ``step_px``,
    the path's step per frame (speed × px/mm / fps): a finger that starts at the path's
    speed, behind a velocity loop's lag, has moved about half a step on the motion's first
    frame, and is seen there whatever the noise.

    The start: the motion's first frame is the last still frame before the path — the last
    frame of :data:`_REST_WINDOW` in a row within the threshold of their mean before the
    point first lies 15 % of its whole excursion away. A finger still settling from its
    approach when the rest begins (creeping a fraction of a millimetre) is then not taken
    for the path's start. The end: the rest is the frames within the threshold of where
    the point comes to rest, until :data:`_PERSIST` frames in a row lie beyond it.

    What a camera sees: a dead time between the command and the first motion (backlash
    taken up at the start) is not visible; the motion starts where the prism moves.

    Returns
    -------
    (R0, R1): frames at rest before the motion's first frame, and after its last.

    Raises
    ------
    InputError
        When the track never leaves its first position, or never comes to rest at the
        end (no motion, or a video cut before the motion ended): give --rest-frames.
    """
    ok = ~track.lost
    f = track.frame[ok]
    p = np.column_stack([track.u[ok], track.v[ok]])
    tau = max(4.0 * noise_px(track), 0.05)
    if step_px is not None and 0.4 * step_px > 0.05:
        tau = min(tau, 0.4 * float(step_px))

    def departure(q: np.ndarray) -> int | None:
        """Index of the first of _PERSIST frames in a row beyond tau from the rest."""
        ref = q[0]
        for _ in range(3):          # the rest's mean, refined as its frames are known
            far = np.hypot(*(q - ref).T) > tau
            run = np.convolve(far, np.ones(_PERSIST, int), "valid") == _PERSIST
            hits = np.flatnonzero(run)
            if not hits.size:
                return None
            ref = q[: hits[0]].mean(axis=0) if hits[0] > 0 else q[0]
        return int(hits[0])

    def last_still(q: np.ndarray) -> int | None:
        """Index of the last still frame before the point is 15 % of its excursion away."""
        ext = np.hypot(*(q - q[0]).T)
        far = np.flatnonzero(ext > max(0.15 * float(ext.max()), 3.0 * tau))
        if not far.size:
            return None
        for k in range(int(far[0]) - 1, -1, -1):
            w = q[max(0, k - _REST_WINDOW + 1): k + 1]
            if np.all(np.hypot(*(w - w.mean(axis=0)).T) <= tau):
                return k
        return 0

    k0 = last_still(p)
    c1 = departure(p[::-1])
    if k0 is None or c1 is None:
        raise InputError("the prism never leaves its first position: no motion found (give "
                         "--rest-frames and --moving-frames)")
    # from the rest's first frame, the departure from the rest's mean (two still frames
    # a step apart at the start are a start, not a rest)
    s0 = max(0, k0 - _REST_WINDOW + 1)
    c0 = departure(p[s0:])
    k0 = s0 + (c0 - 1 if c0 else 0)
    r0 = int(f[k0] - track.frame[0])
    r1 = int(track.frame[-1] - f[::-1][c1]) - 1
    if r0 + r1 > len(track.frame) - 2:
        raise InputError("no rest found at the start or the end of the video (it starts or "
                         "ends in motion): give --rest-frames R0,R1 and --moving-frames N")
    return r0, r1


def moving_frames(track: Track, rest: tuple[int, int], *, path_length_px: float,
                  tolerance_px: float) -> int:
    """Frames from the motion's first until the path was complete: the first frame, past
    half the path's length, where the point is within ``tolerance_px`` of where it comes to
    rest (per axis, as Algorithm 2's 0.1 mm stop is), counted from the motion's first frame.
    The finger then still creeps the last fraction of a millimetre, which belongs to
    neither the path nor the rest; a planner that slows down is measured as it ran. The
    first frame seen within the tolerance is the first after the stop: the frames before
    it are the ones counted.

    Parameters
    ----------
    rest : (R0, R1) of :func:`rest_frames`.
    path_length_px : the path's length in the image (mm × px/mm).
    tolerance_px : the stop's tolerance in the image (0.1 mm × px/mm), widened by the
        noise where that is larger.
    """
    r0, r1 = rest
    n = len(track.frame)
    ok = ~track.lost
    u = np.interp(track.frame, track.frame[ok], track.u[ok])
    v = np.interp(track.frame, track.frame[ok], track.v[ok])
    end = np.array([u[n - r1:].mean(), v[n - r1:].mean()]) if r1 > 0 else \
        np.array([u[-1], v[-1]])
    # arc length of the motion, over steps longer than the noise (rest dither adds none)
    step = np.hypot(np.diff(u[r0:]), np.diff(v[r0:]))
    tol = max(float(tolerance_px), 3.0 * noise_px(track))
    arc = np.concatenate([[0.0], np.cumsum(np.where(step > tol, step, 0.0))])
    near = (np.abs(u[r0:] - end[0]) <= tol) & (np.abs(v[r0:] - end[1]) <= tol)
    done = np.flatnonzero(near & (arc >= 0.5 * path_length_px))
    last = n - r1 - r0              # every frame of the motion
    # the first frame seen within the tolerance is the first after the moment it held
    return int(min(max(done[0], 2), last)) if done.size else last


def cropped(track: Track, first: int, last: int) -> Track:
    """The frames ``first..last`` (positions in the track) as a track of their own (their
    frame numbers kept)."""
    sl = slice(first, last + 1)
    return Track(track.frame[sl], track.u[sl], track.v[sl], track.side_px[sl],
                 track.sigma_px[sl], track.lost[sl], track.fps, track.size,
                 jumps=track.jumps, dropped=track.dropped,
                 outline_px=None if track.outline_px is None else track.outline_px[sl],
                 texture=None if track.texture is None else track.texture[sl])


def motions(track: Track, *, step_px: float | None = None, min_rest: int = 6
            ) -> list[tuple[int, int]]:
    """The motions of a track between rests: (first, last) frame numbers of each run of
    moving frames, a rest being at least ``min_rest`` frames in a row whose centred step
    stays below the threshold of :func:`rest_frames` (four times the track's noise, at
    most 40 % of the path's ``step_px``). A video of a run holds the move to the path's
    start, then per trial the path between two rests."""
    ok = ~track.lost
    u = np.interp(track.frame, track.frame[ok], track.u[ok])
    v = np.interp(track.frame, track.frame[ok], track.v[ok])
    tau = max(4.0 * noise_px(track), 0.05)
    if step_px is not None and 0.4 * step_px > 0.05:
        tau = min(tau, 0.4 * float(step_px))
    # a frame moves when it lies beyond the threshold from the frame min_rest/2 back or on
    # (a slow creep is a rest; a path at its speed is not)
    half = max(min_rest // 2, 1)
    n = len(u)
    idx = np.arange(n)
    back = np.clip(idx - half, 0, n - 1)
    ahead = np.clip(idx + half, 0, n - 1)
    d = np.maximum(np.hypot(u - u[back], v - v[back]), np.hypot(u - u[ahead], v - v[ahead]))
    moving = d > tau * half ** 0.5 + tau
    out: list[tuple[int, int]] = []
    start = None
    still = 0
    for f in range(n):
        if moving[f]:
            if start is None:
                start = f
            still = 0
            last = f
        elif start is not None:
            still += 1
            if still >= min_rest:
                out.append((start, last))
                start, still = None, 0
    if start is not None:
        out.append((start, last))
    return out


def despiked(track: Track) -> Track:
    """The track with its jumps marked lost (and counted in ``jumps``): a seen frame that
    lies further from the midpoint of its seen neighbours than :func:`_jump_px` allows (a
    quarter side and four σ; the fingertip's own acceleration along a path stays far
    below) is something else measured for a frame (a shadow, a link, a flipped edge)."""
    lost = track.lost.copy()
    jumps = 0
    seen = np.flatnonzero(~lost)
    p = np.column_stack([track.u, track.v])
    side = float(np.median(track.side_px[seen])) if seen.size else 0.0
    sig = float(np.median(track.sigma_px[seen])) if seen.size else 0.0
    for a, f, b in zip(seen[:-2], seen[1:-1], seen[2:], strict=True):
        if b - a != 2:               # neighbours on both sides, one frame away
            continue
        mid = 0.5 * (p[a] + p[b])
        if float(np.hypot(*(p[f] - mid))) > _jump_px(side, sig):
            lost[f] = True
            jumps += 1
    u = np.where(lost, np.nan, track.u)
    v = np.where(lost, np.nan, track.v)
    return Track(track.frame, u, v, track.side_px, track.sigma_px, lost, track.fps,
                 track.size, jumps=track.jumps + jumps, dropped=track.dropped,
                 outline_px=track.outline_px, texture=track.texture)

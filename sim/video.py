"""Videos of the fingertip prism, as the paper's camera would film them.

The paper glued a 3 × 3 × 1 mm black prism to the fingertip and filmed one plane at 30
fps; the fingertip is the prism's centroid (abduction) or the middle of its left edge
(flexion). Here each frame draws the prism's square face, turned with the distal phalanx,
at the camera's projection of the true tip (orthographic, as :class:`Camera` is), with
the grey edge the paper saw (a Gaussian blur), sensor noise, and optionally frames where
something hides the prism. Frames are cropped to the region the tip visits; the crop's
origin in the camera's pixels is returned, so a track of the video maps back.

Written losslessly (FFV1 in AVI) by OpenCV, so the tests measure the tracker, not a codec.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass

import numpy as np

__all__ = ["RenderedVideo", "film_tips", "prism_reference", "render_prism_video"]


@dataclass(frozen=True)
class RenderedVideo:
    """What was rendered.

    Attributes
    ----------
    truth_px : (F, 2) the reference point (centroid or left-edge midpoint) in video pixels.
    side_px : the prism's side, px. origin_px : (2,) camera pixel of the video's (0, 0).
    lost : (F,) bool, frames where the prism is hidden. fps : Hz.
    """

    truth_px: np.ndarray
    side_px: float
    origin_px: np.ndarray
    lost: np.ndarray
    fps: float


def prism_reference(center: np.ndarray, angle: float, side: float, point: str) -> np.ndarray:
    """The tracked point of a square face (centre (2,), turned by ``angle`` rad, side px):
    its centre, or (``left_edge``) the midpoint of the edge with the smallest u."""
    if point == "centroid":
        return np.asarray(center, dtype=float)
    c, s = math.cos(angle), math.sin(angle)
    mids = [np.array([c, s]) * side / 2, np.array([-s, c]) * side / 2]
    cands = [center + m for m in mids] + [center - m for m in mids]
    return min(cands, key=lambda p: p[0])


def _coverage(center: np.ndarray, angle: float, side: float, x0: int, y0: int,
              w: int, h: int, ss: int = 4) -> np.ndarray:
    """Area fraction (h, w) of each pixel inside the turned square (``ss``² samples)."""
    off = (np.arange(ss) + 0.5) / ss - 0.5
    xs = (x0 + np.arange(w))[None, :, None, None] + off[None, None, None, :]
    ys = (y0 + np.arange(h))[:, None, None, None] + off[None, None, :, None]
    dx, dy = xs - center[0], ys - center[1]
    c, s = math.cos(angle), math.sin(angle)
    a, b = c * dx + s * dy, -s * dx + c * dy
    inside = (np.abs(a) <= side / 2) & (np.abs(b) <= side / 2)
    return inside.mean(axis=(2, 3))


def render_prism_video(path: str | os.PathLike[str], pixels: np.ndarray,
                       angles: np.ndarray, *, side_px: float, point: str = "centroid",
                       fps: float = 30.0, blur_px: float = 1.5, noise: float = 2.0,
                       background: float = 200.0, prism: float = 30.0,
                       lost: np.ndarray | None = None, margin_px: int | None = None,
                       seed: int = 0) -> RenderedVideo:
    """Render the prism at the camera pixels of the tip (F, 2) into a video.

    Parameters
    ----------
    pixels : (F, 2) the camera's noise-free pixels of the true tip: the prism's reference
        point (``point``: ``centroid`` or ``left_edge``) is put there.
    angles : (F,) rad, the prism's turn in the image (the distal phalanx's).
    side_px : the prism's side in pixels (its 3 mm × the camera's px/mm).
    blur_px : σ of the grey edge (the paper saw 2–5 px of grey).
    noise : σ of the sensor noise, grey levels. background, prism : grey levels.
    lost : (F,) bool, frames where a grey blob hides the prism.
    """
    import cv2

    pixels = np.asarray(pixels, dtype=float)
    n = len(pixels)
    lost = np.zeros(n, dtype=bool) if lost is None else np.asarray(lost, dtype=bool)
    margin = int(margin_px if margin_px is not None else 2 * side_px + 10)
    lo = np.floor(pixels.min(axis=0)) - margin
    hi = np.ceil(pixels.max(axis=0)) + margin
    w, h = (int(v) for v in (hi - lo))
    w, h = w + w % 2, h + h % 2
    rng = np.random.default_rng(seed)
    truth = pixels - lo
    half = int(math.ceil(side_px * 0.75 + 4 * blur_px + 2))
    path = os.fspath(path)
    fd, tmp = tempfile.mkstemp(suffix=".avi", dir=os.path.dirname(os.path.abspath(path)))
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)          # as a plain open() would have made it
    writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"FFV1"), fps, (w, h), False)
    if not writer.isOpened():
        os.unlink(tmp)
        raise RuntimeError("OpenCV cannot write FFV1 video here")
    done = False
    try:
        for f in range(n):
            frame = np.full((h, w), background)
            ref, ang = truth[f], float(angles[f])
            # the centre that puts the reference point where it belongs
            centre = ref - (prism_reference(ref, ang, side_px, point) - ref)
            x0, y0 = int(centre[0]) - half, int(centre[1]) - half
            cov = _coverage(centre, ang, side_px, x0, y0, 2 * half, 2 * half)
            patch = background - (background - prism) * cov
            if blur_px > 0:
                patch = cv2.GaussianBlur(patch, (0, 0), blur_px)
            frame[y0:y0 + 2 * half, x0:x0 + 2 * half] = patch
            if lost[f]:
                cv2.circle(frame, (int(centre[0]), int(centre[1])), int(side_px),
                           background * 0.9, -1)
            frame += rng.normal(0.0, noise, frame.shape)
            writer.write(np.clip(np.rint(frame), 0, 255).astype(np.uint8))
        done = True
    finally:
        writer.release()
        if not done:
            os.unlink(tmp)
    os.replace(tmp, path)
    return RenderedVideo(truth, float(side_px), lo, lost, fps)


def film_tips(path: str | os.PathLike[str], truth: object, camera: object, tips: np.ndarray,
              *, seed: int = 0, **kwargs: object) -> RenderedVideo:
    """Render the prism at true tips (F, 3) mm, one per frame, as ``camera`` films its
    plane: the tracked point as the paper took it (flexion: the middle of the left edge;
    abduction: the centroid), the prism turned with the distal phalanx (q2 + q3 + q4 in
    the flexion view, q1 in the abduction view), its side the camera's ratio × 3 mm."""
    from spfinger.kinematics import FingerModel

    plane = camera.plane  # type: ignore[attr-defined]
    q = FingerModel(truth).joints_from_tip(tips)  # type: ignore[arg-type]
    angles = q[:, 1] + q[:, 2] + q[:, 3] if plane == "flexion" else q[:, 0]
    return render_prism_video(
        path, camera.project(tips), angles,  # type: ignore[attr-defined]
        side_px=camera.px_per_mm * camera.prism_mm,  # type: ignore[attr-defined]
        point="left_edge" if plane == "flexion" else "centroid",
        fps=camera.fps, seed=seed, **kwargs)  # type: ignore[attr-defined,arg-type]

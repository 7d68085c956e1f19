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

import contextlib
import math
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["LensDistortion", "RenderedVideo", "film_tips", "leftmost_edge", "prism_reference",
           "render_checkerboard_video", "render_prism_video"]


@dataclass(frozen=True)
class LensDistortion:
    """A lens that bends the ideal image: OpenCV's model, camera matrix K (3, 3) px in the
    video's frame and coefficients (k1, k2, p1, p2, k3)."""

    K: np.ndarray
    dist: np.ndarray

    @staticmethod
    def radial(size: tuple[int, int], k1: float, k2: float = 0.0) -> LensDistortion:
        """A radial lens for a frame of ``size`` (w, h): the principal point at its middle,
        the focal length its larger side (a moderate field of view)."""
        w, h = size
        f = float(max(w, h))
        return LensDistortion(np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]]),
                              np.array([k1, k2, 0.0, 0.0, 0.0]))

    def maps(self, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """For every pixel of the distorted frame, where it comes from in the ideal one."""
        import cv2

        w, h = size
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
        pts = np.stack([xs.ravel(), ys.ravel()], axis=1)[:, None, :]
        und = cv2.undistortPoints(pts, self.K, self.dist, P=self.K).reshape(h, w, 2)
        return und[..., 0].astype(np.float32), und[..., 1].astype(np.float32)

    def distort_px(self, points: np.ndarray) -> np.ndarray:
        """Ideal pixels (n, 2) → where this lens shows them (n, 2)."""
        import cv2

        K, f = self.K, np.array([self.K[0, 0], self.K[1, 1]])
        c = np.array([K[0, 2], K[1, 2]])
        norm = np.column_stack([(np.asarray(points) - c) / f, np.ones(len(points))])
        out, _ = cv2.projectPoints(norm, np.zeros(3), np.zeros(3), K, self.dist)
        return out[:, 0, :]


@dataclass(frozen=True)
class RenderedVideo:
    """What was rendered.

    Attributes
    ----------
    truth_px : (F, 2) the reference point (centroid or left-edge midpoint) in video pixels.
    side_px : the prism's side, px. origin_px : (2,) camera pixel of the video's (0, 0).
    lost : (F,) bool, frames where the prism is hidden. fps : Hz. lens : the distortion
    the frames went through (None: an ideal lens). size : (width, height) px.
    """

    truth_px: np.ndarray
    side_px: float
    origin_px: np.ndarray
    lost: np.ndarray
    fps: float
    lens: LensDistortion | None = None
    size: tuple[int, int] = (0, 0)


@contextlib.contextmanager
def _ffv1(path: str | os.PathLike[str], fps: float, size: tuple[int, int]) -> Iterator[Any]:
    """An OpenCV writer of grey FFV1 frames into a temporary file beside ``path``, renamed
    over it only when the body succeeds (removed otherwise)."""
    import cv2

    path = os.fspath(path)
    fd, tmp = tempfile.mkstemp(suffix=".avi", dir=os.path.dirname(os.path.abspath(path)))
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)          # as a plain open() would have made it
    writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"FFV1"), fps, size, False)
    done = False
    try:
        if not writer.isOpened():
            raise RuntimeError("OpenCV cannot write FFV1 video here")
        yield writer
        done = True
    finally:
        writer.release()
        if not done:
            os.unlink(tmp)
    os.replace(tmp, path)


def prism_reference(center: np.ndarray, angle: float, side: float, point: str,
                    edge: int | None = None) -> np.ndarray:
    """The tracked point of a square face (centre (2,), turned by ``angle`` rad, side px):
    its centre, or (``left_edge``) the midpoint of edge number ``edge`` (0: the edge along
    +u at no turn, then counter-clockwise in u, v: a point fixed on the prism), by default
    the edge with the smallest u at this turn."""
    if point == "centroid":
        return np.asarray(center, dtype=float)
    if edge is None:
        edge = leftmost_edge(angle)
    a = angle + edge * math.pi / 2
    return np.asarray(center, dtype=float) + np.array([math.cos(a), math.sin(a)]) * side / 2


def leftmost_edge(angle: float) -> int:
    """The number of the face's edge (see :func:`prism_reference`) whose middle has the
    smallest u at the turn ``angle``."""
    return min(range(4), key=lambda k: math.cos(angle + k * math.pi / 2))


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
                       lens_k1: float = 0.0, seed: int = 0) -> RenderedVideo:
    """Render the prism at the camera pixels of the tip (F, 2) into a video.

    Parameters
    ----------
    pixels : (F, 2) the camera's noise-free pixels of the true tip: the prism's reference
        point (``point``: ``centroid`` or ``left_edge``) is put there.
    angles : (F,) rad, the prism's turn in the image (the distal phalanx's, continuous).
        The ``left_edge`` point is the middle of the edge leftmost on the first frame, a
        point fixed on the prism (:func:`prism_reference`).
    side_px : the prism's side in pixels (its 3 mm × the camera's px/mm).
    blur_px : σ of the grey edge (the paper saw 2–5 px of grey).
    noise : σ of the sensor noise, grey levels. background, prism : grey levels.
    lost : (F,) bool, frames where a grey blob hides the prism.
    lens_k1 : radial distortion of the lens (:meth:`LensDistortion.radial` for this frame):
        every frame is bent by it; ``truth_px`` stays the ideal pixels, ``lens`` says which.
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
    lens = LensDistortion.radial((w, h), lens_k1) if lens_k1 else None
    maps = lens.maps((w, h)) if lens is not None else None
    # the tracked edge is the one leftmost on the first frame, and stays that edge of the
    # prism (glued to the distal phalanx) however far the phalanx turns
    edge = leftmost_edge(float(angles[0])) if n else 0
    with _ffv1(path, fps, (w, h)) as writer:
        for f in range(n):
            frame = np.full((h, w), background)
            ref, ang = truth[f], float(angles[f])
            # the centre that puts the reference point where it belongs
            centre = ref - (prism_reference(ref, ang, side_px, point, edge) - ref)
            x0, y0 = int(centre[0]) - half, int(centre[1]) - half
            cov = _coverage(centre, ang, side_px, x0, y0, 2 * half, 2 * half)
            patch = background - (background - prism) * cov
            if blur_px > 0:
                patch = cv2.GaussianBlur(patch, (0, 0), blur_px)
            frame[y0:y0 + 2 * half, x0:x0 + 2 * half] = patch
            if lost[f]:
                cv2.circle(frame, (int(centre[0]), int(centre[1])), int(side_px),
                           background * 0.9, -1)
            if maps is not None:
                frame = cv2.remap(frame, maps[0], maps[1], cv2.INTER_LINEAR,
                                  borderValue=background)
            frame += rng.normal(0.0, noise, frame.shape)
            writer.write(np.clip(np.rint(frame), 0, 255).astype(np.uint8))
    return RenderedVideo(truth, float(side_px), lo, lost, fps, lens, (w, h))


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


def render_checkerboard_video(path: str | os.PathLike[str], lens: LensDistortion,
                              size: tuple[int, int], *, pattern: tuple[int, int] = (8, 6),
                              square_mm: float = 10.0, views: int = 30, fps: float = 30.0,
                              noise: float = 2.0, seed: int = 0) -> None:
    """A checkerboard (``pattern`` inner corners, ``square_mm`` squares) held at random
    tilts (about 20°) and positions in front of the camera, through ``lens``: what one
    films to calibrate the lens (``spfinger lens``). Perspective views: the board in mm
    goes to pixels through K [R | t] at a distance where it fills about half the frame."""
    import cv2

    cols, rows = pattern
    ppsq = 40                                   # board texture: px per square
    board = np.zeros(((rows + 1) * ppsq, (cols + 1) * ppsq), np.uint8)
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                board[r * ppsq:(r + 1) * ppsq, c * ppsq:(c + 1) * ppsq] = 230
    board = cv2.copyMakeBorder(board, ppsq, ppsq, ppsq, ppsq, cv2.BORDER_CONSTANT,
                               value=230)
    w, h = size
    f = lens.K[0, 0]
    width_mm = (cols + 3) * square_mm
    depth = f * width_mm / (0.5 * w)
    # board texture px → board mm, with the first inner corner at the origin
    S = np.array([[square_mm / ppsq, 0, -2 * square_mm], [0, square_mm / ppsq,
                                                          -2 * square_mm], [0, 0, 1]])
    maps = lens.maps(size)
    rng = np.random.default_rng(seed)
    with _ffv1(path, fps, (w, h)) as writer:
        for _ in range(views):
            rvec = rng.normal(0.0, 0.35, 3)
            R, _ = cv2.Rodrigues(rvec)
            centre = np.array([(cols - 1) * square_mm / 2, (rows - 1) * square_mm / 2, 0.0])
            shift = np.array([rng.uniform(-0.25, 0.25) * w, rng.uniform(-0.25, 0.25) * h])
            t = np.array([*(shift * depth / f), depth]) - R @ centre
            Hm = lens.K @ np.column_stack([R[:, 0], R[:, 1], t]) @ S
            ideal = cv2.warpPerspective(board, Hm, (w, h), flags=cv2.INTER_AREA,
                                        borderValue=120).astype(float)
            img = cv2.remap(ideal, maps[0], maps[1], cv2.INTER_LINEAR, borderValue=120)
            img += rng.normal(0.0, noise, img.shape)
            writer.write(np.clip(np.rint(img), 0, 255).astype(np.uint8))

"""A camera's lens model from a checkerboard video, to undistort tracked pixels.

The paper's camera is used as an orthographic view of one plane; a real lens bends straight
lines, most at the frame's edges. Film a printed checkerboard (known square size) held at
varied tilts and positions in front of the same camera with the same zoom and focus;
OpenCV finds the inner corners on the frames where the whole board is seen
(``findChessboardCorners``, refined to sub-pixel), and ``calibrateCamera`` fits the
intrinsics and the radial/tangential distortion. :meth:`Lens.undistort_px` then maps a
tracked pixel to where an ideal lens would have put it (in the same pixel units, through
the same camera matrix), before the pixel/mm ratio is applied.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from spfinger.kinematics.errors import InputError
from spfinger.kinematics.fileio import atomic_write_text, read_json

__all__ = ["Lens", "lens_from_checkerboard_video", "load_lens"]


@dataclass(frozen=True)
class Lens:
    """Intrinsics K (3, 3) px, distortion (OpenCV's k1, k2, p1, p2, k3), the frame size,
    and how well the fit explained the corners (RMS px) over how many views."""

    K: np.ndarray
    dist: np.ndarray
    size: tuple[int, int]
    rms_px: float = 0.0
    views: int = 0

    def undistort_px(self, points: np.ndarray) -> np.ndarray:
        """Pixels (n, 2) as seen → as an ideal lens would show them (n, 2); NaN rows stay."""
        import cv2

        p = np.asarray(points, dtype=float)
        out = np.full_like(p, np.nan)
        ok = np.all(np.isfinite(p), axis=1)
        if ok.any():
            src = p[ok].astype(np.float64)[:, None, :]
            out[ok] = cv2.undistortPoints(src, self.K, self.dist, P=self.K)[:, 0, :]
        return out

    def local_scale(self, points: np.ndarray, step_px: float = 2.0) -> np.ndarray:
        """How much the undistortion stretches lengths at pixels (n, 2): (n,), the mean of
        its stretch along u and along v (a small object's size, measured as seen, times
        this is its size through an ideal lens)."""
        p = np.asarray(points, dtype=float)
        h = step_px / 2
        out = []
        for d in (np.array([h, 0.0]), np.array([0.0, h])):
            a, b = self.undistort_px(p + d), self.undistort_px(p - d)
            out.append(np.linalg.norm(a - b, axis=1) / step_px)
        return 0.5 * (out[0] + out[1])

    def to_dict(self) -> dict[str, object]:
        return {"camera_matrix": self.K.tolist(), "distortion": self.dist.tolist(),
                "size": list(self.size), "rms_px": self.rms_px, "views": self.views,
                "model": "OpenCV pinhole with k1, k2, p1, p2, k3"}

    def save(self, path: str | os.PathLike[str]) -> None:
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")


def load_lens(path: str | os.PathLike[str]) -> Lens:
    """Read a lens file written by :meth:`Lens.save` (``spfinger lens``)."""
    d = read_json(path)
    try:
        K = np.array(d["camera_matrix"], dtype=float)
        dist = np.array(d["distortion"], dtype=float).ravel()
        size = (int(d["size"][0]), int(d["size"][1]))
    except (KeyError, TypeError, ValueError, IndexError):
        raise InputError("not a lens file (camera_matrix, distortion, size)",
                         source=os.fspath(path)) from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or dist.size not in (4, 5, 8):
        raise InputError("a lens file's camera_matrix is 3 × 3 and its distortion 4, 5 or "
                         "8 numbers", source=os.fspath(path))
    return Lens(K, dist, size, float(d.get("rms_px", 0.0)), int(d.get("views", 0)))


def lens_from_checkerboard_video(path: str | os.PathLike[str], pattern: tuple[int, int],
                                 square_mm: float, *, every: int = 1, max_views: int = 60,
                                 progress: Callable[[str], None] | None = None) -> Lens:
    """Fit the lens from a checkerboard video.

    Parameters
    ----------
    pattern : inner corners (columns, rows) of the board.
    square_mm : the side of a square.
    every : use every n-th frame; at most ``max_views`` views go into the fit (spread
        over the video).

    Raises
    ------
    InputError
        A file OpenCV cannot read, or fewer than 5 frames where the whole board is found.
    """
    import cv2

    src = os.fspath(path)
    if not os.path.isfile(src):
        raise InputError("no such file", source=src)
    cap = cv2.VideoCapture(src)
    if not cap.isOpened():
        raise InputError("not a video OpenCV can read", source=src)
    cols, rows = pattern
    obj = np.array([[c * square_mm, r * square_mm, 0.0] for r in range(rows)
                    for c in range(cols)], np.float32)
    found: list[np.ndarray] = []
    size = (0, 0)
    k = 0
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            k += 1
            if (k - 1) % every:
                continue
            img = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            size = (img.shape[1], img.shape[0])
            hit, corners = cv2.findChessboardCorners(img, (cols, rows))
            if hit:
                found.append(cv2.cornerSubPix(img, corners, (5, 5), (-1, -1), crit))
    finally:
        cap.release()
    if progress:
        progress(f"  the board found on {len(found)} of {k} frames")
    if len(found) < 5:
        raise InputError(f"the {cols}x{rows} board was found on {len(found)} frames (at "
                         "least 5 needed: is --pattern its inner corners?)", source=src)
    pick = np.unique(np.linspace(0, len(found) - 1, min(max_views, len(found))).astype(int))
    views = [found[i] for i in pick]
    rms, K, dist, _, _ = cv2.calibrateCamera([obj] * len(views), views, size, None, None)
    return Lens(np.asarray(K, dtype=float), np.asarray(dist, dtype=float).ravel(), size,
                float(rms), len(views))
